"""The hot path of scan decoding: SUM check + 6-bit decode of a data block in one pass.

A numba kernel rather than numpy: a full 682-step block is only ~2 kB, so a chain of ~20
small numpy calls spends most of its time in per-call overhead (and much more so on a
loaded 2-core robot PC); one compiled pass is ~5x faster. ``drivers.laser.scip_encoding`` keeps
the pure-numpy implementation, which the tests use as the reference.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from drivers.errors import ProtocolError
from drivers.laser.scip_encoding import LINE_CHARS, BlockError

_BAD_CHAR, _BAD_SUM, _BAD_LINE, _BAD_WIDTH = -1, -2, -3, -4


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _decode_block(
    block: npt.NDArray[np.uint8], width: int, max_line: int, out: npt.NDArray[np.uint32]
) -> int:
    n = block.size
    chars = np.empty(n, dtype=np.uint8)
    nc = 0
    i = 0
    while i < n:
        # Fast path: the URG's full line (max_line chars + SUM + LF). An LF inside it shows
        # up as a bad character below, and the line is then re-cut the slow way.
        j = i + max_line + 1
        fast = j < n and block[j] == 10
        if not fast:
            j = _line_end(block, i)
            if j < 0 or j - i < 2 or j - i - 1 > max_line:
                return _BAD_LINE
        total, bad = _take(block, i, j - 1, chars, nc)
        if bad and fast:
            j = _line_end(block, i)
            if j < 0 or j - i < 2:
                return _BAD_LINE
            total, bad = _take(block, i, j - 1, chars, nc)
        if bad:
            return _BAD_CHAR
        if (total & 63) + 48 != block[j - 1]:
            return _BAD_SUM
        nc += j - 1 - i
        i = j + 1
    if nc % width:
        return _BAD_WIDTH
    k = nc // width
    if k > out.size:
        return _BAD_WIDTH
    for v in range(k):
        value = np.uint32(0)
        for c in range(width):
            value = (value << np.uint32(6)) | np.uint32(chars[v * width + c])
        out[v] = value
    return k


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _line_end(block: npt.NDArray[np.uint8], i: int) -> int:
    for j in range(i, block.size):
        if block[j] == 10:
            return j
    return -1


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _take(
    block: npt.NDArray[np.uint8], i: int, j: int, chars: npt.NDArray[np.uint8], nc: int
) -> tuple[int, int]:
    """Copy block[i:j] as 6-bit values to chars[nc:]; return (byte sum, bad-byte flag)."""
    total = 0
    bad = 0
    for q in range(i, j):
        c = block[q]
        total += c
        # bytes outside 0x30..0x6F set bit 6 or 7 of (c - 0x30) (wrapping below 0x30)
        bad |= (c - 48) & 0xC0
        chars[nc + q - i] = c - 48
    return total, bad


def decode_block(block: bytes, width: int, max_line_chars: int = LINE_CHARS) -> npt.NDArray[np.uint32]:
    """Check the SUM of every data line of ``block`` and decode its ``width``-char values.

    ``block`` is the data lines exactly as received (each ``data SUM LF``); values may
    straddle line breaks.

    Raises:
        BlockError: bad SUM (``checksum=True``), or an empty/over-long line.
        ProtocolError: a byte outside the SCIP range or a character count that is not a
            multiple of ``width``.
    """
    arr = np.frombuffer(block, dtype=np.uint8)
    out = np.empty(len(block) // width + 1, dtype=np.uint32)
    k = int(_decode_block(arr, width, max_line_chars, out))
    if k >= 0:
        return out[:k]
    if k == _BAD_SUM:
        raise BlockError("data line SUM mismatch", checksum=True)
    if k == _BAD_LINE:
        raise BlockError(
            f"empty, unterminated or longer than {max_line_chars} chars data line", checksum=False
        )
    if k == _BAD_CHAR:
        raise ProtocolError("data block holds bytes outside the SCIP character range")
    raise ProtocolError(f"data characters are not a multiple of {width}")


def warm_up() -> None:
    """Compile (or load the cached) kernel now, so the first real scan is not late."""
    decode_block(b"000@\n", 3)
