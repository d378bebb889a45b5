"""WebRTC to the browsers (aiortc): one peer connection per watching client, VP8 only.

The browser offers (one ``recvonly`` video transceiver, ICE candidates gathered into the
SDP; signalling over ``/ws``, see ``docs/video.md``); :meth:`WebRtcPeers.answer` answers
with the VP8 codec only and this server's host candidates. No STUN or TURN servers are
configured: the console is reached directly (loopback, the robot's LAN or its Wi-Fi link).

Each peer gets a :class:`LatestFrameTrack` on the shared :class:`~server.video.source.FrameSlot`:
``recv`` returns the newest frame not yet sent, so when the encoder or the link falls
behind, frames are skipped, never queued (no growing delay). aiortc encodes on a worker
thread and sets the VP8 encoder's target bitrate from the browser's REMB feedback
(congestion control; between aiortc's 250 kbit/s and 1.5 Mbit/s); the same estimates pick
the track's resolution and frame rate (``server.video.adapt``), so a link slower than the
encoder's floor gets a smaller picture at fewer frames per second.
"""

from __future__ import annotations

import asyncio
import contextlib
import fractions
import logging
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import av
from aiortc import RTCConfiguration, RTCPeerConnection, RTCRtpSender, RTCSessionDescription
from aiortc.codecs.vpx import DEFAULT_BITRATE, MAX_BITRATE, MIN_BITRATE
from aiortc.mediastreams import MediaStreamTrack
from aiortc.rtp import RTCP_PSFB_APP, RtcpPsfbPacket, pack_remb_fci, unpack_remb_fci
from av.video.frame import PictureType

from server.video.adapt import AdaptPolicy, BitrateHold, FramePacer, Rung
from server.video.source import FrameSlot

log = logging.getLogger("amr.video.webrtc")

#: RTP video clock (Hz).
VIDEO_CLOCK_HZ = 90_000
_TIME_BASE = fractions.Fraction(1, VIDEO_CLOCK_HZ)


def without_mdns(sdp: str) -> str:
    """The SDP without mDNS (``<uuid>.local``) host candidates.

    Browsers hide their addresses behind mDNS names; resolving one costs aiortc up to a
    second per candidate before it answers. The server does not need them: the browser's
    connectivity checks reach the server's host candidates and the server learns the
    browser's address from them (peer-reflexive candidates).
    """
    lines = sdp.split("\r\n") if "\r\n" in sdp else sdp.split("\n")
    kept = [ln for ln in lines if not (ln.startswith("a=candidate:") and ".local " in ln)]
    return ("\r\n" if "\r\n" in sdp else "\n").join(kept)


