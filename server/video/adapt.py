"""Adaptive resolution and frame rate (sans-I/O: the caller passes estimates and times in).

The link's congestion estimate (the browser's REMB for WebRTC) picks a rung of a ladder
(:class:`Rung` tuples, best first) of picture sizes and frame rates. The bitrate alone is
not enough on a weak link: below a few hundred kbit/s a 640x480 VP8 picture turns to mush,
and the encoder's floor (aiortc's 250 kbit/s) is more than such a link carries, so the
picture gets smaller and the frames fewer instead.

:class:`AdaptPolicy` has hysteresis so the picture does not flap:

* **down** when the estimate stays below the rung's ``min_bps`` for ``down_hold_s``: it
  jumps straight to the best rung the estimate fits (a sudden drop is handled at once);
* **up** one rung at a time, when the estimate stays at ``up_margin`` times the next rung's
  ``min_bps`` for ``up_hold_s``, and no sooner than ``up_hold_s`` after the last change.

The receiver's estimate cannot rise much above what it receives, so a sender that sends
less than a rung's ``min_bps`` (a simple picture compresses well) would read a low estimate
as a weak link and spiral down the ladder. So when the sender's own rate is known and the
estimate is ``APP_LIMITED`` times it or more (the receiver is not reporting overuse: it
cuts its estimate below what it receives when it does), the link is not the limit: no step
down, and a step up after the hold (a probe; one undone within two holds doubles the next
hold, up to ``max_up_hold_s``).

:class:`FramePacer` thins the captured frames to a rung's frame rate (the newest frame
wins; nothing is queued). The JPEG lane steps through its own ladder by delay
(``server.video.jpeg_lane``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Rung:
    """One picture size and frame rate, and the estimate (bit/s) it needs."""

    width: int
    height: int
    fps: float
    min_bps: int
    #: JPEG quality (the JPEG lane's rungs; WebRTC's encoder sets its own quality).
    quality: int = 0


#: WebRTC (VP8): from the full picture down to a thumbnail at 5 fps.
WEBRTC_LADDER: tuple[Rung, ...] = (
    Rung(640, 480, 15.0, 450_000),
    Rung(320, 240, 15.0, 250_000),
    Rung(320, 240, 10.0, 150_000),
    Rung(160, 120, 10.0, 80_000),
    Rung(160, 120, 5.0, 0),
)

#: The JPEG lane's rungs (size, JPEG quality, rate), best first. The lane steps through them
#: by delay, not by a bitrate estimate (``server.video.jpeg_lane``), so ``min_bps`` is 0.
#: (A 640x480 q70 sim frame is ~13 kB, 320x240 q60 ~4.4 kB, 160x120 q50 ~1.8 kB; a real
#: camera's noisier picture is two to three times that.)
JPEG_LADDER: tuple[Rung, ...] = (
    Rung(640, 480, 5.0, 0, 70),
    Rung(640, 480, 3.0, 0, 50),
    Rung(320, 240, 5.0, 0, 60),
    Rung(320, 240, 3.0, 0, 50),
    Rung(160, 120, 3.0, 0, 50),
    Rung(160, 120, 1.0, 0, 40),
)


#: An estimate at least this many times the sent rate is the sender's limit, not the link's.
APP_LIMITED = 1.2


def fitting(ladder: tuple[Rung, ...], estimate_bps: float) -> int:
    """The index of the best rung ``estimate_bps`` carries (the last rung when none)."""
    for i, rung in enumerate(ladder):
        if estimate_bps >= rung.min_bps:
            return i
    return len(ladder) - 1


class AdaptPolicy:
    """Picks the rung of ``ladder`` from congestion estimates (see the module docstring).

    Args:
        ladder: best rung first; the last rung's ``min_bps`` should be 0.
        down_hold_s: how long the estimate must stay too low before stepping down.
        up_hold_s: how long it must stay high (and since the last change) before stepping up.
        up_margin: the next rung up needs ``up_margin * min_bps``.
        start: the rung before any estimate arrives.
    """

    def __init__(
        self,
        ladder: tuple[Rung, ...] = WEBRTC_LADDER,
        down_hold_s: float = 1.0,
        up_hold_s: float = 4.0,
        up_margin: float = 1.3,
        start: int = 0,
        max_up_hold_s: float = 30.0,
    ) -> None:
        if not ladder:
            raise ValueError("the ladder has no rungs")
        if not 0 <= start < len(ladder):
            raise ValueError(f"start rung {start} is not on a ladder of {len(ladder)}")
        if down_hold_s < 0 or up_hold_s < 0 or up_margin < 1.0 or max_up_hold_s < up_hold_s:
            raise ValueError("hold times must be >= 0, max_up_hold_s >= up_hold_s and up_margin >= 1")
        self.ladder = ladder
        self.index = start
        self.estimate_bps: float | None = None
        self.changes = 0
        self._down_ns = int(down_hold_s * 1e9)
        self._up_ns = int(up_hold_s * 1e9)
        self._margin = up_margin
        self._below_since: int | None = None
        self._above_since: int | None = None
        self._changed_at: int | None = None
        self._up_at: int | None = None
        self._base_up_ns = self._up_ns
        self._max_up_ns = int(max_up_hold_s * 1e9)
        self.sent_bps: float | None = None

    @property
    def rung(self) -> Rung:
        return self.ladder[self.index]

    def observe(self, estimate_bps: float, now_ns: int, sent_bps: float | None = None) -> Rung:
        """A new estimate of what the link carries (bit/s), and what the sender sent lately."""
        self.estimate_bps = max(0.0, float(estimate_bps))
        self.sent_bps = sent_bps
        return self.update(now_ns)

    @property
    def app_limited(self) -> bool:
        """Is the estimate above what the sender sends (``APP_LIMITED`` times or more)?

        The receiver's estimate (Chromium's GCC) cannot rise much above what it receives
        (about 1.5 times), and falls below it only when the link is overused. So an
        estimate well above the sent rate says the link is not the limit, however low it
        is: a simple picture the encoder sends at a low rate must not take the picture
        down (it would send less, the estimate would follow, and so on down the ladder).
        """
        est, sent = self.estimate_bps, self.sent_bps
        return est is not None and sent is not None and est >= APP_LIMITED * sent

    def update(self, now_ns: int) -> Rung:
        """Apply the hold times at ``now_ns`` (call it per frame too: estimates are sparse)."""
        est = self.estimate_bps
        if est is None:
            return self.rung
        if est < self.rung.min_bps and not self.app_limited:
            self._above_since = None
            if self._below_since is None:
                self._below_since = now_ns
            if now_ns - self._below_since >= self._down_ns:
                self._move(max(self.index + 1, fitting(self.ladder, est)), now_ns)
            return self.rung
        self._below_since = None
        room = est >= self._margin * self.ladder[self.index - 1].min_bps if self.index > 0 else False
        if self.index > 0 and (room or self.app_limited):
            if self._above_since is None:
                self._above_since = now_ns
            settled = self._changed_at is None or now_ns - self._changed_at >= self._up_ns
            if now_ns - self._above_since >= self._up_ns and settled:
                self._move(self.index - 1, now_ns)
        else:
            self._above_since = None
        return self.rung

    def _move(self, index: int, now_ns: int) -> None:
        index = min(index, len(self.ladder) - 1)
        up = index < self.index
        if up:
            self._up_at = now_ns
        elif index > self.index and self._up_at is not None and now_ns - self._up_at <= 2 * self._up_ns:
            # A step up undone within two holds was a failed probe: wait twice as long next time.
            self._up_ns = min(2 * self._up_ns, self._max_up_ns)
        elif index > self.index:
            self._up_ns = self._base_up_ns
        if index != self.index:
            self.index = index
            self.changes += 1
        self._changed_at = now_ns
        self._below_since = None
        # Still high after a step up: the next step's hold runs from here.
        self._above_since = now_ns if up else None


class FramePacer:
    """Lets frames through at no more than a given rate (capture times in, yes/no out).

    A frame is let through when it is no earlier than a quarter period before the next
    slot; the next slot is one period after the later of the previous slot and half a
    period before this frame, so a 15 fps capture paced to 10 fps gives 10 fps on average
    and a gap in the capture does not cause a burst afterwards.
    """

    def __init__(self) -> None:
        self._due_ns: int | None = None

    def due(self, stamp_ns: int, fps: float) -> bool:
        """Would :meth:`admit` let this frame through? (Changes nothing.)"""
        return self._due_ns is None or stamp_ns >= self._due_ns - int(1e9 / fps) // 4

    def admit(self, stamp_ns: int, fps: float) -> bool:
        period = int(1e9 / fps)
        if not self.due(stamp_ns, fps):
            return False
        base = stamp_ns if self._due_ns is None else max(self._due_ns, stamp_ns - period // 2)
        self._due_ns = base + period
        return True


class BitrateHold:
    """The encoder bitrate to apply from the receiver's estimates, moved only by a real step.

    aiortc's VP8 encoder starts a new encoder, i.e. sends a key frame (several times the
    size of a delta frame: a burst on the link and a longer encode and decode), whenever its
    target moves by more than 10 %, and the receiver's REMB estimate moves by that much
    nearly every second on a busy machine. So the estimate (clamped to the encoder's range)
    is applied only when it is ``down`` times the current level or lower (the link got
    worse: follow at once), or has stayed ``up`` times above it for ``up_hold_s``.
    """

    def __init__(
        self,
        min_bps: int,
        max_bps: int,
        start_bps: int,
        down: float = 0.8,
        up: float = 1.4,
        up_hold_s: float = 2.0,
    ) -> None:
        if not 0 < min_bps <= start_bps <= max_bps or not 0 < down < 1 < up or up_hold_s < 0:
            raise ValueError("0 < min_bps <= start_bps <= max_bps, 0 < down < 1 < up, up_hold_s >= 0")
        self.min_bps, self.max_bps = min_bps, max_bps
        self.level_bps = start_bps
        self._down, self._up = down, up
        self._hold_ns = int(up_hold_s * 1e9)
        self._above_since: int | None = None
        self.changes = 0

    def observe(self, estimate_bps: float, now_ns: int) -> int | None:
        """A new estimate: the level to apply now, or None to keep the current one."""
        est = int(max(self.min_bps, min(self.max_bps, estimate_bps)))
        if est <= self._down * self.level_bps:
            self._above_since = None
            return self._apply(est)
        if est >= self._up * self.level_bps or (est == self.max_bps and est > self.level_bps):
            if self._above_since is None:
                self._above_since = now_ns
            if now_ns - self._above_since >= self._hold_ns:
                self._above_since = None
                return self._apply(est)
            return None
        self._above_since = None
        return None

    def _apply(self, est: int) -> int:
        self.level_bps = est
        self.changes += 1
        return est
