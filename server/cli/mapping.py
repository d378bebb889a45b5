"""``amr-console replay`` and ``amr-console evaluate``.

``replay LOG --out DIR [--config FILE] [--pose odometry|fused|scanmatch] [--map FILE] [--force]
[--json]``
builds a map from a recorded log (format detected) and writes map.pgm, map.yaml, map.png
and trajectory.tum into DIR, atomically; it then prints a summary. The progress goes to
stderr: a bar on a terminal, otherwise (a log file, a pipe) one plain line per 10 %.

``evaluate TRAJECTORY.tum RELATIONS [--json] [--tolerance-s S] [--by-length [time|distance]]
[--bins E1,E2,...]`` scores a trajectory with the Kuemmerle et al. relations metric;
``--by-length`` adds the metric per relation length (time between the stamps, or the path
driven between them), which separates local matching error from loop-closure error.

Heavy modules (numpy, numba kernels, rosbags) are imported inside the handlers.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable, Iterator
from typing import Any, TextIO


def _error(command: str, message: str) -> int:
    print(f"amr-console {command}: error: {message}", file=sys.stderr)
    return 1


#: Without a terminal (stderr to a log file) the progress is a plain line at every this
#: fraction of the scans, or every ``QUIET_EVERY_SCANS`` scans when the count is unknown.
QUIET_STEP = 0.1
QUIET_EVERY_SCANS = 5000


def _quiet_progress(events: Iterable[Any], total: int | None, out: TextIO) -> Iterator[Any]:
    """A few whole lines (at most about 11 with a known count) instead of a redrawn bar."""
    from mapping.logs import ScanEvent

    done = 0
    next_at = max(1, math.ceil(QUIET_STEP * total)) if total else QUIET_EVERY_SCANS
    for event in events:
        yield event
        if isinstance(event, ScanEvent):
            done += 1
            if done >= next_at:
                if total:
                    share = 100.0 * done / total
                    print(f"replay: {done}/{total} scans ({share:.0f} %)", file=out, flush=True)
                    next_at = min(total, done + max(1, math.ceil(QUIET_STEP * total)))
                    if done >= total:
                        next_at = 1 << 62
                else:
                    print(f"replay: {done} scans", file=out, flush=True)
                    next_at = done + QUIET_EVERY_SCANS
    if not total or done < total:
        print(f"replay: {done} scans done", file=out, flush=True)


def _progress(events: Iterable[Any], total: int | None) -> Iterable[Any]:
    from tqdm import tqdm

    from mapping.logs import ScanEvent

    if not sys.stderr.isatty():
        yield from _quiet_progress(events, total, sys.stderr)
        return
    bar = tqdm(total=total, unit="scan", file=sys.stderr, dynamic_ncols=True, mininterval=0.25)
    try:
        for event in events:
            yield event
            if isinstance(event, ScanEvent):
                bar.update(1)
    finally:
        bar.close()


def _replay(args: argparse.Namespace) -> int:
    from mapping.config import ConfigError
    from mapping.errors import ReplayError
    from mapping.logs import LogFormatError
    from mapping.mapfiles import MapFileError
    from mapping.replay import replay_log

    try:
        summary = replay_log(
            args.log,
            args.out,
            config_path=args.config,
            pose_source=args.pose,
            initial_map=args.map,
            overwrite=args.force,
            progress=None if args.no_progress else _progress,
        )
    except (LogFormatError, ConfigError, ReplayError, MapFileError) as exc:
        return _error("replay", str(exc))
    except OSError as exc:
        return _error("replay", f"{exc.filename or args.log}: {exc.strerror or exc}")
    if args.json:
        print(json.dumps(summary.to_json_dict()))
    else:
        for line in summary.lines():
            print(line)
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from mapping.evaluate import evaluate_by_length, evaluate_relations, read_relations
    from mapping.logs import LogFormatError
    from mapping.trajectory import read_tum

    if not args.tolerance_s >= 0:
        return _error("evaluate", f"--tolerance-s must be >= 0, got {args.tolerance_s}")
    try:
        trajectory = read_tum(args.trajectory)
        relations = read_relations(args.relations)
    except LogFormatError as exc:
        return _error("evaluate", str(exc))
    except OSError as exc:
        return _error("evaluate", f"{exc.filename}: {exc.strerror or exc}")
    tolerance_ns = round(args.tolerance_s * 1e9)
    metrics = evaluate_relations(trajectory, relations, tolerance_ns)
    bins = None
    if args.by_length is not None:
        try:
            edges = None if args.bins is None else tuple(float(t) for t in args.bins.split(","))
            bins = evaluate_by_length(trajectory, relations, args.by_length, edges, tolerance_ns)
        except ValueError as exc:
            return _error("evaluate", f"--bins: {exc}")
    if args.json:
        doc = metrics.to_json_dict()
        if bins is not None:
            doc["by_length"] = {"by": args.by_length, "bins": [b.to_json_dict() for b in bins]}
        print(json.dumps(doc))
    else:
        print(f"relations matched: {metrics.matched} of {metrics.total}")
        if metrics.matched:
            print(
                f"translation: |e| {metrics.trans_abs_mean_m:.4f} +- {metrics.trans_abs_std_m:.4f} m, "
                f"e^2 {metrics.trans_sq_mean_m2:.4f} +- {metrics.trans_sq_std_m2:.4f} m^2"
            )
            print(
                f"rotation:    |e| {metrics.rot_abs_mean_deg:.4f} +- {metrics.rot_abs_std_deg:.4f} deg, "
                f"e^2 {metrics.rot_sq_mean_deg2:.4f} +- {metrics.rot_sq_std_deg2:.4f} deg^2"
            )
        if bins is not None:
            unit = "s" if args.by_length == "time" else "m"
            print(f"by length ({args.by_length}):")
            for b in bins:
                span = f"{b.low:g}-{b.high:g} {unit}" if math.isfinite(b.high) else f">= {b.low:g} {unit}"
                m = b.metrics
                if m.matched:
                    print(
                        f"  {span:>14}: {m.matched:5d} relations, |e| {m.trans_abs_mean_m:.4f} "
                        f"+- {m.trans_abs_std_m:.4f} m, {m.rot_abs_mean_deg:.4f} "
                        f"+- {m.rot_abs_std_deg:.4f} deg"
                    )
                else:
                    print(f"  {span:>14}:     0 relations")
    if metrics.matched == 0:
        print(
            "amr-console evaluate: error: no relation matched a trajectory stamp "
            "(different logs, or a larger --tolerance-s needed)",
            file=sys.stderr,
        )
        return 1
    return 0


def register(sub: argparse._SubParsersAction[Any]) -> None:
    """Register ``replay`` and ``evaluate``."""
    p = sub.add_parser("replay", help="build a map from a recorded log")
    p.add_argument("log", help="BreezySLAM .dat, ROS bag, CARMEN .clf or MCAP file")
    p.add_argument("--out", required=True, help="output folder (created atomically)")
    p.add_argument("--config", help="robot config TOML merged over the format's preset")
    p.add_argument("--pose", choices=("odometry", "fused", "scanmatch"), help="pose source (default: config)")
    p.add_argument("--map", help="continue mapping on this map (.yaml, .npz, or an image with its YAML)")
    p.add_argument("--force", action="store_true", help="replace an existing non-empty output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=_replay)

    e = sub.add_parser("evaluate", help="score a TUM trajectory with Freiburg relations")
    e.add_argument("trajectory", help="TUM file: t x y z qx qy qz qw")
    e.add_argument("relations", help="Freiburg .relations file")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument(
        "--tolerance-s", type=float, default=0.001, help="stamp match tolerance in seconds (default 0.001)"
    )
    e.add_argument(
        "--by-length",
        nargs="?",
        const="time",
        choices=("time", "distance"),
        help="also score per relation length: time between the stamps (default) or path driven",
    )
    e.add_argument(
        "--bins",
        help="inner bin edges for --by-length, comma-separated (default 2,10,60 s or 1,5,20 m)",
    )
    e.set_defaults(func=_evaluate)
