"""Compass codecs: golden bytes both ways (protocols.md 3.2-3.5), conventions, robustness."""

from __future__ import annotations

import itertools
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.compass.codec import (
    HprSentence,
    NmeaHeading,
    NmeaMessage,
    NmeaQuery,
    NmeaTransducers,
    Transducer,
)
from drivers.compass.nmea_stream import NmeaAttitudeTracker, NmeaCompassParser, attitude_from_degrees
from drivers.compass.types import heading_deg_to_yaw_rad, yaw_rad_to_heading_deg
from drivers.compass.xsens import (
    EulerDeg,
    Mid,
    XsensFrame,
    XsensParser,
    attitude_from_euler,
    euler_from_attitude,
)
from drivers.compass.xsens_data import LegacyOutputConfig, MtData, MtData2, mtdata2_euler
from drivers.errors import ProtocolError

NMEA_GOLDEN: list[tuple[str, NmeaMessage]] = [
    ("$HCHDG,85.8,0.0,E,0.0,E*77", NmeaHeading("HDG", 85.8, 0.0, 0.0)),
    ("$HCHDG,271.2,0.0,E,0.0,E*44", NmeaHeading("HDG", 271.2, 0.0, 0.0)),
    ("$HCHDG,271.1,10.7,E,12.2,W*52", NmeaHeading("HDG", 271.1, 10.7, -12.2)),
    ("$HCHDG,0.0,10.7,E,12.2,W*57", NmeaHeading("HDG", 0.0, 10.7, -12.2)),
    ("$HCHDT,86.2,T*15", NmeaHeading("HDT", 86.2)),
    ("$HCHDT,271.1,T*2C", NmeaHeading("HDT", 271.1)),
    ("$HCHDT,0.9,T*20", NmeaHeading("HDT", 0.9)),
    ("$HCHDM,85.8,M*1C", NmeaHeading("HDM", 85.8)),
    ("$PTNTHPR,85.9,N,-0.9,N,0.8,N*2C", HprSentence(85.9, -0.9, 0.8)),
    ("$PTNTHPR,354.9,N,5.2,N,0.2,N*3A", HprSentence(354.9, 5.2, 0.2)),
    ("$PTNTHPR,90,N,29,N,15,N*1C", HprSentence(90.0, 29.0, 15.0, decimals=0)),
    ("$PTNTHPR,130.7,N,-9.1,N,1.2,N*17", HprSentence(130.7, -9.1, 1.2)),
    ("$TNHCQ,HDG*27", NmeaQuery("HDG")),
    ("$TNHCQ,HDT*34", NmeaQuery("HDT")),
    ("$TNHCQ,XDR*22", NmeaQuery("XDR")),
    ("$PTNT,HPR*78", NmeaQuery("HPR", proprietary=True)),
    ("$PTNT,RCD*67", NmeaQuery("RCD", proprietary=True)),
    ("$PTNT,CCD*76", NmeaQuery("CCD", proprietary=True)),
]


def h(text: str) -> bytes:
    return bytes.fromhex(text)


XSENS_GOLDEN = {
    "go_to_config_ack": "FA FF 31 00 D0",
    "go_to_config": "FA FF 30 00 D1",
    "go_to_measurement": "FA FF 10 00 F1",
    "req_did": "FA FF 00 00 01",
    "init_mt": "FA FF 02 00 FF",
    "req_fw_rev": "FA FF 12 00 EF",
    "req_output_mode": "FA FF D0 00 31",
    "set_output_mode_ack": "FA FF D1 00 30",
}
LEGACY_EULER = "FA FF 32 0E 3F C0 00 00 C0 10 00 00 42 B4 00 00 01 02 F9"
MT2_EULER = "FA FF 36 14 10 20 02 01 02 20 30 0C 3F C0 00 00 C0 10 00 00 42 B4 00 00 61"
MT2_QUAT = (
    "FA FF 36 26 10 20 02 46 82 10 60 04 01 C4 FC 3E 20 10 10 3F 71 CE 6C BE A5 6B CF 3C 61 3B D8"
    " BD 69 1D 25 E0 20 04 00 40 00 03 12"
)
MT2_FIXED = (
    "FA FF 36 51 10 20 02 3B DD 20 31 0C FF F0 47 35 FF FD C8 86 07 3B 35 C8 80 32 18 00 00 00 01"
    " 00 01 FF E3 E0 C4 FF FF FF EC 25 95 FF FF FF F4 64 E8 FF FF C0 23 18 3F EA AE 0F C0 00 00 00"
    " BF DB C9 A7 60 00 00 00 3F F9 E2 06 20 00 00 00 08 10 04 41 DB 80 00 AC"
)


