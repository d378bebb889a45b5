"""What a client's socket carries, measured from the JPEG lane's acks (sans-I/O).

TCP delivers in order, so the ack of a frame that ended at byte ``n`` of the socket's
stream says that every byte up to ``n`` has arrived. :class:`LinkMeter` keeps, over a
sliding window, the acks (time, end offset, video bytes acknowledged so far) and samples
of the socket's byte count (time, bytes written, video bytes written), and from them:

* **goodput**: the socket's bytes acknowledged per second (video and everything else);
* **video goodput**: the video's own bytes acknowledged per second;
* **written**: the socket's bytes written per second;
* **other**: the bytes written per second that were not video.

Used by :class:`server.video.jpeg_lane.JpegFlow`.
"""

from __future__ import annotations

from collections import deque


class LinkMeter:
    """Rates over the last ``window_s`` (see the module docstring)."""

    def __init__(self, window_s: float = 2.0) -> None:
        if window_s <= 0:
            raise ValueError("the rate window must be > 0")
        self._window_ns = int(window_s * 1e9)
        self.video_bytes = 0  # video bytes handed to the socket so far
        self._video_acked = 0
        self._acks: deque[tuple[int, int, int]] = deque()  # (time, end offset, video acked)
        self._stream: deque[tuple[int, int, int]] = deque()  # (time, socket bytes, video bytes)

    @property
    def last_ack(self) -> tuple[int, int] | None:
        """(time, end offset) of the latest ack that moved the delivered offset on."""
        return None if not self._acks else (self._acks[-1][0], self._acks[-1][1])

    def note_stream(self, now_ns: int, stream_bytes: int) -> None:
        """The socket has carried ``stream_bytes`` so far."""
        self._stream.append((now_ns, stream_bytes, self.video_bytes))
        while len(self._stream) > 2 and now_ns - self._stream[1][0] >= self._window_ns:
            self._stream.popleft()

    def note_sent(self, size_bytes: int) -> int:
        """A video frame went to the socket: the video's byte count after it."""
        self.video_bytes += size_bytes
        return self.video_bytes

    def note_ack(self, now_ns: int, end_offset: int, size_bytes: int) -> None:
        """The frame of ``size_bytes`` ending at ``end_offset`` of the stream was acknowledged."""
        self._video_acked += size_bytes
        if not self._acks or end_offset > self._acks[-1][1]:
            self._acks.append((now_ns, end_offset, self._video_acked))
            while len(self._acks) > 2 and now_ns - self._acks[1][0] >= self._window_ns:
                self._acks.popleft()

    def _acked_span(self) -> tuple[tuple[int, int, int], tuple[int, int, int]] | None:
        if len(self._acks) < 2 or self._acks[-1][0] - self._acks[0][0] < self._window_ns // 4:
            return None
        return self._acks[0], self._acks[-1]

    def goodput_bps(self) -> float | None:
        span = self._acked_span()
        if span is None:
            return None
        (t0, o0, _), (t1, o1, _) = span
        return (o1 - o0) * 8e9 / (t1 - t0)

    def video_goodput_bps(self) -> float | None:
        span = self._acked_span()
        if span is None:
            return None
        (t0, _, v0), (t1, _, v1) = span
        return (v1 - v0) * 8e9 / (t1 - t0)

    def written_bps(self) -> float | None:
        if len(self._stream) < 2 or self._stream[-1][0] - self._stream[0][0] < self._window_ns // 4:
            return None
        (t0, s0, _), (t1, s1, _) = self._stream[0], self._stream[-1]
        return (s1 - s0) * 8e9 / (t1 - t0)

    def other_bps(self) -> float:
        if len(self._stream) < 2:
            return 0.0
        (t0, s0, v0), (t1, s1, v1) = self._stream[0], self._stream[-1]
        if t1 <= t0:
            return 0.0
        return max(0.0, ((s1 - v1) - (s0 - v0)) * 8e9 / (t1 - t0))
