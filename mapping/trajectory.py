"""TUM trajectory files: ``t x y z qx qy qz qw``, one pose per line (loadable by evo).

Timestamps are written as exact decimal seconds from the integer ns stamps (no float
rounding), positions with full float precision, planar headings as a quaternion about z.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TextIO

from mapping.errors import LogFormatError
from mapping.logs.events import ns_to_seconds_text, seconds_text_to_ns
from mapping.types import Pose2D

MAX_LINE_CHARS = 4096


def tum_line(stamp_ns: int, pose: Pose2D) -> str:
    """One TUM line (without the newline) for a planar pose."""
    half = 0.5 * pose.theta_rad
    return (
        f"{ns_to_seconds_text(stamp_ns)} {pose.x_m!r} {pose.y_m!r} 0.0 "
        f"0.0 0.0 {math.sin(half)!r} {math.cos(half)!r}"
    )


def write_tum(out: TextIO, trajectory: Iterable[tuple[int, Pose2D]]) -> int:
    """Write ``(stamp_ns, T_world_robot)`` pairs to an open text file; return the line count."""
    count = 0
    for stamp_ns, pose in trajectory:
        out.write(tum_line(stamp_ns, pose))
        out.write("\n")
        count += 1
    return count


def text_rows(path: str | Path, n_fields: int, layout: str) -> Iterator[tuple[str, list[str]]]:
    """Yield ``(where, tokens)`` for each data line of a whitespace-separated text file.

    Blank lines and ``#`` comments are skipped; ``where`` is ``file:line`` for error messages.

    Raises:
        LogFormatError: a line that is too long or has another number of fields than
            ``n_fields`` (``layout`` names them in the message).
    """
    path = Path(path)
    with path.open("r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            where = f"{path}:{lineno}"
            if len(line) > MAX_LINE_CHARS:
                raise LogFormatError(f"{where}: line longer than {MAX_LINE_CHARS} characters")
            tokens = line.split()
            if not tokens or tokens[0].startswith("#"):
                continue
            if len(tokens) != n_fields:
                raise LogFormatError(f"{where}: expected {n_fields} fields ({layout}), got {len(tokens)}")
            yield where, tokens


def read_tum(path: str | Path) -> list[tuple[int, Pose2D]]:
    """Read a TUM file (``#`` comments allowed) into ``(stamp_ns, Pose2D)`` pairs.

    The heading is the rotation about z of the quaternion (3-D poses are projected).

    Raises:
        LogFormatError: a malformed line (names the file and the line).
    """
    poses: list[tuple[int, Pose2D]] = []
    for where, tokens in text_rows(path, 8, "t x y z qx qy qz qw"):
        try:
            stamp_ns = seconds_text_to_ns(tokens[0])
            x, y, _, qx, qy, qz, qw = (float(t) for t in tokens[1:])
        except ValueError as exc:
            raise LogFormatError(f"{where}: not a number ({exc})") from exc
        if not all(math.isfinite(v) for v in (x, y, qx, qy, qz, qw)):
            raise LogFormatError(f"{where}: non-finite value")
        if qx == qy == qz == qw == 0.0:
            raise LogFormatError(f"{where}: zero quaternion")
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        poses.append((stamp_ns, Pose2D(x, y, yaw)))
    return poses
