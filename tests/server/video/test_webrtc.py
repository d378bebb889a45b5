"""WebRTC from the server: a real aiortc peer on loopback receives the latest-frame track."""

from __future__ import annotations

import asyncio
import contextlib
import time

import av
import pytest
from aiortc import RTCConfiguration, RTCPeerConnection, RTCSessionDescription

from mapping.types import Pose2D
from server.video.source import FrameSlot
from server.video.webrtc import LatestFrameTrack, WebRtcPeers
from sim.camera import CameraRenderer, draw_code, read_code
from sim.world import corridor_office_world
from tests.util import MS

WAIT_S = 20_000 * MS


async def feed(slot: FrameSlot, stop: asyncio.Event, camera: int = 1) -> None:
    """Put a freshly rendered, coded frame into the slot at 15 fps."""
    renderer = CameraRenderer(corridor_office_world())
    x = 2.0
    while not stop.is_set():
        x += 0.02
        img = renderer.render(Pose2D(x, 2.2, 0.0), camera)
        draw_code(img, time.time_ns() // 1_000_000, camera)
        slot.put(av.VideoFrame.from_ndarray(img, format="rgb24"), time.monotonic_ns(), camera)
        with_timeout = asyncio.ensure_future(stop.wait())
        await asyncio.wait({with_timeout}, timeout=1 / 15)
        with_timeout.cancel()


async def client_offer() -> RTCPeerConnection:
    pc = RTCPeerConnection(RTCConfiguration(iceServers=[]))
    pc.addTransceiver("video", direction="recvonly")
    await pc.setLocalDescription(await pc.createOffer())
    return pc


async def test_a_peer_receives_vp8_frames_whose_codes_advance() -> None:
    slot = FrameSlot()
    stop = asyncio.Event()
    feeder = asyncio.create_task(feed(slot, stop))
    peers = WebRtcPeers(slot)
    client = await client_offer()
    got: asyncio.Queue[av.VideoFrame] = asyncio.Queue()
    pullers: list[asyncio.Task[None]] = []

    @client.on("track")  # type: ignore[misc]
    def on_track(track: object) -> None:
        async def pull() -> None:
            while True:
                await got.put(await track.recv())  # type: ignore[attr-defined]

        pullers.append(asyncio.ensure_future(pull()))

    try:
        answer = await peers.answer("c1", client.localDescription.sdp)
        assert "VP8/90000" in answer and "H264" not in answer and "VP9" not in answer
        assert "a=candidate" in answer  # host candidates only, gathered into the answer
        await client.setRemoteDescription(RTCSessionDescription(answer, "answer"))
        stamps: list[int] = []
        while len(stamps) < 10:
            frame = await asyncio.wait_for(got.get(), WAIT_S)
            code = read_code(frame.to_ndarray(format="rgb24"))
            if code is not None:
                stamps.append(code[0])
        assert stamps == sorted(stamps) and stamps[-1] > stamps[0]
        assert (frame.width, frame.height) == (640, 480)
        assert peers.tracks["c1"].frames_sent >= 10
    finally:
        stop.set()
        await feeder
        for t in pullers:
            t.cancel()
        await client.close()
        await peers.close_all()
    assert not peers.peers


async def test_the_track_skips_to_the_newest_frame() -> None:
    slot = FrameSlot()
    track = LatestFrameTrack(slot)
    img = av.VideoFrame(width=64, height=48, format="rgb24")
    for i in range(5):
        slot.put(img, 1_000_000 * i, 1)
    first = await track.recv()
    # Four old frames were never sent; the pts counts from the slot's first frame (the same
    # for every viewer), at 90 kHz from the capture times.
    assert track._seq == 5 and first.pts == 4_000_000 * 90_000 // 1_000_000_000
    slot.put(img, 100_000_000, 1)
    second = await track.recv()
    assert second.pts == 100_000_000 * 90_000 // 1_000_000_000
    assert track.frames_skipped == 0
    for i in range(3):
        slot.put(img, 200_000_000 + i, 1)
    await track.recv()
    assert track.frames_skipped == 2 and track._seq == 9


async def test_frames_a_capture_decoder_marks_as_intra_are_encoded_as_delta_frames() -> None:
    # What a capture device gives: a decoder of rawvideo or MJPEG marks each frame as an I
    # picture. The track must not pass that on, or libvpx makes every frame a key frame.
    from aiortc.codecs.vpx import Vp8Encoder, VpxPayloadDescriptor

    def is_key_frame(payloads: list[bytes]) -> bool:
        _descriptor, vp8 = VpxPayloadDescriptor.parse(payloads[0])
        return vp8[0] & 0x01 == 0  # the VP8 frame tag's inverse key frame bit (RFC 6386)

    renderer = CameraRenderer(corridor_office_world())
    slot = FrameSlot()
    track = LatestFrameTrack(slot)
    encoder = Vp8Encoder()
    keys = []
    for i in range(8):
        img = renderer.render(Pose2D(2.0 + 0.02 * i, 2.2, 0.0), 1)
        draw_code(img, 1000 + 67 * i, 1)
        frame = av.VideoFrame.from_ndarray(img, format="rgb24")
        frame.pict_type = av.video.frame.PictureType.I
        slot.put(frame, i * 66_666_667, 1)
        out = await track.recv()
        assert out.pict_type == av.video.frame.PictureType.NONE
        keys.append(is_key_frame(encoder.encode(out)[0]))
    assert keys == [True] + [False] * 7  # the first is a key frame, the rest delta frames
    # (The same frame marked I, as the decoder left it, is a key frame.)
    frame.pict_type = av.video.frame.PictureType.I
    marked = frame.reformat(format="yuv420p")
    marked.pts, marked.time_base = out.pts + 6000, out.time_base
    assert is_key_frame(encoder.encode(marked)[0])


async def test_bad_offers_and_too_many_viewers_are_refused() -> None:
    peers = WebRtcPeers(FrameSlot(), max_peers=1)
    with pytest.raises(ValueError, match="no video m-line"):  # aiortc reads junk as no media
        await peers.answer("c1", "this is not SDP")
    assert not peers.peers
    audio = RTCPeerConnection(RTCConfiguration(iceServers=[]))
    audio.addTransceiver("audio", direction="recvonly")
    await audio.setLocalDescription(await audio.createOffer())
    with pytest.raises(ValueError, match="no video m-line"):
        await peers.answer("c1", audio.localDescription.sdp)
    await audio.close()
    ok = await client_offer()
    other = await client_offer()
    try:
        await peers.answer("c1", ok.localDescription.sdp)
        with pytest.raises(ValueError, match="too many WebRTC viewers"):
            await peers.answer("c2", other.localDescription.sdp)
        await peers.answer("c1", ok.localDescription.sdp)  # the same client may renegotiate
        assert list(peers.peers) == ["c1"]
    finally:
        await ok.close()
        await other.close()
        await peers.close_all()


def test_mdns_candidates_are_dropped_from_offers() -> None:
    from server.video.webrtc import without_mdns

    sdp = (
        "v=0\r\nm=video 9 UDP/TLS/RTP/SAVPF 96\r\n"
        "a=candidate:1 1 udp 2122260223 2b1c7e0e-7a8b-4a5c-9d1e-0f6a7d0c3b11.local 54321 typ host\r\n"
        "a=candidate:2 1 udp 2122260223 192.168.1.5 54322 typ host\r\n"
        "a=end-of-candidates\r\n"
    )
    assert without_mdns(sdp) == (
        "v=0\r\nm=video 9 UDP/TLS/RTP/SAVPF 96\r\n"
        "a=candidate:2 1 udp 2122260223 192.168.1.5 54322 typ host\r\n"
        "a=end-of-candidates\r\n"
    )


async def test_remb_from_the_receiver_scales_the_picture_down_and_back_up() -> None:
    """The real path: the receiver's REMB (RTCP over DTLS/SRTP) -> the server's sender ->
    the adaptation policy -> smaller, fewer frames on the wire; and back when it recovers."""
    from aiortc.rtp import RTCP_PSFB_APP, RtcpPsfbPacket, pack_remb_fci

    from server.video.adapt import AdaptPolicy, Rung

    slot = FrameSlot()
    stop = asyncio.Event()
    feeder = asyncio.create_task(feed(slot, stop))
    peers = WebRtcPeers(slot, policy=lambda: AdaptPolicy(down_hold_s=0.3, up_hold_s=0.6))
    client = await client_offer()
    receiver = client.getTransceivers()[0].receiver
    forced = {"bps": 100_000}
    send_rtcp = receiver._send_rtcp

    async def rewritten(packets: list[object]) -> None:
        # This receiver reports a congested link: every REMB it sends says `forced`.
        out = []
        for pk in packets:
            if isinstance(pk, RtcpPsfbPacket) and pk.fmt == RTCP_PSFB_APP:
                continue
            out.append(pk)
        if out:
            await send_rtcp(out)

    receiver._send_rtcp = rewritten
    got: asyncio.Queue[av.VideoFrame] = asyncio.Queue()
    tasks: list[asyncio.Task[None]] = []

    @client.on("track")  # type: ignore[misc]
    def on_track(track: object) -> None:
        async def pull() -> None:
            while True:
                await got.put(await track.recv())  # type: ignore[attr-defined]

        tasks.append(asyncio.ensure_future(pull()))

    async def remb() -> None:
        # The fake receiver's RTCP cadence: a REMB every 100 ms until the test stops.
        while not stop.is_set():
            ssrc = peers.peers["c1"].getTransceivers()[0].sender._ssrc
            fci = pack_remb_fci(forced["bps"], [ssrc])
            await send_rtcp([RtcpPsfbPacket(fmt=RTCP_PSFB_APP, ssrc=1234, media_ssrc=0, fci=fci)])
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 0.1)

    async def frames_until(size: tuple[int, int]) -> list[tuple[int, int]]:
        codes = []
        while True:
            frame = await asyncio.wait_for(got.get(), WAIT_S)
            code = read_code(frame.to_ndarray(format="rgb24"), scale=frame.width / 640)
            if (frame.width, frame.height) == size:
                assert code is not None  # the frame code survives the scaling
                codes.append(code)
                if len(codes) >= 5:
                    return codes

    try:
        answer = await peers.answer("c1", client.localDescription.sdp)
        await client.setRemoteDescription(RTCSessionDescription(answer, "answer"))
        tasks.append(asyncio.ensure_future(remb()))
        low = await frames_until((160, 120))
        assert [c[0] for c in low] == sorted(c[0] for c in low)
        track = peers.tracks["c1"]
        assert track.policy.rung == Rung(160, 120, 10.0, 80_000)  # 100 kbit/s: the 80 kbit/s rung
        # Ten REMBs a second, all alike: the encoder's bitrate moved once (to its floor).
        hold = peers.holds["c1"]
        assert hold.level_bps == 250_000 and hold.changes == 1
        forced["bps"] = 5_000_000
        await frames_until((640, 480))  # climbs back, one rung per hold
        assert track.policy.changes >= 4
        # The bitrate rises after its own 2 s hold, which may end after the last rung's:
        # wait for it over a bounded number of frames (about 10 s of video).
        for _ in range(150):
            if hold.changes >= 2:
                break
            await asyncio.wait_for(got.get(), WAIT_S)
        assert hold.level_bps == 1_500_000 and hold.changes == 2  # and the bitrate in one step
    finally:
        stop.set()
        await feeder
        for t in tasks:
            t.cancel()
        await client.close()
        await peers.close_all()
