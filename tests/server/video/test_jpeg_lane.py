"""The JPEG lane's flow control and goodput-driven adaptation (sans-I/O, simulated time).

The simulated link is the console's websocket over a weak TCP link: one in-order pipe of
``rate_bps`` and ``delay_ns`` each way, optionally with other traffic on the same socket
(laser scans, the map), and with TCP's lost segments as stalls of one round trip that
hold up everything behind them (as ``server.bench.weaklink.ShapingTcpProxy`` does).
"""

from __future__ import annotations

import heapq
import itertools
import random
import statistics
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.video.adapt import JPEG_LADDER
from server.video.jpeg_lane import SEQ_MOD, JpegFlow

MS_NS = 1_000_000
S = 1_000_000_000
SEGMENT = 1448

#: Frame sizes per rung of a noisy real camera picture (about three times the sim's).
REAL_BYTES = {(640, 480, 70): 40_000, (640, 480, 50): 32_000, (320, 240, 60): 13_000,
              (320, 240, 50): 12_000, (160, 120, 50): 5_000, (160, 120, 40): 4_500}  # fmt: skip
#: The sim's rendered picture.
SIM_BYTES = {(640, 480, 70): 13_000, (640, 480, 50): 10_000, (320, 240, 60): 4_400,
             (320, 240, 50): 3_800, (160, 120, 50): 1_800, (160, 120, 40): 1_500}  # fmt: skip


@dataclass
class Link:
    """One direction of a TCP link and the ack path back (see the module docstring)."""

    rate_bps: float
    delay_ns: int
    loss: float = 0.0
    seed: int = 1
    busy_until: int = 0
    last_delivery: int = 0
    stream_bytes: int = 0
    rng: random.Random = field(default_factory=random.Random)

    def __post_init__(self) -> None:
        self.rng.seed(self.seed)

    def send(self, now_ns: int, size: int) -> int:
        """Write ``size`` bytes at ``now_ns``; when their last byte arrives at the far end."""
        self.stream_bytes += size
        at = now_ns
        for off in range(0, size, SEGMENT):
            seg = min(SEGMENT, size - off)
            start = max(now_ns, self.busy_until)
            self.busy_until = start + int(seg * 8 / self.rate_bps * 1e9)
            at = self.busy_until + self.delay_ns
            if self.rng.random() < self.loss:
                at += 2 * self.delay_ns  # retransmitted one round trip later
            at = max(at, self.last_delivery)  # in order
            self.last_delivery = at
        return at


def run(
    flow: JpegFlow,
    link: Link,
    seconds: float,
    start_ns: int = 0,
    fps: float = 15.0,
    sizes: dict[tuple[int, int, int], int] = REAL_BYTES,
    other_bps: float = 0.0,
    burst_bytes: int = 0,
    log: list[tuple[int, int, int]] | None = None,
) -> list[tuple[int, int]]:
    """Capture at ``fps`` for ``seconds`` with ``other_bps`` of other traffic (10 messages a
    second) and ``burst_bytes`` written at the start (the page's map) on the same socket.
    Returns (capture time, drawn time) per delivered frame; ``log`` gets (time, bytes, rung)
    per frame sent."""
    acks: list[tuple[int, int, int]] = []  # (ack time, seq, capture time)
    shown: list[tuple[int, int]] = []
    period = int(1e9 / fps)
    t = start_ns
    end = start_ns + int(seconds * 1e9)
    if burst_bytes:
        link.send(t, burst_bytes)
    next_other = t
    while t < end:
        while acks and acks[0][0] <= t:
            at, seq, cap = heapq.heappop(acks)
            flow.on_ack(seq, at)
            shown.append((cap, at - link.delay_ns))
        while other_bps and next_other <= t:
            link.send(next_other, int(other_bps / 8 / 10))
            next_other += 100 * MS_NS
        if flow.admit(t, t, link.stream_bytes):
            r = flow.rung
            size = sizes[(r.width, r.height, r.quality)]
            seq = flow.on_sent(size, t)
            arrived = link.send(t, size)
            flow.on_written(seq, link.stream_bytes)
            heapq.heappush(acks, (arrived + link.delay_ns, seq, t))
            if log is not None:
                log.append((t, size, flow.index))
        t += period
    return shown