@pytest.mark.parametrize(("line", "msg"), NMEA_GOLDEN, ids=[g[0][:12] for g in NMEA_GOLDEN])
def test_nmea_golden_both_directions(line: str, msg: NmeaMessage) -> None:
    wire = (line + "\r\n").encode()
    assert NmeaCompassParser().feed(wire) == [msg]
    assert msg.encode() == wire


def test_xdr_round_trip_and_pitch_roll_lookup() -> None:
    msg = NmeaTransducers(
        (
            Transducer("A", -0.9, "D", "PITCH"),
            Transducer("A", 0.8, "D", "ROLL"),
            Transducer("G", 0.4562, "", "MAGX", 4),
        )
    )
    wire = msg.encode()
    assert wire.startswith(b"$HCXDR,A,-0.9,D,PITCH,A,0.8,D,ROLL,G,0.4562,,MAGX*")
    assert NmeaCompassParser().feed(wire) == [msg]
    assert msg.angle_deg("PITCH") == -0.9 and msg.angle_deg("ROLL") == 0.8 and msg.angle_deg("YAW") is None


def test_hpr_alarm_nulls_field_and_gives_no_attitude() -> None:
    msg = HprSentence(None, -0.9, None, heading_status="P", roll_status="P")
    [parsed] = NmeaCompassParser().feed(msg.encode())
    assert parsed == msg
    assert NmeaAttitudeTracker().update(parsed) is None


@pytest.mark.parametrize(
    ("name", "hexbytes"), [*list(XSENS_GOLDEN.items()), ("legacy", LEGACY_EULER), ("mt2", MT2_EULER)]
)
def test_xsens_frames_golden_both_directions(name: str, hexbytes: str) -> None:
    wire = h(hexbytes)
    [frame] = XsensParser().feed(wire)
    assert frame.encode() == wire


def test_xsens_command_frames_encode() -> None:
    assert XsensFrame(Mid.GO_TO_CONFIG).encode() == h("FA FF 30 00 D1")
    assert XsensFrame(Mid.GO_TO_MEASUREMENT).encode() == h("FA FF 10 00 F1")
    assert XsensFrame(Mid.REQ_DID).encode() == h("FA FF 00 00 01")
    cfg = LegacyOutputConfig()
    assert cfg.encode_mode().encode() == h("FA FF D0 02 00 04 2B")
    assert cfg.encode_settings().encode() == h("FA FF D2 04 00 00 00 05 26")


def test_legacy_mtdata_golden() -> None:
    cfg = LegacyOutputConfig()
    [frame] = XsensParser().feed(h(LEGACY_EULER))
    msg = MtData.decode(frame.data, cfg)
    assert msg == MtData((1.5, -2.25, 90.0), 0x0102)
    assert msg.encode(cfg).encode() == h(LEGACY_EULER)
    assert msg.euler(cfg) == EulerDeg(1.5, -2.25, 90.0, "NWU")


def test_legacy_layout_mismatch_is_clear() -> None:
    cfg = LegacyOutputConfig(settings=0x00000004)  # Euler, no sample counter: 12 bytes expected
    with pytest.raises(ProtocolError, match="MTData of 14 bytes"):
        MtData.decode(XsensParser().feed(h(LEGACY_EULER))[0].data, cfg)


def test_legacy_layout_with_temperature_calibrated_and_status() -> None:
    cfg = LegacyOutputConfig(mode=0x0001 | 0x0002 | 0x0004 | 0x0800, settings=0x00000005 | 0x40)
    prefix = struct.pack(">f", 25.5) + bytes(24)  # temperature + acc + gyr (mag disabled)
    msg = MtData((10.0, 20.0, 30.0), 7, prefix, b"\x01")
    frame = msg.encode(cfg)
    assert len(frame.data) == 4 + 24 + 12 + 1 + 2
    assert MtData.decode(frame.data, cfg) == msg


