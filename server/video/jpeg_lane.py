"""The JPEG fallback lane's flow control and adaptation (sans-I/O: times, sizes and acks in).

The lane runs over the console's websocket, i.e. TCP: nothing is lost, but whatever a slow
link cannot carry waits in socket buffers (the server's, a proxy's, the radio's) and the
delay grows by seconds. The same socket carries everything else the console streams (laser
scans, telemetry, the map), and the lane is the only part of it that can give way. So it
never sends blind; one :class:`JpegFlow` per client:

* **window:** at most ``window`` frames are unacknowledged (the console sends
  ``VideoAck {seq}`` once a frame is drawn). A frame not acknowledged within
  ``ack_timeout_s`` is given up on (and counts as congestion), so a stalled client costs a
  window of frames per timeout, never a queue.
* **measured goodput** (``server.video.link_meter``): the caller tells the flow where in
  the socket's byte stream each frame ended (``on_written``, the socket's byte count after
  it) and how many bytes the socket has carried so far (``admit(..., stream_bytes=)``).
  TCP delivers in order, so the
  ack of a frame says that every byte up to its end has arrived: the bytes acknowledged per
  second over the last ``rate_window_s`` are the link's **goodput** (video *and* the other
  traffic), and the bytes written per second that were not video are the **other** load.
* **budget:** the video may use ``budget_bps``. It starts at ``start_bps`` (conservative:
  the first frames go out small, before any ack has measured anything) and grows by
  ``grow_per_s`` per second while the frames arrive on time. A frame is **late** when its
  time from sending to its ack is more than ``max(period / 2, 50 ms)`` above the lowest
  such time seen lately (it queued), and so is a frame due while the window was full or
  one that timed out. When at least two, and at least half, of the last ``down_hold_s`` of
  those were late, the link is full, so what the acks measured is what it carries: the
  budget is cut to ``share * (goodput - other)`` (at least ``min_bps``) at once, and no
  sooner than ``down_hold_s`` after the previous cut.
* **rung from the budget:** the rung of :data:`~server.video.adapt.JPEG_LADDER` (size,
  quality, rate) is the best one whose frames (their measured size per rung, a running
  average; rungs not yet sent are estimated from a sent one by pixel count and quality) at
  its rate fit the budget. Down jumps straight to it; up goes one rung at a time, no
  sooner than ``up_hold_s`` after the last change. A step up that is cut within two holds
  was a failed probe: the next one waits twice as long (up to ``max_up_hold_s``); one that
  held resets the wait. Frames sent before a change are still draining after it, so their
  delays do not count against the new rung.
* **no size spikes:** frames are paced by a token bucket at the budget (at most one
  expected frame of credit), so a bigger frame after a step up, or a frame larger than the
  rung's average, waits for its bytes instead of going out early in a burst.

So a frame finds at most the bytes the budget let through ahead of it, and the delay
stays within about one frame transfer and a round trip.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from server.video.adapt import JPEG_LADDER, FramePacer, Rung
from server.video.link_meter import LinkMeter

SEQ_MOD = 1 << 16  # the VideoFrame header's u16 sequence number

#: Bytes per pixel of a JPEG at quality 70 before any frame was measured (a noisy camera;
#: the sim's picture is about a third of this).
DEFAULT_BYTES_PER_PIXEL = 0.12


#: A frame more than this above the floor found a standing queue: the budget does not grow.
QUEUEING_NS = 30_000_000


def quality_factor(quality: int) -> float:
    """Relative JPEG size by quality (roughly linear over the ladder's 40..70)."""
    return 0.3 + quality / 100.0


@dataclass(slots=True)
class _InFlight:
    sent_ns: int
    size_bytes: int
    epoch: int  # the rung change it was sent after
    clean: bool  # sent when no frame of an earlier rung was still in flight
    end_offset: int  # the socket's byte count after this frame (the video's own until written)


class JpegFlow:
    """One client's JPEG-lane window, budget and rung (see the module docstring)."""

    def __init__(
        self,
        ladder: tuple[Rung, ...] = JPEG_LADDER,
        max_fps: float = 5.0,
        window: int = 3,
        ack_timeout_s: float = 2.0,
        start_bps: float = 150_000.0,
        min_bps: float = 20_000.0,
        share: float = 0.8,
        grow_per_s: float = 0.3,
        down_hold_s: float = 1.0,
        up_hold_s: float = 3.0,
        max_up_hold_s: float = 60.0,
        rate_window_s: float = 2.0,
        floor_samples: int = 32,
        max_queue_s: float = 0.15,
    ) -> None:
        if not ladder or window < 1 or ack_timeout_s <= 0 or max_fps <= 0 or floor_samples < 1:
            raise ValueError("a ladder, window >= 1, floor_samples >= 1, ack_timeout_s and max_fps > 0")
        if down_hold_s < 0 or up_hold_s < 0 or max_up_hold_s < up_hold_s:
            raise ValueError("hold times must be >= 0 and max_up_hold_s >= up_hold_s")
        if not 0 < min_bps <= start_bps or not 0 < share <= 1 or grow_per_s < 0 or rate_window_s <= 0:
            raise ValueError("0 < min_bps <= start_bps, 0 < share <= 1, grow_per_s >= 0, rate_window_s > 0")
        self.ladder = ladder
        self.max_fps = max_fps
        self.window = window
        self.budget_bps = float(start_bps)
        self.min_bps = float(min_bps)
        self.share = share
        self.grow_per_s = grow_per_s
        self.max_queue_s = max_queue_s
        #: Late frames step the rung down only while the video is at least this share of the
        #: goodput; below it the delay is the link's (stalls behind the other traffic), and a
        #: smaller picture would not shorten it.
        self.share_for_blame = 0.25
        self._timeout_ns = int(ack_timeout_s * 1e9)
        self._down_ns = int(down_hold_s * 1e9)
        self._base_up_ns = int(up_hold_s * 1e9)
        self._max_up_ns = int(max_up_hold_s * 1e9)
        self._up_wait: dict[int, int] = {}  # rung index -> the hold before probing it again
        self.meter = LinkMeter(rate_window_s)
        self._sizes: dict[int, float] = {}  # rung index -> running mean of its frames' bytes
        self._last_sized: int | None = None
        self._in_flight: dict[int, _InFlight] = {}
        self._delays: deque[tuple[int, int]] = deque(maxlen=floor_samples)  # (delay, frame bytes)
        self._queueing = False  # the last clean ack found a standing queue
        self._seq = 0
        # (time, late) of the acks and window stalls within the last hold (bounded: a flood of
        # acks inside one hold must not make each check slower).
        self._events: deque[tuple[int, bool]] = deque(maxlen=256)
        self._blocked_noted = False
        self._cut_at: int | None = None
        self._grown_at: int | None = None
        self._changed_at: int | None = None
        self._last_up_at: int | None = None
        self._last_up_to = 0
        self._epoch = 0
        self._tokens = 0.0
        self._tokens_at: int | None = None
        self._sent_at: int | None = None
        self.pacer = FramePacer()
        self.index = self._fitting()
        self.changes = 0
        self.cuts = 0
        self.sent = 0
        self.acked = 0
        self.timed_out = 0
        self.blocked = 0
        self.last_delay_s: float | None = None

    # ------------------------------------------------------------------ views
    @property
    def rung(self) -> Rung:
        return self.ladder[self.index]

    @property
    def fps(self) -> float:
        return min(self.rung.fps, self.max_fps)

    @property
    def in_flight(self) -> int:
        return len(self._in_flight)

    @property
    def up_hold_s(self) -> float:
        """The hold before probing the next rung up (longer after failed probes of it)."""
        return self._hold_before(self.index - 1) * 1e-9

    def _hold_before(self, index: int) -> int:
        return self._up_wait.get(index, self._base_up_ns)

    def expected_bytes(self, index: int) -> float:
        """The expected size of a frame at rung ``index`` (measured, or scaled from one that was)."""
        if index in self._sizes:
            return self._sizes[index]
        r = self.ladder[index]
        if self._last_sized is None:
            bytes_per_pixel = DEFAULT_BYTES_PER_PIXEL * quality_factor(r.quality) / quality_factor(70)
            return r.width * r.height * bytes_per_pixel
        k = self.ladder[self._last_sized]
        pixels = (r.width * r.height) / (k.width * k.height)
        return self._sizes[self._last_sized] * pixels * quality_factor(r.quality) / quality_factor(k.quality)

    def need_bps(self, index: int) -> float:
        """What rung ``index`` sends per second at its rate (bit/s)."""
        return self.expected_bytes(index) * 8 * min(self.ladder[index].fps, self.max_fps)

    def goodput_bps(self) -> float | None:
        """The socket's bytes acknowledged per second over the rate window (all its traffic)."""
        return self.meter.goodput_bps()

    def video_goodput_bps(self) -> float | None:
        """The video's own bytes acknowledged per second over the rate window."""
        return self.meter.video_goodput_bps()

    def written_bps(self) -> float | None:
        """What was written to the socket per second over the rate window (all its traffic)."""
        return self.meter.written_bps()

    def other_bps(self) -> float:
        """What the socket carried per second besides the video, over the rate window."""
        return self.meter.other_bps()

    # ------------------------------------------------------------------ events
    def admit(self, stamp_ns: int, now_ns: int, stream_bytes: int | None = None) -> bool:
        """May the frame captured at ``stamp_ns`` go out now? (The window, the budget's tokens
        and the rung's rate.) ``stream_bytes``: the socket's byte count so far."""
        if stream_bytes is not None:
            self.meter.note_stream(now_ns, stream_bytes)
        self._expire(now_ns)
        self._refill(now_ns)
        if self._in_flight and len(self._in_flight) >= self.window:
            # Due by the clock but the window is full: the link is behind (pacer untouched, so
            # the next frame is due as soon as an ack frees the window). Frames from before
            # the last rung change are still draining: they say nothing of the new rung.
            if self._all_clean() and self.pacer.due(stamp_ns, self.fps) and not self._blocked_noted:
                self.blocked += 1
                self._blocked_noted = True  # once per stall of the window, not per capture
                self._events.append((now_ns, True))
            self._settle(now_ns)
            return False
        self._settle(now_ns)
        if self._tokens < self.expected_bytes(self.index) and (self._in_flight or self._tokens < 0):
            return False  # the budget has not paid for this frame yet (an idle link may overdraw once)
        idle = self._sent_at is None or now_ns - self._sent_at > self._timeout_ns // 2
        if self.backlog_bytes(now_ns, stream_bytes) > 0 and not idle:
            # The frame would wait behind the socket's bytes: let them drain. While the video
            # is a fair part of them, a due frame held back says the link is full, as a full
            # window does (when it is not, the backlog is the other traffic's).
            due = self.pacer.due(stamp_ns, self.fps)
            if due and self._all_clean() and not self._blocked_noted and self._video_to_blame():
                self.blocked += 1
                self._blocked_noted = True
                self._events.append((now_ns, True))
            return False
        return self.pacer.admit(stamp_ns, self.fps)

    def backlog_bytes(self, now_ns: int, stream_bytes: int | None) -> float:
        """The bytes the socket holds beyond ``max_queue_s`` of goodput, as far as the acks tell:
        everything written after the end of the last frame acknowledged, less what the goodput
        has carried since (the map, a burst of scans; the video waits for them to drain).
        Before the first ack only one frame goes out; with nothing sent for half the ack
        timeout one goes anyway (its ack measures the link again)."""
        last = self.meter.last_ack
        if last is None:
            return float("inf") if self._in_flight else 0.0
        if stream_bytes is None:
            return 0.0
        at, delivered = last
        goodput = max(self.goodput_bps() or self.budget_bps, self.other_bps())
        carried = goodput / 8 * (now_ns - at) * 1e-9
        # The bytes on the way (a round trip's worth: the ack took half of it to come back)
        # are not a queue.
        rtt_s = min(self._delays)[0] * 1e-9 if self._delays else 0.0
        return stream_bytes - delivered - carried - goodput / 8 * (self.max_queue_s + rtt_s)

    def on_sent(self, size_bytes: int, now_ns: int) -> int:
        """A frame of ``size_bytes`` went out: its sequence number for the header."""
        self._seq = (self._seq + 1) % SEQ_MOD
        own_end = self.meter.note_sent(size_bytes)
        clean = all(f.epoch == self._epoch for f in self._in_flight.values())
        self._in_flight[self._seq] = _InFlight(now_ns, size_bytes, self._epoch, clean, own_end)
        self._blocked_noted = False
        self._tokens -= size_bytes
        self._sent_at = now_ns
        old = self._sizes.get(self.index)
        self._sizes[self.index] = size_bytes if old is None else 0.7 * old + 0.3 * size_bytes
        self._last_sized = self.index
        self.sent += 1
        return self._seq

    def on_written(self, seq: int, end_offset: int) -> None:
        """Frame ``seq`` was written to the socket, ending at byte ``end_offset`` of its stream."""
        f = self._in_flight.get(seq)
        if f is not None:
            f.end_offset = end_offset

    def on_ack(self, seq: int, now_ns: int) -> bool:
        """The client drew frame ``seq``; False for an unknown (late or foreign) number."""
        f = self._in_flight.pop(seq, None)
        if f is None:
            return False
        self.acked += 1
        self.meter.note_ack(now_ns, f.end_offset, f.size_bytes)
        delay = now_ns - f.sent_ns
        self.last_delay_s = delay * 1e-9
        if f.epoch != self._epoch or not f.clean:  # the previous rung's, or queued behind them
            self._settle(now_ns)
            return True
        self._delays.append((delay, f.size_bytes))
        # Above the floor by more than its own extra bytes take at the measured goodput: it
        # queued behind something.
        floor, floor_bytes = min(self._delays)
        goodput = self.goodput_bps()
        extra = 0 if goodput is None else max(0, f.size_bytes - floor_bytes) * 8e9 / goodput
        queued = delay - floor - extra
        period_ns = int(1e9 / self.fps)
        late = max(period_ns // 2, 50_000_000)
        self._queueing = queued > QUEUEING_NS
        self._events.append((now_ns, queued > late))
        self._settle(now_ns)
        return True

    # ------------------------------------------------------------------ policy
    def _all_clean(self) -> bool:
        return all(f.epoch == self._epoch and f.clean for f in self._in_flight.values())

    def _expire(self, now_ns: int) -> None:
        for seq, f in list(self._in_flight.items()):
            if now_ns - f.sent_ns > self._timeout_ns:
                del self._in_flight[seq]
                self.timed_out += 1
                self._events.append((now_ns, True))

    def _refill(self, now_ns: int) -> None:
        cap = self.expected_bytes(self.index)
        if self._tokens_at is None:
            self._tokens = cap  # the first frame may go at once
        else:
            self._tokens = min(cap, self._tokens + self.budget_bps / 8 * (now_ns - self._tokens_at) * 1e-9)
        self._tokens_at = now_ns

    def congested(self, now_ns: int) -> bool:
        """At least two, and at least half, of the acks and window stalls of the last hold
        were late (one stalled TCP segment delays a frame or two: that alone is not it)."""
        horizon = max(self._down_ns, 1)
        while self._events and now_ns - self._events[0][0] > horizon:
            self._events.popleft()
        late = sum(1 for _, bad in self._events if bad)
        return late >= 2 and 2 * late >= len(self._events)

    def _video_to_blame(self) -> bool:
        """Is the video at least ``share_for_blame`` of what the link carries lately?"""
        goodput, video = self.goodput_bps(), self.video_goodput_bps()
        return goodput is None or video is None or video >= self.share_for_blame * goodput

    def _fitting(self) -> int:
        for i in range(len(self.ladder)):
            if self.need_bps(i) <= self.budget_bps:
                return i
        return len(self.ladder) - 1

    def _settle(self, now_ns: int) -> None:
        """Cut or grow the budget, then follow it with the rung."""
        if self.congested(now_ns):
            self._grown_at = None
            if self._cut_at is None or now_ns - self._cut_at >= self._down_ns:
                self._cut(now_ns)
        else:
            sending = self._sent_at is not None and now_ns - self._sent_at < 1_000_000_000
            if self._grown_at is not None and sending and not self._queueing:  # nor while frames queue
                top = self.need_bps(max(self.index - 1, 0)) * 1.3
                grown = self.budget_bps * (1 + self.grow_per_s * (now_ns - self._grown_at) * 1e-9)
                self.budget_bps = max(self.budget_bps, min(grown, top))
            self._grown_at = now_ns
        best = self._fitting()
        if best > self.index:
            self._move(best, now_ns)
        elif best < self.index and not self._queueing:
            hold = self._hold_before(self.index - 1)
            if self._changed_at is None or now_ns - self._changed_at >= hold:
                self._move(self.index - 1, now_ns)
                self._last_up_at, self._last_up_to = now_ns, self.index
        up = self._last_up_at
        held = up is not None and now_ns - up > 2 * self._hold_before(self.index)
        if held and self.index <= self._last_up_to:
            self._up_wait.pop(self._last_up_to, None)  # the last probe held: its rung climbs normally again

    def _cut(self, now_ns: int) -> None:
        goodput, written, video = self.goodput_bps(), self.written_bps(), self.video_goodput_bps()
        persisting = self._cut_at is not None and now_ns - self._cut_at <= 3 * max(self._down_ns, 1)
        need = self.need_bps(self.index)
        if goodput is None or video is None:
            target = 0.5 * self.budget_bps  # nothing measured yet: halve
        elif video < 0.5 * need:
            target = self.share * video  # the link carried far less video than the rung sends
        elif written is not None and goodput < 0.9 * written:
            # The link carries less than the socket is given: that is its capacity, and the
            # video gets its share of what the other traffic leaves. (At most halved at once:
            # the two rates are measured over windows an ack apart, and a small video is a
            # noisy difference of the two.)
            target = max(self.share * (goodput - self.other_bps()), 0.5 * min(self.budget_bps, need))
        elif persisting and self._video_to_blame():
            target = 0.85 * min(self.budget_bps, need)  # still late: one rung down
        else:
            # Once (a stalled segment, a burst of other traffic), or the video is too small a
            # part of what the link carries to be what delays it: trim the surplus only.
            target = need
        self.budget_bps = max(self.min_bps, min(self.budget_bps, target))
        up, to = self._last_up_at, self._last_up_to
        if up is not None and self.index == to and now_ns - up <= 2 * self._hold_before(to):
            # A failed probe of this rung: the next probe of it waits twice as long.
            self._up_wait[to] = min(2 * self._hold_before(to), self._max_up_ns)
        self._cut_at = now_ns
        self.cuts += 1
        self._events.clear()  # what was late led to this cut; the next one needs new evidence
        self._epoch += 1  # frames in flight were sent over the old budget

    def _move(self, index: int, now_ns: int) -> None:
        self.index = index
        self.changes += 1
        self._changed_at = now_ns
        self._events.clear()
        self._epoch += 1
        self._tokens = min(self._tokens, self.expected_bytes(index))