def latencies_ms(shown: list[tuple[int, int]]) -> list[float]:
    return [(drawn - cap) / MS_NS for cap, drawn in shown]


def p99(values: list[float]) -> float:
    return float(np.percentile(np.asarray(values), 99))


def test_it_starts_small_and_a_fast_link_climbs_to_the_best_rung_at_the_capped_rate() -> None:
    flow = JpegFlow(max_fps=5.0)
    log: list[tuple[int, int, int]] = []
    shown = run(flow, Link(50e6, 1 * MS_NS), 30, log=log)
    assert log[0][2] >= 3  # no ack has measured anything: the first frame is small
    assert flow.index == 0
    assert [i for _, _, i in log] == sorted((i for _, _, i in log), reverse=True)  # only up
    late = [i for t, _, i in log if t >= 15 * S]
    assert late and set(late) == {0}
    assert len(late) / 15 == pytest.approx(5.0, abs=0.2)  # 5 per second of the 15 captured
    assert max(latencies_ms(shown)) < 20


def test_a_weak_shared_link_is_low_and_bounded_from_the_first_second() -> None:
    # The benchmark's weak link: 1 Mbit/s, 100 ms each way, 2 % of segments stalled one
    # round trip; the socket also carries 440 kbit/s of scans and a 120 kB map at the start.
    for sizes, bound_ms in ((SIM_BYTES, 450), (REAL_BYTES, 550)):
        flow = JpegFlow(max_fps=5.0)
        link = Link(1e6, 100 * MS_NS, loss=0.02)
        shown = run(flow, link, 60, sizes=sizes, other_bps=440e3, burst_bytes=120_000)
        lat = latencies_ms(shown)
        # The first frame goes before anything is measured and waits behind the map (~1.1 s);
        # the second after one ack. From the third on, the minute's p99 is within the bound.
        assert max(lat[:2]) > 600 and p99(lat[2:]) < bound_ms, sizes
        assert max(lat[2:]) < 700
        third = len(lat) // 3
        assert statistics.median(lat[-third:]) < 300 and p99(lat[-third:]) < bound_ms  # not growing
        assert len(shown) / 60 >= 2.5  # a useful picture rate
        # The video's budget follows what the link has left beside the scans (~560 kbit/s).
        assert 150e3 < flow.budget_bps < 800e3
        assert flow.need_bps(flow.index) < 560e3


def test_the_other_traffic_on_the_socket_is_counted() -> None:
    alone, shared = JpegFlow(max_fps=5.0), JpegFlow(max_fps=5.0)
    log: list[tuple[int, int, int]] = []
    run(alone, Link(1e6, 50 * MS_NS), 40)
    run(shared, Link(1e6, 50 * MS_NS), 40, other_bps=500e3, log=log)
    assert shared.other_bps() == pytest.approx(500e3, rel=0.1)
    assert alone.other_bps() == 0
    assert shared.budget_bps < 0.7 * alone.budget_bps
    # The video sent what the link had left beside the other traffic (its probes included).
    assert sum(b for t, b, _ in log if t >= 20 * S) * 8 / 20 <= 500e3


def test_a_link_drop_cuts_the_budget_to_the_measured_goodput_at_once() -> None:
    flow = JpegFlow(max_fps=5.0)
    fast = Link(20e6, 20 * MS_NS)
    run(flow, fast, 20)
    assert flow.index == 0
    log: list[tuple[int, int, int]] = []
    slow = Link(300e3, 100 * MS_NS, busy_until=21 * S, stream_bytes=fast.stream_bytes)
    run(flow, slow, 10, start_ns=21 * S, log=log)
    # One cut brings the budget near what the link carries (300 kbit/s, 80 % share), and the
    # rung jumps down to fit it rather than a step per second.
    first_cut = next(i for i, (_, _, r) in enumerate(log) if r > 0)
    assert log[first_cut][2] >= 3
    assert log[first_cut][0] - 21 * S < 2 * S
    assert flow.budget_bps < 300e3
    assert flow.need_bps(flow.index) <= flow.budget_bps or flow.index == len(JPEG_LADDER) - 1


