"""Benchmark figures of supervised autonomy (``amr-console bench --only autonomy``).

* ``autonomy_plan_*``: planning time on a 96 m x 72 m office floor (``sim.world.
  office_floor_world``: 8 m x 6 m rooms, 1.2 m doors, pillars) at 480x360@0.2 and
  1920x1440@0.05, median over seeded random pairs of reachable cells, wall and CPU
  (thread) milliseconds, for: the planner as shipped (``plan``: coarse-to-fine above 1 M
  cells), the full fine numba A* (``coarse_factor=1``, optimal), and scikit-image's
  ``MCP_Geometric`` (same cost model, Dijkstra to the goal; only when scikit-image is
  installed, it is not a dependency). ``autonomy_plan_coarse_cost_ratio`` is the shipped
  path's cost over the optimal one.
* ``autonomy_goals_*``: ``sim.autonomy_eval.run_goals`` through the real
  ``SafetySupervisor`` (clamp, ramp, watchdog): share reached within 0.2 m and 10 degrees
  (true pose), contacts, driven length over the shortest grid path; with the scan-matching
  pose source, and with the true pose (planning and control alone).
* ``autonomy_explore_*``: ``run_explore``: explored share of the reachable free area after
  5 and 10 simulated minutes.

Quick mode: fewer pairs, 10 goals, 5 minutes of exploration, true pose only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from server.control.safety import SafetyConfig, SafetySupervisor
from sim.simulation import Simulation


class SupervisorGate:
    """The autonomy eval's velocity gate through the real ``SafetySupervisor``, on the
    simulation's clock: every request is a lease holder's drive request with the deadman
    held while the navigator drives (released otherwise: that also re-arms it after a trip),
    every physics step a ``tick`` fed with the terrain attitude for the tip guard."""

    def __init__(self, sim: Simulation, config: SafetyConfig | None = None) -> None:
        cfg = config if config is not None else SafetyConfig(tread_m=sim.config.tracks.tread_m)
        # No device links here (the eval steps the simulation itself), so none can fault.
        self.supervisor = SafetySupervisor(cfg, clock=lambda: sim.now_ns, required_devices=())
        self._sim = sim
        self._attitude()
        self.supervisor.drive(True, 0, False, 0.0, 0.0, "autonomy")  # released once: armed
        self._seq = 0
        self.refusals = 0

    def _attitude(self) -> None:
        # The terrain attitude (what the compass reads, without its noise: no RNG is drawn).
        pose = self._sim.true_pose()
        pitch, roll = self._sim.world.attitude(pose.x_m, pose.y_m, pose.theta_rad)
        self.supervisor.on_attitude(pitch, roll)

    def request(self, linear_mps: float, angular_radps: float, driving: bool) -> None:
        self._seq += 1
        refused = self.supervisor.drive(True, self._seq, driving, linear_mps, angular_radps, "autonomy")
        if refused is not None:
            self.refusals += 1

    def tick(self) -> tuple[float, float]:
        self._attitude()
        cmd = self.supervisor.tick()
        return cmd.left_mps, cmd.right_mps


def _median_ms(values: list[float]) -> float:
    return round(float(np.median(values)) * 1e3, 2)


def _timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    w0, c0 = time.perf_counter(), time.thread_time()
    out = fn()
    return out, time.perf_counter() - w0, time.thread_time() - c0


def _mcp(mcp_class: Any, cost: Any, start: tuple[int, int], end: tuple[int, int]) -> Any:
    """scikit-image's search, set up as a caller would for each plan (the cost array is
    converted to float64, which MCP needs)."""
    m = mcp_class(cost.astype(np.float64), fully_connected=True)
    m.find_costs([start], [end])
    return m.traceback(end)


def planning(quick: bool, seed: int = 0, pairs: int | None = None) -> dict[str, Any]:
    from mapping.planning.planner import cost_field, plan
    from sim.autonomy_truth import world_costmap
    from sim.world import office_floor_world

    try:
        from skimage.graph import MCP_Geometric
    except ImportError:  # not a dependency: measured when installed
        MCP_Geometric = None

    if pairs is None:
        pairs = 5 if quick else 20
    out: dict[str, Any] = {}
    for label, res in (("480x360@0.2", 0.2), ("1920x1440@0.05", 0.05)):
        world = office_floor_world(96.0, 72.0, res, seed)
        cm = world_costmap(world)
        field = cost_field(cm, (world.start_pose.x_m, world.start_pose.y_m))
        assert field is not None
        rows, cols = np.nonzero(np.isfinite(field))
        rng = np.random.default_rng(seed)
        picks = rng.choice(rows.size, size=(pairs, 2))
        plan(cm, (4.0, 3.0), (5.0, 3.0))  # compile outside the timing
        times: dict[str, list[float]] = {"shipped": [], "fine": [], "mcp": []}
        cpu: dict[str, list[float]] = {"shipped": [], "fine": [], "mcp": []}
        ratios = []
        for a, b in picks:
            s = cm.cell_to_world(int(cols[a]), int(rows[a]))
            g = cm.cell_to_world(int(cols[b]), int(rows[b]))
            shipped, wt, ct = _timed(partial(plan, cm, s, g))
            times["shipped"].append(wt)
            cpu["shipped"].append(ct)
            fine, wt, ct = _timed(partial(plan, cm, s, g, coarse_factor=1))
            times["fine"].append(wt)
            cpu["fine"].append(ct)
            if fine.cost > 0:
                ratios.append(shipped.cost / fine.cost)
            if MCP_Geometric is not None:
                start = (int(rows[a]), int(cols[a]))
                end = (int(rows[b]), int(cols[b]))
                _, wt, ct = _timed(partial(_mcp, MCP_Geometric, cm.cost, start, end))
                times["mcp"].append(wt)
                cpu["mcp"].append(ct)
        for name in ("shipped", "fine", "mcp"):
            if times[name]:
                out.setdefault(f"autonomy_plan_{name}_ms", {})[label] = _median_ms(times[name])
                out.setdefault(f"autonomy_plan_{name}_cpu_ms", {})[label] = _median_ms(cpu[name])
        out.setdefault("autonomy_plan_coarse_cost_ratio", {})[label] = round(float(np.max(ratios)), 4)
    out["autonomy_plan_pairs"] = pairs
    return out


def goals(quick: bool, pose_source: str, seed: int = 0) -> dict[str, Any]:
    from sim.autonomy_eval import AutonomyEvalConfig, run_goals
    from sim.simulation import SimConfig

    cfg = AutonomyEvalConfig(seed=seed, goals=10 if quick else 50, pose_source=pose_source)
    result = run_goals(SimConfig(seed=seed), cfg, gate=SupervisorGate)
    j = result.to_json()
    key = f"autonomy_goals_{pose_source}"
    return {
        f"{key}_reached_share": round(j["reached_share"], 3),
        f"{key}_estimate_reached_share": round(j["estimate_reached_share"], 3),
        f"{key}_contacts": j["contacts"],
        f"{key}_path_ratio_median": round(j["path_ratio_median"], 3),
        f"{key}_path_ratio_p90": round(j["path_ratio_p90"], 3),
        f"{key}_n": j["goals"],
        f"{key}_sim_s": round(j["sim_s"], 1),
    }


def explore(quick: bool, pose_source: str, seed: int = 0) -> dict[str, Any]:
    from sim.autonomy_eval import AutonomyEvalConfig, run_explore
    from sim.simulation import SimConfig

    checkpoints = (300.0,) if quick else (300.0, 600.0)
    cfg = AutonomyEvalConfig(seed=seed, pose_source=pose_source, explore_checkpoints_s=checkpoints)
    result = run_explore(SimConfig(seed=seed), cfg, gate=SupervisorGate)
    key = f"autonomy_explore_{pose_source}"
    out: dict[str, Any] = {f"{key}_share_after_{round(t / 60)}min": round(s, 3) for t, s in result.shares}
    out[f"{key}_contacts"] = result.contacts
    out[f"{key}_state"] = result.state if result.reason is None else f"{result.state}: {result.reason}"
    return out


def run(quick: bool) -> dict[str, Any]:
    """The autonomy figures (see the module docstring)."""
    from server.bench.inputs import with_inputs

    results = planning(quick)
    sources = ("truth",) if quick else ("truth", "scanmatch")
    n_goals = 10 if quick else 50
    minutes = "5" if quick else "5 and 10"
    for source in sources:
        results.update(goals(quick, source))
        results.update(explore(quick, source))
    results["autonomy_bench_load_avg_1min"] = round(float(_load()), 2)
    world = "the default corridor-and-office world, SimConfig(seed=0), through SafetySupervisor"
    return with_inputs(
        "autonomy",
        results,
        {
            "autonomy_plan_*": "sim.world.office_floor_world(96 m x 72 m, seed 0) at 0.2 m and 0.05 m, "
            f"{results['autonomy_plan_pairs']} random pairs of reachable cells (numpy default_rng(0))",
            "autonomy_goals_*": f"sim.autonomy_eval.run_goals: {n_goals} random goals (seed 0) in {world}, "
            f"pose sources {', '.join(sources)}",
            "autonomy_explore_*": f"sim.autonomy_eval.run_explore: {minutes} simulated minutes from "
            f"the start pose in {world}, pose sources {', '.join(sources)}",
            "autonomy_bench_load_avg_1min": "os.getloadavg() after the runs",
        },
    )


def _load() -> float:
    try:
        import os

        return os.getloadavg()[0]
    except OSError:
        return math.nan
