"""Scan preprocessing (paper section 3.1): raw ranges -> ``Beams`` ready for the grid.

Steps, in order, for one scan (all vectorised, decisions taken on the raw scan):

1. Validity. A URG-04LX value below ``min_valid_mm`` (20 mm) is an error code, never a
   distance; 0 means no echo. Both count as "no reading" (0) for the noise rules.
2. The paper's two isolated-noise rules, applied to the readings as they came in (so the
   result does not depend on the order of evaluation):
   ``d[n-1] != 0, d[n] == 0, d[n+1] != 0 -> d[n] = (d[n-1] + d[n+1]) / 2`` and
   ``d[n-1] == 0, d[n] != 0, d[n+1] == 0 -> d[n] = 0``. The first and last beams have one
   neighbour only and are left alone.
3. The out-of-range rule: ``d > d_th`` becomes a free ray flagged "no obstacle"
   (``hit = False``) that reaches the reading itself, capped at ``out_of_range_free_mm``
   (5600 mm, the URG-04LX's farthest reading). The paper writes it as ``d_n = 5600``; taken
   literally, a 4.5 m echo off a wall would clear the wall and 1.1 m behind it. A reading
   says nothing about the space beyond its echo, so the ray stops there (and the grid leaves
   the echo's cell alone). In the default ``sim-eval`` run the literal rule cleared the
   room behind the office walls and most of the wall cells the map missed.
4. Beams still without a reading follow ``no_return``: ``"skip"`` drops them, ``"free"``
   turns the no-echo ones (value exactly 0) into free rays to ``d_th``. Error codes are never
   free rays: "too close" or "too bright" says nothing about free space.
5. Hits closer than ``min_hit_mm`` are dropped (the robot's own body), and with
   ``margin_beams = k`` the first and last k beams are dropped.

Choice of the ``no_return`` default, measured on the Mines logs (``breezyslam-mines``): maps
built from encoder dead reckoning on an 800 x 800 grid at 0.05 m with the default sensor
model (p_hit 0.7, p_miss 0.4), everything else equal. 55 % of the exp2 readings (52 % in
exp1) are 0 and 2.5 % are error codes; the zeros are not only open space (the URG-04LX also
gets no echo from dark or glancing surfaces), so they come in runs along walls. With
``"free"`` (free rays to d_th = 4 m) the occupied cells (p >= 0.65) fall from 4218 to 970
on exp2 and from 4713 to 978 on exp1 (with p_hit 0.9: 7795 to 2373 and 8136 to 2089;
re-measured after step 3 and the grid stopped clearing echo cells): the walls are erased,
and the exp2 map turns into one white blob bounded by 4 m arcs. With ``"skip"`` the walls
stay continuous and the free space is still filled by the beams that do return. So the
default is ``"skip"``.

``d_th`` defaults to 4000 mm, the URG-04LX's specified range (it reports up to 5.6 m, less
accurately). On exp2 that rule turns the 2.4 % of readings above 4 m into free rays; with
d_th = 5600 those readings become hits instead (4939 occupied cells instead of 4218), many
of them scattered specks outside the walls. While those free rays still ran to 5.6 m
whatever the reading (the literal rule of step 3), exp2 kept only 3520 occupied cells and
exp1 3973 instead of 4713: the far rays erased walls and drew free space behind them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from mapping.types import Beams, RangeScan

FloatArray = npt.NDArray[np.float64]

#: URG-04LX geometry: 1024 steps per turn, step 384 points straight ahead.
URG_STEPS_PER_TURN = 1024
URG_FRONT_STEP = 384
#: Steps the SCIP protocol accepts; 44..725 are the measuring ones.
URG_MIN_STEP = 0
URG_MAX_STEP = 768
URG_FIRST_MEASURING_STEP = 44
URG_LAST_MEASURING_STEP = 725
#: Upper bound on beams per scan, for either path (a guard against garbage input).
MAX_BEAMS = 100_000


@dataclass(frozen=True, slots=True)
class PreprocessConfig:
    """How raw ranges become beams; defaults follow the paper and the URG-04LX.

    ``generic_d_th_m`` is the out-of-range threshold for ``preprocess_scan`` (lasers other
    than the URG, ranges in metres); ``None`` disables the rule there, since such lasers
    report their own maximum range, and readings at or above ``RangeScan.max_range_m`` are
    treated as no echo. Their no-echo free rays (policy ``"free"``) reach
    ``min(d_th_mm / 1000, max_range_m)``.
    """

    d_th_mm: float = 4000.0
    out_of_range_free_mm: float = 5600.0
    min_valid_mm: float = 20.0
    noise_rules: bool = True
    no_return: Literal["skip", "free"] = "skip"
    margin_beams: int = 0
    min_hit_mm: float = 0.0
    generic_d_th_m: float | None = None

    def __post_init__(self) -> None:
        def need(ok: bool, key: str, why: str) -> None:
            if not ok:
                raise ValueError(f"{key}: {why}")

        for key in ("d_th_mm", "out_of_range_free_mm", "min_valid_mm", "min_hit_mm"):
            value = getattr(self, key)
            need(math.isfinite(value) and value >= 0, key, f"must be a number >= 0, got {value}")
        need(self.d_th_mm > 0, "d_th_mm", "must be > 0")
        need(
            self.no_return in ("skip", "free"),
            "no_return",
            f"must be 'skip' or 'free', got {self.no_return!r}",
        )
        need(self.margin_beams >= 0, "margin_beams", f"must be >= 0, got {self.margin_beams}")
        g = self.generic_d_th_m
        need(g is None or (math.isfinite(g) and g > 0), "generic_d_th_m", f"must be > 0 or None, got {g}")


def urg_steps_to_angles(first_step: int, last_step: int, cluster: int) -> FloatArray:
    """Bearings (rad, CCW positive, 0 = forward) of a URG reply's groups (a new array).

    See ``_urg_angles`` for the geometry and the errors raised.
    """
    return _urg_angles(first_step, last_step, cluster).copy()


@functools.lru_cache(maxsize=64)
def _urg_angles(first_step: int, last_step: int, cluster: int) -> FloatArray:
    """Bearings of a URG reply's groups, cached (a live laser repeats the same request); the
    array is read-only.

    The reply covers steps ``first_step..last_step``; ``cluster`` consecutive steps form one
    reading, whose bearing is the centre of the steps it covers (a last, partial group is
    centred on the steps it has). Step s is at ``(s - 384) * 2 pi / 1024``.

    Raises:
        ValueError: steps outside 0..768, ``first_step > last_step`` or cluster outside 1..99.
    """
    if not (URG_MIN_STEP <= first_step <= last_step <= URG_MAX_STEP):
        raise ValueError(
            f"URG steps must satisfy {URG_MIN_STEP} <= first <= last <= {URG_MAX_STEP}, "
            f"got {first_step}..{last_step}"
        )
    if not 1 <= cluster <= 99:
        raise ValueError(f"URG cluster must be 1..99, got {cluster}")
    starts = np.arange(first_step, last_step + 1, cluster, dtype=np.float64)
    ends = np.minimum(starts + (cluster - 1), last_step)
    centres = 0.5 * (starts + ends)
    angles = (centres - URG_FRONT_STEP) * (2.0 * math.pi / URG_STEPS_PER_TURN)
    angles.flags.writeable = False
    return angles


def _noise_rules(d: FloatArray) -> FloatArray:
    """The paper's two isolated-noise rules on readings where 0 = no reading."""
    out = d.copy()
    if d.shape[0] < 3:
        return out
    prev, cur, nxt = d[:-2], d[1:-1], d[2:]
    fill = (prev != 0) & (cur == 0) & (nxt != 0)
    lone = (prev == 0) & (cur != 0) & (nxt == 0)
    inner = out[1:-1]
    inner[fill] = 0.5 * (prev[fill] + nxt[fill])
    inner[lone] = 0.0
    return out