def test_frames_are_paced_to_the_budget_without_bursts() -> None:
    flow = JpegFlow(max_fps=5.0)
    log: list[tuple[int, int, int]] = []
    run(flow, Link(1.5e6, 50 * MS_NS), 60, log=log)
    # In any second, the video sent at most its budget's worth plus one frame (the bucket's
    # credit): a step up to bigger frames lowers their rate until the budget has grown.
    times = np.array([t for t, _, _ in log])
    sizes = np.array([b for _, b, _ in log])
    for t0 in range(5 * S, 59 * S, S // 2):
        in_window = (times >= t0) & (times < t0 + S)
        assert sizes[in_window].sum() * 8 <= 1.5e6 + max(REAL_BYTES.values()) * 8


def test_without_adaptation_the_window_alone_bounds_the_delay_at_fewer_frames() -> None:
    # One rung only: nothing to step down to. The window keeps the delay bounded anyway.
    flow = JpegFlow(ladder=JPEG_LADDER[:1], max_fps=5.0, start_bps=2e6)
    shown = run(flow, Link(1e6, 100 * MS_NS), 60)
    lat = latencies_ms(shown)
    third = len(lat) // 3
    assert statistics.median(lat[-third:]) <= statistics.median(lat[:third]) + 50
    assert max(lat) < 3 * (40_000 * 8 / 1e6 * 1e3) + 300  # about `window` transfers + a round trip
    assert len(shown) / 60 < 3.5


def test_it_climbs_back_one_rung_at_a_time_when_the_link_recovers() -> None:
    flow = JpegFlow(max_fps=5.0)
    slow = Link(150e3, 100 * MS_NS)
    run(flow, slow, 30)
    low = flow.index
    assert low >= 3
    changes = flow.changes
    log: list[tuple[int, int, int]] = []
    run(flow, Link(50e6, 1 * MS_NS, stream_bytes=slow.stream_bytes), 60, start_ns=31 * S, log=log)
    assert flow.index == 0
    assert flow.changes - changes == low  # one step at a time
    rungs = [r for _, _, r in log]
    assert all(b - a in (0, -1) for a, b in itertools.pairwise(rungs))


def test_a_link_between_two_rungs_does_not_flap() -> None:
    # 1.2 Mbit/s: 640x480 q70 (1.6 Mbit/s at 5/s) does not fit, q50 at 3/s (0.77) does.
    flow = JpegFlow(max_fps=5.0, max_up_hold_s=60.0)
    run(flow, Link(1.2e6, 50 * MS_NS), 120)
    assert flow.changes <= 14  # far fewer than one per hold
    assert flow.index >= 1


def test_unacknowledged_frames_fill_the_window_then_time_out() -> None:
    flow = JpegFlow(window=3, ack_timeout_s=2.0, max_fps=5.0, start_bps=1e6)
    sent, times = [], []
    for i in range(40):  # 8 s at 5 fps, never acknowledged
        t = i * 200 * MS_NS
        if flow.admit(t, t):
            sent.append(flow.on_sent(1000, t))
            times.append(t)
        assert flow.in_flight <= 3
    # Nothing acknowledged, nothing measured: one frame per half ack timeout (a probe), each
    # given up on 2 s after it went out.
    assert all(b - a > S for a, b in itertools.pairwise(times)) and len(sent) >= 5
    assert flow.timed_out == len(sent) - flow.in_flight and flow.timed_out >= 3
    # Once the client acknowledges, the window opens: three frames go out at the rung's rate.
    assert flow.on_ack(sent[-1], 8 * S) and not flow.on_ack(sent[-1], 8 * S)  # once only
    assert not flow.on_ack(999, 8 * S)
    waiting, more = flow.in_flight, 0
    for i in range(10):
        t = 8 * S + i * 200 * MS_NS
        if flow.admit(t, t):
            flow.on_sent(1000, t)
            more += 1
    assert flow.in_flight == 3 and more >= 3 - waiting  # (and what timed out meanwhile)


def test_sequence_numbers_wrap_at_16_bits() -> None:
    flow = JpegFlow(window=1)
    seqs = []
    for i in range(SEQ_MOD + 2):
        seqs.append(flow.on_sent(10, i * MS_NS))
        assert flow.on_ack(seqs[-1], i * MS_NS + 1)
    assert seqs[0] == 1 and seqs[SEQ_MOD - 1] == 0 and seqs[SEQ_MOD] == 1


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="window"):
        JpegFlow(window=0)
    with pytest.raises(ValueError, match="max_up_hold_s"):
        JpegFlow(up_hold_s=10, max_up_hold_s=5)
    with pytest.raises(ValueError, match="min_bps"):
        JpegFlow(start_bps=10e3, min_bps=20e3)
    with pytest.raises(ValueError, match="share"):
        JpegFlow(share=1.5)
    with pytest.raises(ValueError):
        JpegFlow(ladder=())


