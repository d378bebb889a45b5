"""``amr-console sim-eval``: score the pose sources and the map on a scripted simulated route;
``amr-console sim-autonomy``: score goal reaching and exploration (``sim.autonomy_eval``)."""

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


def _sim_autonomy(args: argparse.Namespace) -> int:
    from server.bench.autonomy import SupervisorGate
    from sim.autonomy_eval import AutonomyEvalConfig, run_explore, run_goals
    from sim.simulation import SimConfig

    if args.pose != "truth" and args.pose not in _sources():
        print(f"sim-autonomy: pose source {args.pose!r} is not available in this build", file=sys.stderr)
        return 2
    if args.goals < 0 or args.explore_minutes < 0:
        print("sim-autonomy: --goals and --explore-minutes must not be negative", file=sys.stderr)
        return 2
    minutes = args.explore_minutes
    checkpoints = tuple(sorted({min(5.0, minutes), minutes})) if minutes > 0 else ()
    cfg = AutonomyEvalConfig(
        seed=args.seed,
        goals=args.goals,
        pose_source=args.pose,
        explore_checkpoints_s=tuple(60.0 * m for m in checkpoints),
    )
    out: dict[str, Any] = {}
    if args.goals:
        out["goals"] = run_goals(SimConfig(seed=args.seed), cfg, gate=SupervisorGate).to_json()
    if checkpoints:
        out["explore"] = run_explore(SimConfig(seed=args.seed), cfg, gate=SupervisorGate).to_json()
    if args.json:
        print(json.dumps(out))
        return 0
    if "goals" in out:
        g = out["goals"]
        print(
            f"goals:   {g['reached_share'] * 100:.0f} % of {g['goals']} reached within 0.2 m and 10 deg "
            f"({g['estimate_reached_share'] * 100:.0f} % by the robot's own estimate), "
            f"{g['contacts']} contacts, "
            f"path {_fmt(g['path_ratio_median'])}x the shortest grid path (median)"
        )
    if "explore" in out:
        for t_s, share in out["explore"]["shares"]:
            print(f"explore: {share * 100:.0f} % of the reachable free area after {t_s / 60:.0f} min")
        print(f"         {out['explore']['contacts']} contacts")
    return 0


def _sources() -> list[str]:
    from sim.evaluate import available_sources

    return available_sources()


def register(sub: argparse._SubParsersAction[Any]) -> None:
    """Register ``sim-eval`` and ``sim-autonomy``."""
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

    a = sub.add_parser(
        "sim-autonomy",
        help="drive random goals and explore in the simulator through the safety supervisor",
        description="Headless, on a virtual clock, in the default world: random reachable goals "
        "(share reached within 0.2 m and 10 degrees of the true pose, contacts, path length against "
        "the shortest grid path), then frontier exploration (explored share of the reachable free area).",
    )
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.add_argument(
        "--pose",
        choices=(*POSE_CHOICES, "truth"),
        default="scanmatch",
        help="pose source of the mapper and navigator; truth = planning and control alone",
    )
    a.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    a.add_argument("--goals", type=int, default=50, help="number of random goals (default 50; 0 = none)")
    a.add_argument(
        "--explore-minutes",
        type=float,
        default=10.0,
        help="simulated minutes of exploration (default 10; 0 = none)",
    )
    a.set_defaults(func=_sim_autonomy)