def _beams(
    stamp_ns: int,
    angles_rad: FloatArray,
    dist: FloatArray,
    no_echo: npt.NDArray[np.bool_],
    d_th: float | None,
    oor_free: float,
    no_return_free: float,
    min_hit: float,
    cfg: PreprocessConfig,
    no_fill: npt.NDArray[np.bool_] | None = None,
) -> Beams:
    """Shared tail of both paths; ``dist`` is 0 where there is no reading (any length unit).

    ``no_fill`` marks readings the fill rule must leave empty: a laser's maximum-range
    reading is a no-return, and a no-return is never a hit.
    """
    if cfg.noise_rules:
        dist = _noise_rules(dist)
        if no_fill is not None:
            dist[no_fill] = 0.0
    ranges = dist.copy()
    hit = dist > 0
    keep = hit.copy()
    if d_th is not None:
        far = dist > d_th
        # Free as far as the echo, never past it (module docstring, step 3).
        ranges[far] = np.minimum(dist[far], oor_free)
        hit[far] = False
    if cfg.no_return == "free":
        # Only beams that had no echo and were not filled by the noise rule.
        free = no_echo & (dist == 0)
        ranges[free] = no_return_free
        keep |= free
    keep &= ~(hit & (ranges < min_hit))
    k = cfg.margin_beams
    if k:
        keep[:k] = False
        keep[max(keep.shape[0] - k, 0) :] = False
    return Beams(stamp_ns, angles_rad[keep], ranges[keep] / 1000.0, hit[keep])


