"""``drivers/compass/decoder.py``: bytes -> attitudes for every format, golden bytes, any
chunking, corrupted and random input counted and never raised."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.compass.decoder import CompassDecoder
from drivers.compass.emulator import CompassEmulator, FixedAttitude
from drivers.compass.types import COMPASS_FORMATS, CompassFormat, heading_deg_to_yaw_rad
from drivers.compass.xsens import Mid, XsensFrame
from drivers.compass.xsens_data import (
    MODE_ORIENTATION,
    MODE_TEMPERATURE,
    SETTINGS_ORIENT_EULER,
    SETTINGS_SAMPLE_COUNTER,
    LegacyOutputConfig,
)

ATTITUDE = (0.4, 0.05, -0.02)  # yaw, pitch, roll (rad)


def stream(fmt: CompassFormat, frames: int = 5, legacy: LegacyOutputConfig | None = None) -> bytes:
    emulator = CompassEmulator(FixedAttitude(*ATTITUDE), fmt, legacy_config=legacy)
    return b"".join(emulator.frame(i * 10**8) for i in range(frames))


def test_golden_hmr3000_sentence() -> None:
    decoder = CompassDecoder("hmr3000")
    (att,) = decoder.feed(b"$PTNTHPR,85.9,N,-0.9,N,0.8,N*2C\r\n")
    assert att.yaw_rad == pytest.approx(heading_deg_to_yaw_rad(85.9))
    # HMR3000 pitch is nose up positive; ours is nose down positive (REP-103 about y).
    assert att.pitch_rad == pytest.approx(math.radians(0.9))
    assert att.roll_rad == pytest.approx(math.radians(0.8))
    assert (decoder.checksum_errors, decoder.resyncs, decoder.last_error) == (0, 0, None)


@pytest.mark.parametrize("fmt", COMPASS_FORMATS)
def test_every_format_decodes_the_emulators_frames(fmt: CompassFormat) -> None:
    attitudes = CompassDecoder(fmt).feed(stream(fmt))
    assert len(attitudes) == 5
    for att in attitudes:
        assert (att.yaw_rad, att.pitch_rad, att.roll_rad) == pytest.approx(ATTITUDE, abs=2e-3)


@given(fmt=st.sampled_from(COMPASS_FORMATS), cuts=st.lists(st.integers(0, 400), max_size=12))
def test_any_chunking_gives_the_same_attitudes(fmt: CompassFormat, cuts: list[int]) -> None:
    data = stream(fmt)
    whole = CompassDecoder(fmt).feed(data)
    decoder = CompassDecoder(fmt)
    pieces, last = [], 0
    for cut in sorted(c % (len(data) + 1) for c in cuts):
        pieces.append(data[last:cut])
        last = cut
    pieces.append(data[last:])
    assert [a for piece in pieces for a in decoder.feed(piece)] == whole


@given(fmt=st.sampled_from(COMPASS_FORMATS), noise=st.binary(max_size=300))
def test_random_bytes_never_raise_and_good_frames_still_decode_after(
    fmt: CompassFormat, noise: bytes
) -> None:
    decoder = CompassDecoder(fmt)
    decoder.feed(noise)
    # A line/frame boundary after the noise, then real frames: the decoder resynchronises.
    sync = b"\r\n" if fmt in ("nmea", "hmr3000") else b""
    got = decoder.feed(sync + stream(fmt, frames=4))
    assert len(got) >= 3


def test_a_bad_checksum_is_counted_and_reported() -> None:
    decoder = CompassDecoder("hmr3000")
    assert decoder.feed(b"$PTNTHPR,85.9,N,-0.9,N,0.8,N*2D\r\n") == []
    assert decoder.checksum_errors == 1
    assert decoder.last_error is not None and "checksum" in decoder.last_error


def test_xsens_garbage_is_counted_as_resyncs() -> None:
    decoder = CompassDecoder("xsens-mtdata2")
    got = decoder.feed(b"\x00\x01\x02junk" + stream("xsens-mtdata2", frames=2))
    assert len(got) == 2 and decoder.resyncs >= 7


def test_mtdata2_without_orientation_is_a_bad_payload_not_an_exception() -> None:
    decoder = CompassDecoder("xsens-mtdata2")
    assert decoder.feed(XsensFrame(Mid.MT_DATA2, b"").encode()) == []
    assert decoder.bad_payloads == 1 and decoder.resyncs == 1
    assert decoder.last_error == "MTData2 without EulerAngles or Quaternion: configure orientation output"


def test_legacy_layout_is_learnt_from_the_devices_answers() -> None:
    legacy = LegacyOutputConfig(
        MODE_ORIENTATION | MODE_TEMPERATURE, SETTINGS_ORIENT_EULER | SETTINGS_SAMPLE_COUNTER
    )
    decoder = CompassDecoder("xsens-mtdata")  # assumes the default layout (no temperature)
    mode_ack = XsensFrame(Mid.OUTPUT_MODE_ACK, struct.pack(">H", legacy.mode)).encode()
    settings_ack = XsensFrame(Mid.OUTPUT_SETTINGS_ACK, struct.pack(">I", legacy.settings)).encode()
    got = decoder.feed(mode_ack + settings_ack + stream("xsens-mtdata", 3, legacy))
    assert decoder.legacy_config == legacy
    assert len(got) == 3
    assert (got[0].yaw_rad, got[0].pitch_rad, got[0].roll_rad) == pytest.approx(ATTITUDE, abs=2e-3)


def test_frames_that_are_not_measurements_are_kept_for_the_probe_up_to_16() -> None:
    decoder = CompassDecoder("xsens-mtdata2")
    device_id = XsensFrame(Mid.DEVICE_ID, bytes.fromhex("00500123")).encode()
    assert decoder.feed(device_id * 20) == []
    assert len(decoder.other_frames) == 16
    assert decoder.other_frames[0] == XsensFrame(Mid.DEVICE_ID, bytes.fromhex("00500123"))


def test_unknown_format_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown compass format 'sextant'"):
        CompassDecoder("sextant")  # type: ignore[arg-type]
