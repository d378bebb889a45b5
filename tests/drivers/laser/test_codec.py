"""SCIP 2.0 codec: golden bytes both ways (protocols.md 1.9 A-B), limits, chunking, garbage."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import ProtocolError
from drivers.laser.codec import (
    ScipParser,
    encode_info,
    encode_scan,
    encode_status,
    encode_time,
    parse_reply,
)
from drivers.laser.messages import (
    Command,
    ScanCommand,
    ScanReply,
    SensorParams,
    SensorStatus,
    StatusReply,
    TimeReply,
    VersionInfo,
    status_meaning,
    value_count,
)
from drivers.laser.scip_encoding import (
    BlockError,
    checksum,
    decode_int,
    decode_values,
    encode_int,
    encode_values,
    frame_block,
    unframe_block,
)
from drivers.laser.scip_kernel import decode_block

VV = (
    b"VV\n00P\nVEND:Hokuyo Automatic Co.,Ltd.;[\nPROD:SOKUIKI Sensor URG-04LX;[\n"
    b"FIRM:3.1.00(18/Jan./2007);`\nPROT:SCIP 2.0;N\nSERI:H0614967;V\n\n"
)
PP = (
    b"PP\n00P\nMODL:URG-04LX(Hokuyo Automatic Co.,Ltd.);N\nDMIN:20;4\nDMAX:5600;_\n"
    b"ARES:1024;\\\nAMIN:44;7\nAMAX:725;o\nAFRT:384;6\nSCAN:600;e\n\n"
)
II = (
    b"II\n00P\nMODL:URG-04LX(Hokuyo Automatic Co.,Ltd.);N\nLASR:OFF;7\n"
    b"SCSP:Initial(600[rpm])<-Default setting by user;A\nMESM:IDLE;:\n"
    b"SBPS:19200[bps]<-Default setting by user;A\nTIME:081615;N\nSTAT:Sensor works well.;8\n\n"
)
# Hand-checked: "1Dh"=5432, "00D"=20, "000"=0; SUM(1Dh00D000)=529&63+48='A'; SUM(m2@0)='?'.
GD_SMALL = b"GD0044004601\n00P\nm2@0?\n1Dh00D000A\n\n"
# 2-char: "CB"=1234, "oo"=4095, "0C"=19, "0D"=20; SUM=586&63+48=':'.
MS_SMALL = b"MS0044004701101\n99b\nm2@0?\nCBoo0C0D:\n\n"


def full_gd(values: np.ndarray, stamp_ms: int = 1000, echo: bytes = b"GD0044072500") -> bytes:
    return encode_scan(echo, "00", stamp_ms, values, 3)


def test_example_a_encodings() -> None:
    assert decode_int(b"CB") == 1234
    assert decode_int(b"1Dh") == 5432
    assert decode_int(b"m2@0") == 16_000_000
    assert encode_int(1234, 2) == b"CB"
    assert encode_int(5432, 3) == b"1Dh"
    assert encode_int(16_000_000, 4) == b"m2@0"
    assert chr(checksum(b"00")) == "P" and chr(checksum(b"99")) == "b" and chr(checksum(b"0E")) == "e"


STATUS_SUMS = "00P 01Q 02R 03S 04T 05U 06V 07W 10Q 98a 99b 0Aa 0Bb 0Cc 0Dd 0Ee 0Ff 0Gg 0Hh 0Ii 0Ll 0Mm"


@pytest.mark.parametrize("pair", STATUS_SUMS.split())
def test_status_line_sums(pair: str) -> None:
    assert encode_status(b"BM", pair[:2]) == b"BM\n" + pair.encode() + b"\n\n"
    reply = parse_reply(b"BM\n" + pair.encode() + b"\n")
    assert reply == StatusReply("BM", pair[:2])


def test_encode_int_rejects_overflow() -> None:
    with pytest.raises(ValueError, match="does not fit"):
        encode_int(4096, 2)
    with pytest.raises(ProtocolError, match="not a SCIP data character"):
        decode_int(b"0\x7f")


def test_example_b_vv_both_directions() -> None:
    (reply,) = ScipParser().feed(VV)
    assert reply == VersionInfo(
        "Hokuyo Automatic Co.,Ltd.", "SOKUIKI Sensor URG-04LX", "3.1.00(18/Jan./2007)", "SCIP 2.0", "H0614967"
    )
    assert (
        encode_info(
            b"VV",
            list(
                zip(
                    VersionInfo.KEYS,
                    (reply.vendor, reply.product, reply.firmware, reply.protocol, reply.serial),
                    strict=True,
                )
            ),
        )
        == VV
    )


def test_example_b_pp_both_directions() -> None:
    (reply,) = ScipParser().feed(PP)
    assert reply == SensorParams("URG-04LX(Hokuyo Automatic Co.,Ltd.)", 20, 5600, 1024, 44, 725, 384, 600)
    fields = [("MODL", reply.model)] + [
        (k, str(v))
        for k, v in zip(
            SensorParams.KEYS[1:],
            (reply.dmin_mm, reply.dmax_mm, reply.ares, reply.amin, reply.amax, reply.afrt, reply.scan_rpm),
            strict=True,
        )
    ]
    assert encode_info(b"PP", fields) == PP


def test_example_b_ii_both_directions() -> None:
    (reply,) = ScipParser().feed(II)
    assert isinstance(reply, SensorStatus)
    assert reply.laser == "OFF" and reply.time_ms == 0x081615
    assert reply.bit_rate == "19200[bps]<-Default setting by user"  # comment is inside the SUM
    fields = [
        ("MODL", reply.model),
        ("LASR", reply.laser),
        ("SCSP", reply.scan_speed),
        ("MESM", reply.measure_mode),
        ("SBPS", reply.bit_rate),
        ("TIME", f"{reply.time_ms:06X}"),
        ("STAT", reply.status),
    ]
    assert encode_info(b"II", fields) == II


def test_info_sum_may_be_a_semicolon() -> None:
    line = b"TIME:000002"
    assert checksum(line) == ord(";")  # the case that broke a naive rpartition(';')
    (reply,) = ScipParser().feed(II.replace(b"TIME:081615;N", line + b";;"))
    assert isinstance(reply, SensorStatus) and reply.time_ms == 2


def test_golden_gd_both_directions() -> None:
    assert encode_scan(b"GD0044004601", "00", 16_000_000, [5432, 20, 0], 3) == GD_SMALL
    (reply,) = ScipParser().feed(GD_SMALL)
    assert reply == ScanReply("GD", 44, 46, 1, 0, 16_000_000, np.array([5432, 20, 0], dtype=np.uint32))
    assert ScanCommand("GD", 44, 46, 1).encode() == b"GD0044004601\n"


def test_golden_ms_both_directions() -> None:
    assert encode_scan(b"MS0044004701101", "99", 16_000_000, [1234, 4095, 19, 20], 2) == MS_SMALL
    (reply,) = ScipParser().feed(MS_SMALL)
    assert reply == ScanReply("MS", 44, 47, 1, 1, 16_000_000, np.array([1234, 4095, 19, 20], dtype=np.uint32))
    assert ScanCommand("MS", 44, 47, 1, interval=1, count=1).encode() == b"MS0044004701101\n"


def test_full_scan_sizes_and_split_values() -> None:
    values = (np.arange(682) * 8).astype(np.uint32)
    data = full_gd(values)
    assert len(data) == 2134  # the size real URG-04LX GD replies have
    lines = data.split(b"\n")
    assert [len(x) for x in lines[3:-2]] == [65] * 31 + [63]
    # value 21 straddles the first line break: chars 63..65 of the stream
    assert lines[3][63:64] + lines[4][:2] == encode_int(int(values[21]), 3)
    (reply,) = ScipParser().feed(data)
    assert isinstance(reply, ScanReply) and np.array_equal(reply.ranges_mm, values)
    ms = encode_scan(b"MS0044072500000", "99", 5, values % 4096, 2)
    assert [len(x) for x in ms.split(b"\n")[3:-2]] == [65] * 21 + [21]


def test_tm1_and_status_only_replies() -> None:
    assert encode_time(b"TM1", 16_000_000) == b"TM1\n00P\nm2@0?\n\n"
    parser = ScipParser()
    got = parser.feed(b"TM1\n00P\nm2@0?\n\nSCIP2.0\n0\n\nQT\nE\n\nMD0044072501000\n00P\n\n")
    assert got == [
        TimeReply(16_000_000),
        StatusReply("SCIP2.0", "0"),
        StatusReply("QT", "E"),
        StatusReply("MD0044072501000", "00"),
    ]
    assert got[1].ok and not got[2].ok  # type: ignore[union-attr]


def test_string_tag_is_split_from_the_echo() -> None:
    (reply,) = ScipParser().feed(b"BM;hello\n02R\n\n")
    assert reply == StatusReply("BM", "02", "hello")
    assert Command("BM", tag="hello").encode() == b"BM;hello\n"
    with pytest.raises(ValueError, match="invalid command string"):
        Command("BM", tag="x" * 17).encode()


def test_status_meanings() -> None:
    assert status_meaning("GD", "10") == "laser is off (send BM first)"
    assert status_meaning("MD", "07") == "number of scans has a non-numeric value"
    assert status_meaning("MD", "55").startswith("hardware trouble")
    assert status_meaning("BM", "02") == "laser is already on"
    assert status_meaning("SS", "04") == "bit rate not compatible with the sensor"
    assert status_meaning("TM", "04") == "time requested while not in adjust mode"
    assert status_meaning("XX", "0E") == "undefined command (2)"
    assert "unknown" in status_meaning("VV", "77")
    err = StatusReply("GD0044072500", "10").error()
    assert (err.command, err.status) == ("GD", "10") and "laser is off" in str(err)


def test_value_count_keeps_the_partial_cluster() -> None:
    assert value_count(44, 725, 3) == 228  # the paper's scans
    assert value_count(44, 725, 1) == value_count(44, 725, 0) == 682


def test_bad_sums_and_values_are_counted_not_raised() -> None:
    parser = ScipParser()
    bad = bytearray(GD_SMALL)
    bad[-3] ^= 0x01  # the data line SUM
    assert parser.feed(bytes(bad)) == [] and parser.checksum_errors == 1
    bad = bytearray(GD_SMALL)
    bad[21] ^= 0x01  # the timestamp SUM
    assert parser.feed(bytes(bad)) == [] and parser.checksum_errors == 2
    wrong_count = GD_SMALL.replace(b"GD0044004601", b"GD0044004801")
    assert parser.feed(wrong_count) == [] and parser.resyncs == 1
    assert "expected 5" in (parser.last_error or "")
    assert len(parser.feed(GD_SMALL)) == 1


def test_oversize_reply_is_dropped_and_bounded() -> None:
    parser = ScipParser(max_reply_bytes=3000)
    for _ in range(10):
        parser.feed(b"\x00A" * 400)  # no LF at all
        assert parser.buffered <= 3000
    assert parser.oversize == 1
    # the next reply end ends the junk; the reply after it decodes
    assert parser.feed(b"\n\n" + VV) != []
    long_line = ScipParser(max_line_bytes=64)
    assert long_line.feed(b"VV\n00P\nVEND:" + b"x" * 80 + b";0\n\n") == []
    assert long_line.resyncs == 1


def test_block_layouts_and_errors() -> None:
    values = np.arange(100, dtype=np.uint32) * 37
    chars = encode_values(values, 3)
    block = frame_block(chars)
    assert np.array_equal(unframe_block(block), chars)
    assert np.array_equal(decode_block(block, 3), values)
    # a device with shorter lines (not the URG's 64) still decodes (slow path)
    short = b"".join(
        chars[i : i + 10].tobytes() + bytes((checksum(chars[i : i + 10].tobytes()),)) + b"\n"
        for i in range(0, chars.size, 10)
    )
    assert np.array_equal(unframe_block(short), chars)
    assert np.array_equal(decode_block(short, 3), values)
    with pytest.raises(BlockError, match="longer than"):
        decode_block(block, 3, max_line_chars=32)
    with pytest.raises(ProtocolError, match="multiple of 3"):
        decode_block(frame_block(chars[:-1]), 3)
    with pytest.raises(ProtocolError, match="outside"):
        decode_values(np.frombuffer(b"0\x20\x30", dtype=np.uint8), 3)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, (1 << 18) - 1), min_size=1, max_size=800), st.sampled_from([2, 3]))
def test_kernel_and_numpy_reference_agree(values: list[int], width: int) -> None:
    v = np.array(values, dtype=np.uint32) % (1 << (6 * width))
    block = frame_block(encode_values(v, width))
    assert np.array_equal(decode_block(block, width), v)
    assert np.array_equal(decode_values(unframe_block(block), width), v)


def _stream() -> tuple[bytes, int]:
    rng = np.random.default_rng(7)
    parts = [VV, PP, II, b"MD0044072503000\n00P\n\n"]
    for i in range(3):
        values = rng.integers(0, 5600, 228).astype(np.uint32)
        parts.append(encode_scan(b"MD0044072503000", "99", 100 * i, values, 3))
    parts.append(full_gd(rng.integers(0, 5600, 682).astype(np.uint32)))
    return b"".join(parts), len(parts)


STREAM, STREAM_REPLIES = _stream()
WHOLE = ScipParser().feed(STREAM)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.integers(1, len(STREAM) - 1), max_size=40))
def test_any_chunking_decodes_identically(cuts: list[int]) -> None:
    parser = ScipParser()
    got = []
    edges = [0, *sorted(set(cuts)), len(STREAM)]
    for a, b in itertools.pairwise(edges):
        got += parser.feed(STREAM[a:b])
    assert got == WHOLE and len(got) == STREAM_REPLIES
    assert parser.checksum_errors == parser.resyncs == 0


def test_byte_at_a_time() -> None:
    parser = ScipParser()
    got = []
    for i in range(len(STREAM)):
        got += parser.feed(STREAM[i : i + 1])
    assert got == WHOLE


@settings(max_examples=80, deadline=None)
@given(st.binary(max_size=3000), st.integers(0, 2))
def test_garbage_never_raises_and_parsing_recovers(garbage: bytes, where: int) -> None:
    parser = ScipParser()
    before = parser.feed([b"", VV, GD_SMALL][where])
    parser.feed(garbage)
    # the end of a reply ("\n\n") always brings the parser back in step
    after = parser.feed(b"\n\n" + GD_SMALL)
    assert after[-1] == WHOLE_SMALL
    assert len(before) == (0 if where == 0 else 1)
    assert parser.buffered == 0


WHOLE_SMALL = ScipParser().feed(GD_SMALL)[0]


@settings(max_examples=150, deadline=None)
@given(st.integers(0, len(STREAM) * 8 - 1))
def test_bit_flip_drops_and_counts_or_keeps_the_data(bit: int) -> None:
    data = bytearray(STREAM)
    data[bit // 8] ^= 1 << (bit % 8)
    parser = ScipParser()
    got = parser.feed(bytes(data) + b"\n\n" + GD_SMALL)
    assert got[-1] == WHOLE_SMALL
    got = got[:-1]
    dropped = STREAM_REPLIES - len(got)
    if dropped:
        assert parser.checksum_errors + parser.resyncs >= 1
    # whatever survived carries exactly the original values (a flip may only touch an echo digit
    # that leaves the window equivalent, e.g. cluster 01 -> 00)
    originals = [r for r in WHOLE if isinstance(r, ScanReply)]
    for r in got:
        if isinstance(r, ScanReply):
            assert any(np.array_equal(r.ranges_mm, o.ranges_mm) for o in originals)


def _frame_with_width(chars: np.ndarray, width: int) -> bytes:
    out = bytearray()
    for i in range(0, chars.size, width):
        line = chars[i : i + width].tobytes()
        out += line + bytes((checksum(line),)) + b"\n"
    return bytes(out)


def test_short_lines_that_align_with_the_fast_path_still_decode() -> None:
    # 31 chars + SUM + LF = 33 bytes: every second LF sits where a 64-char line's would
    values = np.arange(62, dtype=np.uint32) * 91
    chars = encode_values(values, 3)
    block = _frame_with_width(chars, 31)
    assert block[65] == 0x0A
    assert np.array_equal(decode_block(block, 3), values)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.integers(0, 4095), min_size=1, max_size=300),
    st.integers(1, 64),
    st.sampled_from([2, 3]),
)
def test_any_line_width_up_to_64_decodes(values: list[int], line_chars: int, width: int) -> None:
    v = np.array(values, dtype=np.uint32)
    block = _frame_with_width(encode_values(v, width), line_chars)
    assert np.array_equal(decode_block(block, width), v)
    assert np.array_equal(decode_values(unframe_block(block), width), v)


@pytest.mark.parametrize(
    ("command", "wire"),
    [
        (Command("VV"), b"VV\n"),
        (Command("PP"), b"PP\n"),
        (Command("II"), b"II\n"),
        (Command("BM"), b"BM\n"),
        (Command("QT"), b"QT\n"),
        (Command("RS"), b"RS\n"),
        (Command("TM", "0"), b"TM0\n"),
        (Command("TM", "1", tag="a"), b"TM1;a\n"),
        (Command("TM", "2"), b"TM2\n"),
        (Command("SS", "115200"), b"SS115200\n"),
        (Command("CR", "00"), b"CR00\n"),
        (Command("HS", "1"), b"HS1\n"),
        (Command("SCIP2.0"), b"SCIP2.0\n"),
        (ScanCommand("GD"), b"GD0044072501\n"),
        (ScanCommand("GS", 0, 768, 0), b"GS0000076800\n"),
        (ScanCommand("MD", 44, 725, 1, 0, 0), b"MD0044072501000\n"),  # urg_library's request
        (ScanCommand("MS", 100, 200, 3, 9, 99, tag="x"), b"MS0100020003999;x\n"),
    ],
)
def test_command_golden_bytes(command: Command | ScanCommand, wire: bytes) -> None:
    assert command.encode() == wire


@pytest.mark.parametrize(
    "bad",
    [
        ScanCommand("GE"),
        ScanCommand("GD", 100, 50),
        ScanCommand("GD", 0, 769),
        ScanCommand("MD", cluster=100),
        ScanCommand("MD", interval=10),
    ],
)
def test_scan_command_limits(bad: ScanCommand) -> None:
    with pytest.raises(ValueError, match=r"scan command|steps|cluster"):
        bad.encode()