def preprocess_urg(
    ranges_mm: npt.ArrayLike,
    first_step: int,
    cluster: int,
    stamp_ns: int,
    cfg: PreprocessConfig | None = None,
) -> Beams:
    """Preprocess one URG-04LX reply (values in mm, one per cluster group from ``first_step``).

    Raises:
        ValueError: bad steps or cluster (see ``urg_steps_to_angles``), a reply that would
            run past step 768, more than ``MAX_BEAMS`` values, or non-finite/negative values.
    """
    cfg = cfg if cfg is not None else PreprocessConfig()
    raw = np.asarray(ranges_mm, dtype=np.float64)
    if raw.ndim != 1:
        raise ValueError(f"ranges_mm must be 1-D, got shape {raw.shape}")
    n = raw.shape[0]
    if n == 0:
        return Beams(stamp_ns, np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.bool_))
    if n > MAX_BEAMS:
        raise ValueError(f"{n} readings exceed the limit of {MAX_BEAMS}")
    if not np.isfinite(raw).all() or (raw < 0).any():
        raise ValueError("URG readings must be finite and >= 0 mm")
    last_step = first_step + n * cluster - 1
    angles = _urg_angles(first_step, last_step, cluster)
    no_echo = raw == 0
    dist = np.where(raw < cfg.min_valid_mm, 0.0, raw)
    return _beams(
        stamp_ns,
        angles,
        dist,
        no_echo,
        cfg.d_th_mm,
        cfg.out_of_range_free_mm,
        cfg.d_th_mm,
        cfg.min_hit_mm,
        cfg,
    )


def preprocess_scan(scan: RangeScan, cfg: PreprocessConfig | None = None) -> Beams:
    """Preprocess a generic laser scan (ranges in metres, e.g. a SICK in the Freiburg logs).

    A beam has no reading when it is not ``valid``, not positive, or at or above
    ``max_range_m`` (SICK lasers report their maximum, e.g. 80 m, for no echo); those are the
    "no echo" beams of the ``no_return`` policy. The noise rules apply as for the URG, except
    that a beam without a reading is never filled in from its neighbours: on these lasers
    it is a no-return (the readers mark maximum-range readings invalid), never a hit. The
    out-of-range rule only with ``cfg.generic_d_th_m``
    (free rays to the reading, at most ``out_of_range_free_mm``).

    Raises:
        ValueError: arrays of different lengths, more than ``MAX_BEAMS`` beams, or
            non-finite angles.
    """
    cfg = cfg if cfg is not None else PreprocessConfig()
    angles = np.asarray(scan.angles_rad, dtype=np.float64)
    ranges_m = np.asarray(scan.ranges_m, dtype=np.float64)
    valid = np.asarray(scan.valid, dtype=np.bool_)
    n = angles.shape[0]
    if angles.ndim != 1 or ranges_m.shape != (n,) or valid.shape != (n,):
        raise ValueError(
            f"scan arrays must be 1-D and equally long, got {angles.shape}, {ranges_m.shape}, {valid.shape}"
        )
    if n > MAX_BEAMS:
        raise ValueError(f"{n} beams exceed the limit of {MAX_BEAMS}")
    if not np.isfinite(angles).all():
        raise ValueError("scan angles must be finite")
    with np.errstate(invalid="ignore"):
        good = valid & np.isfinite(ranges_m) & (ranges_m > 0) & (ranges_m < scan.max_range_m)
    # Work in mm so that min_valid_mm and min_hit_mm mean the same on both paths.
    dist = np.where(good, ranges_m * 1000.0, 0.0)
    no_echo = ~good | (dist < cfg.min_valid_mm)
    dist[dist < cfg.min_valid_mm] = 0.0
    d_th = None if cfg.generic_d_th_m is None else cfg.generic_d_th_m * 1000.0
    free_mm = min(cfg.d_th_mm, scan.max_range_m * 1000.0) if math.isfinite(scan.max_range_m) else cfg.d_th_mm
    return _beams(
        scan.stamp_ns,
        angles,
        dist,
        no_echo,
        d_th,
        cfg.out_of_range_free_mm,
        free_mm,
        cfg.min_hit_mm,
        cfg,
        no_fill=~good,
    )