def test_mtdata2_euler_golden() -> None:
    [frame] = XsensParser().feed(h(MT2_EULER))
    msg = MtData2.decode(frame.data)
    assert msg.packet_counter == 0x0102
    assert msg.euler() == EulerDeg(1.5, -2.25, 90.0, "ENU")
    assert mtdata2_euler(EulerDeg(1.5, -2.25, 90.0, "ENU"), 0x0102).encode().encode() == h(MT2_EULER)


def test_mtdata2_real_captures() -> None:
    [quat] = XsensParser().feed(h(MT2_QUAT))
    q = MtData2.decode(quat.data)
    assert q.packet_counter == 18050
    assert q.encode() == quat
    e = q.euler()
    assert e is not None and e.reference == "ENU"
    [fixed] = XsensParser().feed(h(MT2_FIXED))
    f = MtData2.decode(fixed.data)
    assert f.packet_counter == 15325
    ef = f.euler()
    assert ef is not None
    assert ef.roll_deg == pytest.approx(-0.9826155, abs=1e-6)
    assert ef.pitch_deg == pytest.approx(-0.1385441, abs=1e-6)
    assert ef.yaw_deg == pytest.approx(115.7006302, abs=1e-6)
    assert f.encode().encode() == h(MT2_FIXED)


def test_heading_convention() -> None:
    assert heading_deg_to_yaw_rad(0.0) == 0.0
    assert heading_deg_to_yaw_rad(90.0) == pytest.approx(-math.pi / 2)  # east is clockwise
    assert heading_deg_to_yaw_rad(270.0) == pytest.approx(math.pi / 2)
    assert yaw_rad_to_heading_deg(math.pi / 2) == pytest.approx(270.0)
    att = attitude_from_degrees(90.0, 10.0, 5.0)  # nose up 10 deg, right side down 5 deg
    assert att.pitch_rad == pytest.approx(-math.radians(10.0))
    assert att.roll_rad == pytest.approx(math.radians(5.0))


@pytest.mark.parametrize("reference", ["ENU", "NED", "NWU"])
def test_xsens_reference_frames_agree_on_north(reference: str) -> None:
    yaw, pitch, roll = 0.3, -0.1, 0.2
    e = euler_from_attitude(yaw, pitch, roll, reference)  # type: ignore[arg-type]
    att = attitude_from_euler(e)
    assert (att.yaw_rad, att.pitch_rad, att.roll_rad) == pytest.approx((yaw, pitch, roll))
    facing_north = attitude_from_euler(EulerDeg(0.0, 0.0, 90.0 if reference == "ENU" else 0.0, reference))  # type: ignore[arg-type]
    assert facing_north.yaw_rad == pytest.approx(0.0)


def test_nmea_checksum_errors_counted_and_stream_resyncs() -> None:
    p = NmeaCompassParser()
    good = b"$HCHDT,86.2,T*15\r\n"
    out = p.feed(b"junk\x00\xff$HCHDT,86.2,T*16\r\n$HCHD" + good + b"$" + b"9" * 500 + b"\r\n" + good)
    assert out == [NmeaHeading("HDT", 86.2)] * 2
    assert p.checksum_errors == 1
    assert p.garbage_bytes == 6
    assert p.bad_lines == 2  # the cut-short sentence and the overlong one


def test_xsens_bad_checksum_and_oversized_frames() -> None:
    p = XsensParser(max_data_bytes=64)
    good = h(MT2_EULER)
    bad = bytearray(good)
    bad[10] ^= 0x01
    oversized = bytes([0xFA, 0xFF, 0x36, 0xFF, 0x10, 0x00])
    out = p.feed(bytes(bad) + oversized + good)
    assert [f.encode() for f in out] == [good]
    assert p.checksum_errors == 1 and p.too_long == 1


def test_extended_length_frame_round_trip() -> None:
    frame = XsensFrame(Mid.MT_DATA2, bytes(range(256)) * 2)
    wire = frame.encode()
    assert wire[3] == 0xFF and wire[4:6] == b"\x02\x00"
    assert XsensParser().feed(wire) == [frame]


