"""The JPEG fallback lane's flow control and adaptation (sans-I/O: times and acks passed in).

The lane runs over the console's websocket, i.e. TCP: nothing is lost, but whatever a slow
link cannot carry waits in socket buffers (the server's, a proxy's, the radio's) and the
delay grows by seconds. So the lane never sends blind:

* **window:** at most ``window`` frames are unacknowledged per client (the console sends
  ``VideoAck {seq}`` once a frame is drawn). A frame not acknowledged within
  ``ack_timeout_s`` is given up on (and counts as congestion), so a stalled client costs
  one frame per timeout, never a queue.
* **delay, not bitrate:** over TCP the server cannot tell the round trip from the transfer
  time, so it does not estimate a bitrate. It watches what matters, the delay: each frame's
  time from sending to its ack, against the lowest such time seen lately (the round trip
  plus one transfer on an idle link). A frame is **late** when it took more than
  ``max(period / 2, 50 ms)`` longer than that floor (it queued behind the previous one), and
  so is a frame that was due while the window was full. The link is **congested** while
  at least two, and at least half, of the last ``down_hold_s`` of acks and window stalls
  were late: a retransmitted TCP segment delays a frame or two, which alone is not it.
* **adaptation:** congestion for ``down_hold_s`` steps one rung down
  :data:`~server.video.adapt.JPEG_LADDER` (size, quality, rate); no congestion for
  ``up_hold_s`` (and since the last change) steps one up. A step up that is followed by a
  step down within two holds was a failed probe: the next probe waits twice as long (up
  to ``max_up_hold_s``), so the picture does not flap on a link that sits between rungs;
  a step up that held resets the wait. Frames sent before a change are still draining
  after it, so their delays and a window full of them do not count against the new rung.

So the delay stays bounded by about ``window`` frame transfers plus one round trip.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from server.video.adapt import JPEG_LADDER, FramePacer, Rung

SEQ_MOD = 1 << 16  # the VideoFrame header's u16 sequence number


@dataclass(slots=True)
class _InFlight:
    sent_ns: int
    size_bytes: int
    epoch: int  # the rung change it was sent after
    clean: bool  # sent when no frame of an earlier rung was still in flight


class JpegFlow:
    """One client's JPEG-lane window and rung (see the module docstring)."""

    def __init__(
        self,
        ladder: tuple[Rung, ...] = JPEG_LADDER,
        max_fps: float = 5.0,
        window: int = 3,
        ack_timeout_s: float = 2.0,
        down_hold_s: float = 1.0,
        up_hold_s: float = 4.0,
        max_up_hold_s: float = 60.0,
        floor_samples: int = 32,
    ) -> None:
        if not ladder or window < 1 or ack_timeout_s <= 0 or max_fps <= 0 or floor_samples < 1:
            raise ValueError("a ladder, window >= 1, floor_samples >= 1, ack_timeout_s and max_fps > 0")
        if down_hold_s < 0 or up_hold_s < 0 or max_up_hold_s < up_hold_s:
            raise ValueError("hold times must be >= 0 and max_up_hold_s >= up_hold_s")
        self.ladder = ladder
        self.index = 0
        self.max_fps = max_fps
        self.window = window
        self._timeout_ns = int(ack_timeout_s * 1e9)
        self._down_ns = int(down_hold_s * 1e9)
        self._base_up_ns = int(up_hold_s * 1e9)
        self._max_up_ns = int(max_up_hold_s * 1e9)
        self._up_ns = self._base_up_ns
        self._in_flight: dict[int, _InFlight] = {}
        self._delays: deque[int] = deque(maxlen=floor_samples)
        self._seq = 0
        # (time, late) of the acks and window stalls within the last hold (bounded: a flood of
        # acks inside one hold must not make each check slower).
        self._events: deque[tuple[int, bool]] = deque(maxlen=256)
        self._blocked_noted = False
        self._congested_since: int | None = None
        self._clear_since: int | None = None
        self._changed_at: int | None = None
        self._last_up_at: int | None = None
        self._down_since_up = False
        self._epoch = 0
        self.pacer = FramePacer()
        self.changes = 0
        self.sent = 0
        self.acked = 0
        self.timed_out = 0
        self.blocked = 0
        self.last_delay_s: float | None = None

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
        return self._up_ns * 1e-9

    # ------------------------------------------------------------------ events
    def admit(self, stamp_ns: int, now_ns: int) -> bool:
        """May the frame captured at ``stamp_ns`` go out now? (The rung's rate and the window.)"""
        self._expire(now_ns)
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
        return self.pacer.admit(stamp_ns, self.fps)

    def on_sent(self, size_bytes: int, now_ns: int) -> int:
        """A frame of ``size_bytes`` went out: its sequence number for the header."""
        self._seq = (self._seq + 1) % SEQ_MOD
        clean = all(f.epoch == self._epoch for f in self._in_flight.values())
        self._in_flight[self._seq] = _InFlight(now_ns, size_bytes, self._epoch, clean)
        self._blocked_noted = False
        self.sent += 1
        return self._seq

    def on_ack(self, seq: int, now_ns: int) -> bool:
        """The client drew frame ``seq``; False for an unknown (late or foreign) number."""
        f = self._in_flight.pop(seq, None)
        if f is None:
            return False
        self.acked += 1
        delay = now_ns - f.sent_ns
        self.last_delay_s = delay * 1e-9
        if f.epoch != self._epoch or not f.clean:  # the previous rung's, or queued behind them
            self._settle(now_ns)
            return True
        self._delays.append(delay)
        period_ns = int(1e9 / self.fps)
        self._events.append((now_ns, delay - min(self._delays) > max(period_ns // 2, 50_000_000)))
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

    def congested(self, now_ns: int) -> bool:
        """At least two, and at least half, of the acks and window stalls of the last hold
        were late (one stalled TCP segment delays a frame or two: that alone is not it)."""
        horizon = max(self._down_ns, 1)
        while self._events and now_ns - self._events[0][0] > horizon:
            self._events.popleft()
        late = sum(1 for _, bad in self._events if bad)
        return late >= 2 and 2 * late >= len(self._events)

    def _settle(self, now_ns: int) -> None:
        """Apply the hold times at ``now_ns``."""
        if self.congested(now_ns):
            self._clear_since = None
            if self._congested_since is None:
                self._congested_since = now_ns
            if now_ns - self._congested_since >= self._down_ns and self.index < len(self.ladder) - 1:
                failed_probe = self._last_up_at is not None and now_ns - self._last_up_at <= 2 * self._up_ns
                self._up_ns = min(2 * self._up_ns, self._max_up_ns) if failed_probe else self._up_ns
                self._down_since_up = True
                self._move(self.index + 1, now_ns)
            return
        self._congested_since = None
        if self._clear_since is None:
            self._clear_since = now_ns
        settled = self._changed_at is None or now_ns - self._changed_at >= self._up_ns
        if self.index > 0 and now_ns - self._clear_since >= self._up_ns and settled:
            if self._last_up_at is not None and not self._down_since_up:
                self._up_ns = self._base_up_ns  # the last probe held: climb at the normal pace
            self._move(self.index - 1, now_ns)
            self._last_up_at = now_ns
            self._down_since_up = False

    def _move(self, index: int, now_ns: int) -> None:
        self.index = index
        self.changes += 1
        self._changed_at = now_ns
        self._congested_since = None
        self._events.clear()
        self._clear_since = now_ns
        self._delays.clear()  # the new rung's frames have their own size and floor
        self._epoch += 1
