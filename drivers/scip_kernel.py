"""The hot path of scan decoding: SUM check + 6-bit decode of a data block in one pass.

A numba kernel rather than numpy: a full 682-step block is only ~2 kB, so a chain of ~20
small numpy calls spends most of its time in per-call overhead (and much more so on a
loaded 2-core robot PC); one compiled pass is ~5x faster. ``drivers.scip_encoding`` keeps
the pure-numpy implementation, which the tests use as the reference.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from drivers.errors import ProtocolError
from drivers.scip_encoding import LINE_CHARS, BlockError

_BAD_CHAR, _BAD_SUM, _BAD_LINE, _BAD_WIDTH = -1, -2, -3, -4


@numba.njit(cache=True, nogil=True)
def _decode_block(
    block: npt.NDArray[np.uint8], width: int, max_line: int, out: npt.NDArray[np.uint32]
) -> int:
    n = block.size
    i = 0
    k = 0
    value = 0
    have = 0
    while i < n:
        j = i
        while j < n and block[j] != 10:
            j += 1
        if j >= n or j - i < 2 or j - i - 1 > max_line:
            return _BAD_LINE
        total = 0
        for q in range(i, j - 1):
            c = int(block[q])
            if c < 48 or c > 111:
                return _BAD_CHAR
            total += c
            value = (value << 6) | (c - 48)
            have += 1
            if have == width:
                if k >= out.size:
                    return _BAD_WIDTH
                out[k] = value
                k += 1
                value = 0
                have = 0
        if (total & 63) + 48 != block[j - 1]:
            return _BAD_SUM
        i = j + 1
    if have:
        return _BAD_WIDTH
    return k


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
