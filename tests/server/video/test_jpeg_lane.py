"""The JPEG lane's flow control and delay-driven adaptation (sans-I/O, simulated time)."""

from __future__ import annotations

import heapq
import statistics

import pytest

from server.video.adapt import JPEG_LADDER
from server.video.jpeg_lane import SEQ_MOD, JpegFlow

MS_NS = 1_000_000
S = 1_000_000_000

#: Frame sizes per rung of a noisy real camera picture (about three times the sim's).
REAL_BYTES = {(640, 480, 70): 40_000, (640, 480, 50): 32_000, (320, 240, 60): 13_000,
              (320, 240, 50): 12_000, (160, 120, 50): 5_000, (160, 120, 40): 4_500}  # fmt: skip


class Link:
    """A TCP-like link for the test: one pipe of ``rate_bps`` (frames leave in order, each
    after the previous one), ``delay_ns`` each way; the ack comes back after ``delay_ns``."""

    def __init__(self, rate_bps: float, delay_ns: int) -> None:
        self.rate_bps = rate_bps
        self.delay_ns = delay_ns
        self.busy_until = 0

    def ack_time(self, sent_ns: int, size: int) -> int:
        start = max(sent_ns, self.busy_until)
        self.busy_until = start + int(size * 8 / self.rate_bps * 1e9)
        return self.busy_until + 2 * self.delay_ns


def run(
    flow: JpegFlow, link: Link, seconds: float, start_ns: int = 0, fps: float = 15.0
) -> list[tuple[int, int]]:
    """Capture at ``fps`` for ``seconds``; returns (capture time, drawn time) per delivered frame."""
    acks: list[tuple[int, int, int]] = []  # (ack time, seq, capture time)
    shown: list[tuple[int, int]] = []
    period = int(1e9 / fps)
    t = start_ns
    end = start_ns + int(seconds * 1e9)
    while t < end:
        while acks and acks[0][0] <= t:
            at, seq, cap = heapq.heappop(acks)
            flow.on_ack(seq, at)
            shown.append((cap, at - link.delay_ns))
        if flow.admit(t, t):
            r = flow.rung
            size = REAL_BYTES[(r.width, r.height, r.quality)]
            seq = flow.on_sent(size, t)
            heapq.heappush(acks, (link.ack_time(t, size), seq, t))
        t += period
    return shown


def latencies_ms(shown: list[tuple[int, int]]) -> list[float]:
    return [(drawn - cap) / MS_NS for cap, drawn in shown]


def test_a_fast_link_keeps_the_best_rung_at_the_capped_rate() -> None:
    flow = JpegFlow(max_fps=5.0)
    shown = run(flow, Link(50e6, 1 * MS_NS), 20)
    assert flow.index == 0 and flow.changes == 0
    assert len(shown) == pytest.approx(100, abs=2)  # 5 per second of the 15 captured
    assert max(latencies_ms(shown)) < 20


def test_a_weak_link_steps_down_and_the_delay_stays_bounded() -> None:
    # 1 Mbit/s, 100 ms each way: the best rung (40 kB at 5/s = 1.6 Mbit/s) does not fit.
    flow = JpegFlow(max_fps=5.0)
    shown = run(flow, Link(1e6, 100 * MS_NS), 60)
    assert flow.index > 0 and flow.rung.width <= 640
    lat = latencies_ms(shown)
    third = len(lat) // 3
    first, last = statistics.median(lat[:third]), statistics.median(lat[-third:])
    assert last <= first + 50  # bounded: not growing over the minute
    assert statistics.median(lat[-third:]) < 700
    assert max(lat[-third:]) < 1500
    assert len(shown[-third:]) / 20 >= 2.0  # still a useful picture rate


def test_without_adaptation_the_window_alone_bounds_the_delay_at_fewer_frames() -> None:
    # One rung only: nothing to step down to. The window keeps the delay bounded anyway;
    # adaptation is what buys the frame rate back (previous test).
    flow = JpegFlow(ladder=JPEG_LADDER[:1], max_fps=5.0)
    shown = run(flow, Link(1e6, 100 * MS_NS), 60)
    lat = latencies_ms(shown)
    third = len(lat) // 3
    assert statistics.median(lat[-third:]) <= statistics.median(lat[:third]) + 50
    assert max(lat) < 3 * (40_000 * 8 / 1e6 * 1e3) + 300  # about `window` transfers + a round trip
    assert len(shown) / 60 < 3.5 and flow.blocked > 0


def test_it_climbs_back_one_rung_per_hold_when_the_link_recovers() -> None:
    flow = JpegFlow(max_fps=5.0, up_hold_s=4.0)
    run(flow, Link(200e3, 100 * MS_NS), 30)
    low = flow.index
    assert low >= 3
    changes = flow.changes
    run(flow, Link(50e6, 1 * MS_NS), 60, start_ns=31 * S)
    assert flow.index == 0
    assert flow.changes - changes == low  # one step at a time


def test_a_link_between_two_rungs_does_not_flap() -> None:
    # 1.2 Mbit/s: 640x480 q70 (1.6 Mbit/s at 5/s) does not fit, q50 at 3/s (0.77) does.
    flow = JpegFlow(max_fps=5.0, up_hold_s=4.0, max_up_hold_s=60.0)
    run(flow, Link(1.2e6, 50 * MS_NS), 120)
    # Failed probes back the next probe off: far fewer changes than one per 4 s hold.
    assert flow.changes <= 12
    assert flow.up_hold_s > 4.0


def test_unacknowledged_frames_fill_the_window_then_time_out() -> None:
    flow = JpegFlow(window=3, ack_timeout_s=2.0, max_fps=5.0)
    sent = []
    for i in range(20):  # 4 s at 5 fps, never acknowledged
        t = i * 200 * MS_NS
        if flow.admit(t, t):
            sent.append(flow.on_sent(1000, t))
    # Three, then one more each time the oldest is given up on (2 s after it went out).
    assert flow.timed_out >= 1 and len(sent) == 3 + flow.timed_out and flow.in_flight == 3
    assert flow.on_ack(sent[-1], 4 * S) and not flow.on_ack(sent[-1], 4 * S)  # once only
    assert not flow.on_ack(999, 4 * S)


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
    with pytest.raises(ValueError):
        JpegFlow(ladder=())


def test_one_late_frame_is_not_congestion_but_a_late_run_is() -> None:
    flow = JpegFlow(max_fps=5.0, down_hold_s=1.0)
    t = 0
    seq = flow.on_sent(1000, t)
    flow.on_ack(seq, t + 100 * MS_NS)  # the floor: 100 ms
    for i in range(1, 11):  # one frame in ten comes 300 ms late (a retransmitted segment)
        t = i * 200 * MS_NS
        seq = flow.on_sent(1000, t)
        flow.on_ack(seq, t + (400 if i == 5 else 100) * MS_NS)
        assert not flow.congested(t + 100 * MS_NS)
    assert flow.index == 0
    for i in range(11, 25):  # now every frame is 300 ms late: congested, and after 1 s a step down
        t = i * 200 * MS_NS
        seq = flow.on_sent(1000, t)
        flow.on_ack(seq, t + 400 * MS_NS)
    assert flow.index == 1 and flow.changes == 1