class LatestFrameTrack(MediaStreamTrack):  # type: ignore[misc]  # aiortc is untyped
    """A video track that always sends the newest captured frame (see the module docstring),
    scaled and paced to the rung its :class:`~server.video.adapt.AdaptPolicy` picks from the
    receiver's congestion estimates (:meth:`on_estimate`)."""

    kind = "video"

    def __init__(
        self,
        slot: FrameSlot,
        policy: AdaptPolicy | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        super().__init__()
        self._slot = slot
        self.policy = policy if policy is not None else AdaptPolicy()
        self._clock = clock
        self._pacer = FramePacer()
        self._seq = 0
        self._pts = -1
        self.frames_sent = 0
        self.frames_skipped = 0
        self.frames_paced = 0
        self.size: tuple[int, int] | None = None
        #: Capture (arrival on the server) to the frame taken from the slot, and to the frame
        #: handed to the encoder (scaled and converted), ms, lately (the benchmark's breakdown).
        self.taken_ms: deque[float] = deque(maxlen=1024)
        self.handoff_ms: deque[float] = deque(maxlen=1024)

    def on_estimate(self, bitrate_bps: int, sent_bps: float | None = None) -> None:
        """The receiver's estimate of what the link carries (REMB), and what the sender sent
        lately, bit/s."""
        self.policy.observe(bitrate_bps, self._clock(), sent_bps)

    async def recv(self) -> av.VideoFrame:
        while True:
            frame = await self._slot.next_after(self._seq)
            if self._seq:
                self.frames_skipped += frame.seq - self._seq - 1
            self._seq = frame.seq
            rung = self.policy.update(self._clock())
            if self._pacer.admit(frame.stamp_ns, rung.fps):
                break
            self.frames_paced += 1
        self.taken_ms.append((self._clock() - frame.stamp_ns) / 1e6)
        width, height = scaled_size(frame.image.width, frame.image.height, rung)
        image = frame.image
        if (width, height) == (image.width, image.height) and image.format.name == "yuv420p":
            # The capture thread converted it already (``source.for_encoding``): hand it on
            # as it is, shared by every viewer (the pts below is the same for each).
            out = image
        else:
            # Scaled per viewer on a worker thread (PyAV releases the GIL): the event loop
            # runs control. AREA keeps the frame code's cells readable at a quarter of the size.
            out = await asyncio.to_thread(
                image.reformat, width=width, height=height, format="yuv420p", interpolation="AREA"
            )
        # A decoder marks every frame of an intra-only stream (rawvideo, MJPEG: what capture
        # devices give) as an I picture, reformat keeps the mark, and ffmpeg's libvpx wrapper
        # turns a marked frame into a key frame: every frame would be one (~17 times the size
        # of a delta frame at 640x480). Key frames are aiortc's to ask for (PLI, restarts).
        out.pict_type = PictureType.NONE
        self.size = (width, height)
        epoch = self._slot.epoch_ns if self._slot.epoch_ns is not None else frame.stamp_ns
        pts = (frame.stamp_ns - epoch) * VIDEO_CLOCK_HZ // 1_000_000_000
        self._pts = max(self._pts + 1, pts)
        out.pts = self._pts
        out.time_base = _TIME_BASE
        self.frames_sent += 1
        self.handoff_ms.append((self._clock() - frame.stamp_ns) / 1e6)
        return out


def scaled_size(width: int, height: int, rung: Rung) -> tuple[int, int]:
    """The captured size shrunk (aspect kept, even numbers for yuv420p) to fit ``rung``."""
    scale = min(1.0, rung.width / width, rung.height / height)
    if scale >= 1.0:
        return width, height
    return max(2, round(width * scale / 2) * 2), max(2, round(height * scale / 2) * 2)


def observe_remb(
    sender: RTCRtpSender,
    on_estimate: Callable[[int, float | None], None],
    hold: BitrateHold | None = None,
    clock: Callable[[], int] = time.monotonic_ns,
) -> None:
    """Call ``on_estimate`` with every REMB the receiver sends about ``sender``'s stream,
    and pass the encoder only the steps ``hold`` lets through.

    aiortc hands each RTCP packet for a sender to its ``_handle_rtcp_packet`` (where it sets
    the encoder's bitrate from REMB); this wraps that method on the one sender so the same
    estimates, with the rate the sender actually sent (``on_estimate(bitrate, sent_bps)``,
    for :attr:`AdaptPolicy.app_limited`), also pick the resolution and frame rate, and so
    the encoder's bitrate (each change of which restarts VP8 with a key frame) moves only
    by real steps
    (:class:`~server.video.adapt.BitrateHold`): a REMB for this stream that does not change
    the level is not handed on; one that does is handed on with the level.
    """
    handle = sender._handle_rtcp_packet
    sent: deque[tuple[int, int]] = deque()  # (time, bytes sent) over the last seconds

    async def sent_bps() -> float | None:
        """What the sender sent per second over the last ~2 s (its outbound-rtp stats)."""
        report: Any = await sender.getStats()
        total = next(
            (int(s.bytesSent) for s in report.values() if getattr(s, "type", "") == "outbound-rtp"), None
        )
        if total is None:
            return None
        now = clock()
        sent.append((now, total))
        while len(sent) > 2 and now - sent[1][0] >= 2_000_000_000:
            sent.popleft()
        (t0, b0), (t1, b1) = sent[0], sent[-1]
        return None if t1 - t0 < 500_000_000 else (b1 - b0) * 8e9 / (t1 - t0)

    async def observed(packet: Any) -> None:
        if isinstance(packet, RtcpPsfbPacket) and packet.fmt == RTCP_PSFB_APP:
            with contextlib.suppress(ValueError):
                bitrate, ssrcs = unpack_remb_fci(packet.fci)
                if sender._ssrc in ssrcs:
                    on_estimate(int(bitrate), await sent_bps())
                    if hold is not None:
                        level = hold.observe(bitrate, clock())
                        if level is None:
                            return
                        fci = pack_remb_fci(level, ssrcs)
                        packet = RtcpPsfbPacket(packet.fmt, packet.ssrc, packet.media_ssrc, fci)
        await handle(packet)

    sender._handle_rtcp_packet = observed  # type: ignore[method-assign]


class WebRtcPeers:
    """The WebRTC peer connections, keyed by websocket client id (event loop thread)."""

    def __init__(
        self,
        slot: FrameSlot,
        max_peers: int = 4,
        policy: Callable[[], AdaptPolicy] = AdaptPolicy,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self._slot = slot
        self.max_peers = max_peers
        self._policy = policy
        self._clock = clock
        self.peers: dict[str, RTCPeerConnection] = {}
        self.tracks: dict[str, LatestFrameTrack] = {}
        self.holds: dict[str, BitrateHold] = {}
        self.on_state: Callable[[str, str], None] | None = None

    async def answer(self, client_id: str, offer_sdp: str) -> str:
        """Answer ``offer_sdp`` for ``client_id`` (replacing its previous peer).

        Raises:
            ValueError: a malformed offer, one without a video m-line, or too many viewers.
        """
        await self.close(client_id)
        if len(self.peers) >= self.max_peers:
            raise ValueError(f"too many WebRTC viewers (limit {self.max_peers}); use the JPEG lane")
        pc = RTCPeerConnection(RTCConfiguration(iceServers=[]))
        self.peers[client_id] = pc

        @pc.on("connectionstatechange")  # type: ignore[misc]
        async def _changed() -> None:
            if self.on_state is not None:
                self.on_state(client_id, pc.connectionState)
            if pc.connectionState in ("failed", "closed") and self.peers.get(client_id) is pc:
                await self.close(client_id)

        try:
            # The transceiver exists before the offer is applied, so the VP8 preference
            # shapes the answer (aiortc matches the offered video m-line to it).
            track = LatestFrameTrack(self._slot, self._policy(), self._clock)
            transceiver = pc.addTransceiver(track, direction="sendonly")
            hold = BitrateHold(MIN_BITRATE, MAX_BITRATE, DEFAULT_BITRATE)
            observe_remb(transceiver.sender, track.on_estimate, hold, self._clock)
            self.holds[client_id] = hold
            caps = RTCRtpSender.getCapabilities("video").codecs
            transceiver.setCodecPreferences([c for c in caps if c.mimeType in ("video/VP8", "video/rtx")])
            await pc.setRemoteDescription(RTCSessionDescription(sdp=without_mdns(offer_sdp), type="offer"))
            if transceiver.mid is None:
                raise ValueError("the offer has no video m-line")
            await pc.setLocalDescription(await pc.createAnswer())
            if "VP8/90000" not in pc.localDescription.sdp:
                raise ValueError("the offer has no VP8 (the only codec served)")
        except Exception as exc:
            await self.close(client_id)
            if isinstance(exc, ValueError):
                raise
            raise ValueError(f"cannot answer the offer: {exc}") from exc
        self.tracks[client_id] = track
        sdp: str = pc.localDescription.sdp
        return sdp

    async def close(self, client_id: str) -> None:
        pc = self.peers.pop(client_id, None)
        track = self.tracks.pop(client_id, None)
        self.holds.pop(client_id, None)
        if track is not None:
            track.stop()
        if pc is not None:
            with contextlib.suppress(Exception):
                await pc.close()

    async def close_all(self) -> None:
        await asyncio.gather(*(self.close(cid) for cid in list(self.peers)))

    async def bytes_sent(self, client_id: str) -> int | None:
        """Bytes sent so far on the client's video (``getStats``), for rate estimates."""
        pc = self.peers.get(client_id)
        if pc is None:
            return None
        report: Any = await pc.getStats()
        for stat in report.values():
            if getattr(stat, "type", "") == "outbound-rtp":
                return int(stat.bytesSent)
        return None
