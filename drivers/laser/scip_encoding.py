"""SCIP 2.0 character encoding, line checksums and data-block framing (pure functions).

Each character carries 6 bits (``char = value + 0x30``, most significant group first);
distances use 2 or 3 characters, timestamps 4. Every reply line ends with a one-character
SUM: ``(sum of the covered bytes & 0x3F) + 0x30``. Encoded range data is one character
stream cut into lines of 64 characters + SUM + LF; values may straddle line breaks.

The block functions are vectorised with numpy so a full 682-step reply decodes in a few
tens of microseconds.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from drivers.errors import ProtocolError

#: Data characters per line of an encoded data block.
LINE_CHARS = 64
_LINE_BYTES = LINE_CHARS + 2  # + SUM + LF
_LF = 0x0A

U8 = npt.NDArray[np.uint8]
U32 = npt.NDArray[np.uint32]


def checksum(data: bytes) -> int:
    """The SUM byte of ``data`` (0x30..0x6F)."""
    return (sum(data) & 0x3F) + 0x30


def with_sum(data: bytes) -> bytes:
    """``data`` followed by its SUM byte."""
    return data + bytes((checksum(data),))


def encode_int(value: int, width: int) -> bytes:
    """Encode ``value`` in ``width`` characters (2: 12 bits, 3: 18 bits, 4: 24 bits).

    Raises:
        ValueError: the value does not fit.
    """
    if not 0 <= value < 1 << (6 * width):
        raise ValueError(f"{value} does not fit in {width} SCIP characters")
    return bytes(((value >> (6 * (width - 1 - i))) & 0x3F) + 0x30 for i in range(width))


def decode_int(chars: bytes) -> int:
    """Decode SCIP characters to an integer.

    Raises:
        ProtocolError: a character is outside 0x30..0x6F.
    """
    value = 0
    for c in chars:
        if not 0x30 <= c <= 0x6F:
            raise ProtocolError(f"byte 0x{c:02x} is not a SCIP data character")
        value = (value << 6) | (c - 0x30)
    return value


def decode_values(chars: U8, width: int) -> U32:
    """Decode a flat array of data characters into ``len // width`` values (vectorised).

    Raises:
        ProtocolError: the length is not a multiple of ``width`` or a byte is out of range.
    """
    if chars.size % width:
        raise ProtocolError(f"{chars.size} data characters is not a multiple of {width}")
    six = chars - np.uint8(0x30)  # uint8 wraps bytes below 0x30 to >= 0xD0
    if six.size and int(six.max()) > 0x3F:
        raise ProtocolError("data block holds bytes outside the SCIP character range")
    groups = six.reshape(-1, width).astype(np.uint32)
    out = groups[:, 0].copy()
    for i in range(1, width):
        out <<= 6
        out |= groups[:, i]
    return out


def encode_values(values: npt.ArrayLike, width: int) -> U8:
    """Encode values into a flat array of ``width`` characters each (vectorised).

    Raises:
        ValueError: a value is negative or does not fit.
    """
    v = np.asarray(values, dtype=np.int64).ravel()
    if v.size and (v.min() < 0 or v.max() >= 1 << (6 * width)):
        raise ValueError(f"values do not fit in {width} SCIP characters")
    shifts = np.arange(width - 1, -1, -1, dtype=np.int64) * 6
    chars = ((v[:, None] >> shifts[None, :]) & 0x3F) + 0x30
    return chars.astype(np.uint8).ravel()


def frame_block(chars: U8) -> bytes:
    """Cut a character stream into SCIP data lines (64 chars + SUM + LF each, last shorter)."""
    n = int(chars.size)
    if n == 0:
        return b""
    full, rest = divmod(n, LINE_CHARS)
    rows = full + (1 if rest else 0)
    padded = np.zeros(rows * LINE_CHARS, dtype=np.uint8)
    padded[:n] = chars
    grid = padded.reshape(rows, LINE_CHARS)
    out = np.empty((rows, _LINE_BYTES), dtype=np.uint8)
    out[:, :LINE_CHARS] = grid
    out[:, LINE_CHARS] = ((grid.sum(axis=1, dtype=np.int64) & 0x3F) + 0x30).astype(np.uint8)
    out[:, LINE_CHARS + 1] = _LF
    flat = out.ravel()
    if not rest:
        return flat.tobytes()
    # Padding zeros add nothing to the last line's sum, so only its layout needs fixing.
    last_sum, last = out[-1, LINE_CHARS], grid[-1, :rest]
    tail = np.concatenate([last, np.array([last_sum, _LF], dtype=np.uint8)])
    return flat[: full * _LINE_BYTES].tobytes() + tail.tobytes()


class BlockError(ProtocolError):
    """A data block is malformed; ``checksum`` tells whether a SUM was wrong."""

    def __init__(self, message: str, checksum: bool) -> None:
        super().__init__(message)
        self.checksum = checksum


def unframe_block(block: bytes, max_line_chars: int = LINE_CHARS) -> U8:
    """Check every line's SUM and return the concatenated data characters.

    ``block`` is the data lines exactly as received, each ending in LF. Lines may be any
    length up to ``max_line_chars`` data characters (the URG sends 64).

    Raises:
        BlockError: a line is empty or too long (``checksum=False``), or a SUM is wrong
            (``checksum=True``).
    """
    n = len(block)
    if n == 0:
        return np.empty(0, dtype=np.uint8)
    if block[-1] != _LF:
        raise BlockError("data block does not end with LF", checksum=False)
    full, rest = divmod(n, _LINE_BYTES)
    lines = full + (1 if rest else 0)
    # Fast path (the URG's own layout): LFs exactly every 66 bytes and at the very end.
    # Both tests are C-level byte operations; anything else takes the line-by-line path.
    regular = (
        rest != 1
        and rest != 2
        and block.count(b"\n") == lines
        and block[_LINE_BYTES - 1 :: _LINE_BYTES] == b"\n" * full
    )
    if not regular:
        return _unframe_slow(block, max_line_chars)
    arr = np.frombuffer(block, dtype=np.uint8)
    grid = arr[: full * _LINE_BYTES].reshape(full, _LINE_BYTES)
    data = grid[:, :LINE_CHARS]
    sums = (data.sum(axis=1, dtype=np.uint32) & 0x3F) + 0x30
    if not np.array_equal(sums, grid[:, LINE_CHARS]):
        raise BlockError("data line SUM mismatch", checksum=True)
    if not rest:
        return data.ravel()
    last = block[full * _LINE_BYTES : n - 2]
    if checksum(last) != block[n - 2]:
        raise BlockError("data line SUM mismatch", checksum=True)
    out = np.empty(full * LINE_CHARS + len(last), dtype=np.uint8)
    out[: full * LINE_CHARS] = data.ravel()
    out[full * LINE_CHARS :] = np.frombuffer(last, dtype=np.uint8)
    return out


def _unframe_slow(block: bytes, max_line_chars: int) -> U8:
    out = bytearray()
    for line in block[:-1].split(b"\n"):
        if len(line) < 2:
            raise BlockError("empty data line", checksum=False)
        if len(line) - 1 > max_line_chars:
            raise BlockError(f"data line longer than {max_line_chars} characters", checksum=False)
        if checksum(line[:-1]) != line[-1]:
            raise BlockError("data line SUM mismatch", checksum=True)
        out += line[:-1]
    return np.frombuffer(bytes(out), dtype=np.uint8)