def test_one_late_frame_is_not_congestion_but_a_late_run_is() -> None:
    flow = JpegFlow(max_fps=5.0, down_hold_s=1.0, start_bps=2e6)
    assert flow.index == 0
    t = 0
    seq = flow.on_sent(1000, t)
    flow.on_ack(seq, t + 100 * MS_NS)  # the floor: 100 ms
    for i in range(1, 11):  # one frame in ten comes 300 ms late (a retransmitted segment)
        t = i * 200 * MS_NS
        seq = flow.on_sent(1000, t)
        flow.on_ack(seq, t + (400 if i == 5 else 100) * MS_NS)
        assert not flow.congested(t + 100 * MS_NS)
    assert flow.cuts == 0 and flow.index == 0
    for i in range(11, 25):  # now every frame is 300 ms late: congested, a cut
        t = i * 200 * MS_NS
        seq = flow.on_sent(1000, t)
        flow.on_ack(seq, t + 400 * MS_NS)
    assert flow.cuts >= 1 and flow.budget_bps < 2e6


def test_rungs_not_yet_sent_are_estimated_from_a_measured_one() -> None:
    flow = JpegFlow(max_fps=5.0)
    i = flow.index
    flow.on_sent(2000, 0)
    r = flow.ladder[i]
    top = flow.ladder[0]
    scale = (top.width * top.height) / (r.width * r.height)
    assert flow.expected_bytes(i) == 2000
    assert flow.expected_bytes(0) == pytest.approx(2000 * scale * (0.3 + 0.70) / (0.3 + r.quality / 100))


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(1, 400), st.integers(200, 60_000), st.integers(0, 3000), st.booleans()),
        min_size=1,
        max_size=120,
    )
)
def test_any_acks_and_sizes_keep_the_window_the_budget_floor_and_the_ladder(
    steps: list[tuple[int, int, int, bool]],
) -> None:
    # (ms to the next capture, frame bytes, ms to its ack, acked at all) in any order.
    flow = JpegFlow(max_fps=5.0)
    t = 0
    stream = 0
    pending: list[tuple[int, int]] = []
    for gap_ms, size, ack_ms, acked in steps:
        t += gap_ms * MS_NS
        while pending and pending[0][0] <= t:
            at, seq = heapq.heappop(pending)
            flow.on_ack(seq, at)  # False when it was given up on already
        stream += 500  # other traffic
        if flow.admit(t, t, stream):
            seq = flow.on_sent(size, t)
            stream += size
            flow.on_written(seq, stream)
            if acked:
                heapq.heappush(pending, (t + ack_ms * MS_NS, seq))
        assert flow.in_flight <= flow.window
        assert flow.sent == flow.acked + flow.timed_out + flow.in_flight  # each frame once
        assert flow.budget_bps >= flow.min_bps
        assert 0 <= flow.index < len(flow.ladder)
