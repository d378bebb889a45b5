"""What every benchmark figure was measured on, and where the real inputs come from.

Each section returns, beside its figures, one ``<section>_inputs`` entry: a dict from a
key pattern (``fnmatch``, e.g. ``laser_pty_*``) to what the figures it matches were
measured on, e.g. ``"exp2.dat from $AMR_SHARED_DATA (/work/shared/data), 641 scans"``.
:func:`with_inputs` checks that every figure is described by exactly one pattern.

Real logs come from ``$AMR_SHARED_DATA`` (default ``../shared/data`` beside the repository);
package code never reads ``tests/fixtures``. A missing log raises :class:`BenchError`
(``amr-console bench`` reports it and exits non-zero) instead of quietly measuring
something else.
"""

from __future__ import annotations

import fnmatch
import os
from pathlib import Path
from typing import Any

from server.errors import BenchError

DATA_ENV = "AMR_SHARED_DATA"
_REPO = Path(__file__).resolve().parent.parent.parent


def shared_data_dir() -> Path:
    """``$AMR_SHARED_DATA``, else ``shared/data`` beside the repository."""
    return Path(os.environ.get(DATA_ENV, str(_REPO.parent / "shared" / "data")))


def shared_file(relative: str, data_dir: Path | None = None) -> Path:
    """The file ``relative`` (e.g. ``breezyslam-mines/exp2.dat``) in the shared data.

    Raises:
        BenchError: it is not there (the message says where it was looked for).
    """
    folder = shared_data_dir() if data_dir is None else data_dir
    path = folder / relative
    if not path.is_file():
        raise BenchError(
            f"{relative} not found in {folder}: set ${DATA_ENV} to the folder holding the real logs "
            "(breezyslam-mines/, freiburg-slam-benchmark/)"
        )
    return path


def describe_log(path: Path, count: int, unit: str = "scans", data_dir: Path | None = None) -> str:
    """``breezyslam-mines/exp2.dat from $AMR_SHARED_DATA (/dir), 641 scans``, or the plain
    path when the log is not in the shared data (given explicitly, as tests do)."""
    folder = shared_data_dir() if data_dir is None else data_dir
    if path.is_relative_to(folder):
        where = f"${DATA_ENV} ({folder})" if data_dir is None else str(folder)
        return f"{path.relative_to(folder)} from {where}, {count} {unit}"
    return f"{path}, {count} {unit}"


def with_inputs(section: str, figures: dict[str, Any], inputs: dict[str, str]) -> dict[str, Any]:
    """``figures`` plus ``<section>_inputs`` = ``inputs``, after checking that every figure
    key matches exactly one pattern of ``inputs`` and every pattern matches a figure.

    Raises:
        ValueError: a figure without a described input, or one described twice (a bug in
            the section, caught by its test).
    """
    for key in figures:
        matched = [pattern for pattern in inputs if fnmatch.fnmatchcase(key, pattern)]
        if len(matched) != 1:
            raise ValueError(f"bench {section}: figure {key!r} matches input patterns {matched}")
    unused = [p for p in inputs if not any(fnmatch.fnmatchcase(k, p) for k in figures)]
    if unused:
        raise ValueError(f"bench {section}: input patterns {unused} match no figure")
    return {**figures, f"{section}_inputs": dict(inputs)}
