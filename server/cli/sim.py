"""``amr-console sim-eval``: score the pose sources and the map on a scripted simulated route."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

POSE_CHOICES = ("odometry", "fused", "scanmatch")


def _fmt(value: float) -> str:
    return "n/a" if math.isnan(value) else f"{value:.3f}"


def _sim_eval(args: argparse.Namespace) -> int:
    from sim.evaluate import SOURCE_LABELS, available_sources, run_eval
    from sim.simulation import SimConfig

    sources = available_sources()
    if args.pose not in sources:
        print(f"sim-eval: pose source {args.pose!r} is not available in this build", file=sys.stderr)
        return 2
    if not args.duration > 0:
        print("sim-eval: --duration must be positive", file=sys.stderr)
        return 2
    config = SimConfig(seed=args.seed)
    result, _ = run_eval(config, sources=sources, map_source=args.pose, max_sim_s=args.duration)
    if args.json:
        print(json.dumps(result.to_json()))
        return 0
    print(
        f"route:        {'done' if result.route_done else 'cut short'} after {result.sim_s:.1f} s simulated"
    )
    print(f"              {result.distance_m:.1f} m driven, {result.scans} scans, seed {result.seed}")
    for name in sources:
        label = SOURCE_LABELS[name]
        print(f"ATE {label + ':':<19} {_fmt(result.ate_m[label])} m")
    print(f"map ({result.map_source}): precision {_fmt(result.precision)}, recall {_fmt(result.recall)}")
    print(
        f"speed:        {result.speedup:.1f}x real time ({result.wall_s:.1f} s wall; "
        f"{result.cpu_speedup:.1f}x per CPU second)"
    )
    return 0


def register(sub: argparse._SubParsersAction[Any]) -> None:
    """Register ``sim-eval``."""
    p = sub.add_parser(
        "sim-eval",
        help="drive a scripted route in the simulator and report trajectory and map errors",
        description="Headless, on a virtual clock: ATE (RMS, metres) per pose source against the "
        "simulator's ground truth, and occupied-cell precision/recall against the world's walls.",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--pose",
        choices=POSE_CHOICES,
        default="scanmatch",
        help="pose source of the scored map (default scanmatch; fused is the paper's method)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed of the run (default 0)")
    p.add_argument("--duration", type=float, default=600.0, help="cap on simulated seconds (default 600)")
    p.set_defaults(func=_sim_eval)