def _nmea_stream() -> bytes:
    return b"".join((g[0] + "\r\n").encode() for g in NMEA_GOLDEN)


def _xsens_stream() -> bytes:
    return b"".join(h(x) for x in [*XSENS_GOLDEN.values(), LEGACY_EULER, MT2_EULER, MT2_QUAT, MT2_FIXED])


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    edges = [0, *points, len(data)]
    return [data[a:b] for a, b in itertools.pairwise(edges)]


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=10_000), max_size=40))
def test_any_chunking_decodes_identically(cuts: list[int]) -> None:
    for stream, make in ((_nmea_stream(), NmeaCompassParser), (_xsens_stream(), XsensParser)):
        whole = make().feed(stream)
        parser = make()
        pieces: list[object] = []
        for chunk in _chunks(stream, cuts):
            pieces += parser.feed(chunk)
        assert pieces == whole
        assert len(whole) > 10


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=600), st.lists(st.integers(min_value=0, max_value=20_000), max_size=8))
def test_garbage_and_bit_flips_never_raise_and_are_counted(garbage: bytes, flips: list[int]) -> None:
    nmea, xsens = bytearray(_nmea_stream()), bytearray(_xsens_stream())
    for stream in (nmea, xsens):
        for f in flips:
            stream[f % len(stream)] ^= 1 << (f % 8)
    p1, p2 = NmeaCompassParser(), XsensParser()
    out1 = p1.feed(garbage + bytes(nmea))
    out2 = p2.feed(garbage + bytes(xsens))
    assert len(out1) <= len(NMEA_GOLDEN)
    assert len(out2) <= len(XSENS_GOLDEN) + 4
    # a clean frame after the damage is always found once the buffer has drained
    assert p2.feed(bytes(2100) + h(MT2_EULER))[-1:] == [XsensParser().feed(h(MT2_EULER))[0]]
    assert p1.feed(b"\r\n$HCHDT,86.2,T*15\r\n")[-1:] == [NmeaHeading("HDT", 86.2)]


@settings(max_examples=150, deadline=None)
@given(st.integers(min_value=0, max_value=10_000), st.integers(min_value=0, max_value=7))
def test_a_single_bit_flip_loses_one_frame_and_is_counted(position: int, bit: int) -> None:
    for stream, make, total in (
        (bytearray(_xsens_stream()), XsensParser, len(XSENS_GOLDEN) + 4),
        (bytearray(_nmea_stream()), NmeaCompassParser, len(NMEA_GOLDEN)),
    ):
        stream[position % len(stream)] ^= 1 << bit
        parser = make()
        out = parser.feed(bytes(stream) + bytes(2100) + b"\n")
        assert len(out) <= total
        if isinstance(parser, XsensParser):
            # the 8-bit sum catches every single flip; a flipped length may swallow neighbours
            assert len(out) < total
            assert parser.checksum_errors + parser.too_long + parser.garbage_bytes > 0
        elif len(out) < total:
            assert parser.checksum_errors + parser.bad_lines + parser.garbage_bytes > 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=120), st.sampled_from([0x00000004, 0x00000005, 0x00000001, 0x00000105]))
def test_random_payloads_raise_only_protocol_errors(payload: bytes, settings_word: int) -> None:
    try:
        euler = MtData2.decode(payload).euler()
        if euler is not None:
            att = attitude_from_euler(euler)
            assert all(math.isfinite(a) for a in (att.yaw_rad, att.pitch_rad, att.roll_rad))
    except ProtocolError:
        pass
    cfg = LegacyOutputConfig(settings=settings_word)
    try:
        att = attitude_from_euler(MtData.decode(payload, cfg).euler(cfg))
        assert all(math.isfinite(a) for a in (att.yaw_rad, att.pitch_rad, att.roll_rad))
    except ProtocolError:
        pass


def test_nan_orientation_is_rejected() -> None:
    frame = mtdata2_euler(EulerDeg(float("nan"), 0.0, 0.0, "ENU")).encode()
    with pytest.raises(ProtocolError, match="non-finite"):
        attitude_from_euler(MtData2.decode(frame.data).euler())  # type: ignore[arg-type]
