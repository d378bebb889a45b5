"""``sim-eval``: drive a scripted route headless on a virtual clock and score the estimates.

The run feeds one stream of sensor samples (laser at 10 Hz, compass at 12 Hz, encoders at
the PLC poll rate of 20 Hz) to one ``mapping.mapper.Mapper`` per pose source, so every
source sees exactly the same data. Scores:

- ATE: RMS of the position error of each source's per-scan pose against the true pose,
  both expressed in the robot's start frame (where the mapper starts), without alignment.
- Map: occupied cells (p > 0.5) of the chosen source's grid against the world's walls,
  precision and recall within one cell (``sim.scoring``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from mapping.config import RobotConfig
from mapping.mapper import Mapper
from mapping.types import Pose2D
from sim import scoring
from sim.links import SensorLinks
from sim.route import CORRIDOR_OFFICE_ROUTE, FollowerParams, RouteFollower
from sim.scoring import SeenWalls
from sim.simulation import SimConfig, Simulation

LASER_PERIOD_NS = 100_000_000
COMPASS_PERIOD_NS = 83_333_333
ENCODER_PERIOD_NS = 50_000_000


@dataclass(frozen=True)
class EvalResult:
    """What one ``sim-eval`` run measured."""

    ate_m: dict[str, float]
    precision: float
    recall: float
    map_source: str
    scans: int
    sim_s: float
    wall_s: float
    cpu_s: float
    distance_m: float
    route_done: bool
    seed: int

    @property
    def speedup(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def cpu_speedup(self) -> float:
        """Simulated seconds per CPU second of this process (independent of other load)."""
        return self.sim_s / self.cpu_s if self.cpu_s > 0 else math.inf

    def to_json(self) -> dict[str, Any]:
        return {
            "ate_m": self.ate_m,
            "map": {"precision": self.precision, "recall": self.recall, "pose_source": self.map_source},
            "scans": self.scans,
            "sim_s": self.sim_s,
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "speedup_x": self.speedup,
            "cpu_speedup_x": self.cpu_speedup,
            "distance_m": self.distance_m,
            "route_done": self.route_done,
            "seed": self.seed,
        }


#: Report names of the mapping pose sources.
SOURCE_LABELS = {"odometry": "encoders", "fused": "encoders+compass", "scanmatch": "scanmatch"}


def robot_config_for(sim_config: SimConfig, pose_source: str) -> RobotConfig:
    """The mapping configuration that matches the simulated robot (a calibrated robot:
    nominal slip known, turning slip and slip drift not)."""
    from mapping.config import robot_config_from_dict

    t = sim_config.tracks
    m = sim_config.laser.mount
    return robot_config_from_dict(
        {
            "kinematics": {
                "wheel_radius_m": t.wheel_radius_m,
                "encoder_ticks_per_rev": t.encoder_ppr,
                "body_width_m": t.body_width_m,
                "tread_m": t.tread_m,
                "slip_left": t.slip_left,
                "slip_right": t.slip_right,
            },
            "laser_mount": {"x_m": m.x_m, "y_m": m.y_m, "yaw_rad": m.theta_rad},
            "pose_source": pose_source,
        }
    )


def available_sources() -> list[str]:
    """Pose sources this build can run (``scanmatch`` only when mapping.scanmatch has one)."""
    sources = ["odometry", "fused"]
    try:
        from mapping.scanmatch import make_scanmatch_source  # noqa: F401
    except ImportError:
        return sources
    return [*sources, "scanmatch"]


@dataclass
class _SourceRun:
    name: str
    mapper: Mapper
    sq_err: list[float] = field(default_factory=list)


def run_eval(
    config: SimConfig,
    *,
    sources: list[str] | None = None,
    map_source: str = "scanmatch",
    max_sim_s: float = 600.0,
    route: tuple[tuple[float, float], ...] = CORRIDOR_OFFICE_ROUTE,
    links: Callable[[Simulation], SensorLinks] | None = None,
    on_event: Callable[[str, Any], None] | None = None,
    wall_clock: Callable[[], int] = time.perf_counter_ns,
    cpu_clock: Callable[[], int] = time.process_time_ns,
) -> tuple[EvalResult, dict[str, Mapper]]:
    """Drive ``route`` until it is done or ``max_sim_s`` of simulated time has passed.

    Args:
        sources: pose sources to score (default: all available); ``map_source`` is added.
        links: how samples get from the simulation to the mapper; default: through the
            emulators' bytes (``sim.byte_links``); ``sim.links.direct_links`` skips them.
        on_event: called with ``("encoders"|"compass"|"scan", sample)`` in feed order
            (a recorder hooks in here).

    Returns:
        the result and each source's mapper (for further checks).
    """
    from mapping.preprocess import preprocess_urg

    started, cpu_started = wall_clock(), cpu_clock()
    sim = Simulation(config)
    names = list(dict.fromkeys([*(sources or available_sources()), map_source]))
    runs = [_SourceRun(n, Mapper(robot_config_for(config, n))) for n in names]
    pre = runs[0].mapper.config.preprocess
    follower = RouteFollower(route, config.tracks.tread_m, FollowerParams())
    if links is None:
        from sim.byte_links import byte_links

        links = byte_links
    link = links(sim)
    start_inv = sim.true_pose().inverse()
    seen = SeenWalls(pre.d_th_mm * 1e-3)
    next_laser, next_compass, next_enc = LASER_PERIOD_NS, COMPASS_PERIOD_NS // 2, 0
    max_ns = round(max_sim_s * 1e9)
    scans = 0
    distance = 0.0
    last = sim.true_pose()
    while sim.now_ns < max_ns and not follower.done:
        link.tracks(*follower.command(sim.true_pose()))
        sim.step()
        now = sim.now_ns
        pose = sim.true_pose()
        distance += math.hypot(pose.x_m - last.x_m, pose.y_m - last.y_m)
        last = pose
        if now >= next_enc:
            next_enc += ENCODER_PERIOD_NS
            enc = link.encoders(now)
            for r in runs:
                r.mapper.on_encoders(enc)
            if on_event:
                on_event("encoders", enc)
        if now >= next_compass:
            next_compass += COMPASS_PERIOD_NS
            for comp in link.compass(now):
                for r in runs:
                    r.mapper.on_compass(comp)
                if on_event:
                    on_event("compass", comp)
        if now >= next_laser:
            next_laser += LASER_PERIOD_NS
            scan = link.scan(now)
            if scan is None:
                continue
            beams = preprocess_urg(scan.ranges_mm, scan.first_step, scan.cluster, scan.host_stamp_ns, pre)
            truth = start_inv.compose(pose)
            for r in runs:
                est = r.mapper.on_scan(beams).pose
                if r.mapper.recompose_due:  # as the server does after a loop closure
                    r.mapper.recompose()
                r.sq_err.append((est.x_m - truth.x_m) ** 2 + (est.y_m - truth.y_m) ** 2)
            seen.add(sim, pose)
            scans += 1
            if on_event:
                on_event("scan", scan)
    mappers = {r.name: r.mapper for r in runs}
    precision, recall = scoring.map_scores(mappers[map_source].grid, sim.world, seen.points(), start_inv)
    ate = {
        SOURCE_LABELS.get(r.name, r.name): math.sqrt(float(np.mean(r.sq_err))) if r.sq_err else math.nan
        for r in runs
    }
    result = EvalResult(
        ate_m=ate,
        precision=precision,
        recall=recall,
        map_source=SOURCE_LABELS.get(map_source, map_source),
        scans=scans,
        sim_s=sim.now_ns * 1e-9,
        wall_s=(wall_clock() - started) * 1e-9,
        cpu_s=(cpu_clock() - cpu_started) * 1e-9,
        distance_m=distance,
        route_done=follower.done,
        seed=config.seed,
    )
    return result, mappers


def map_scores(
    mapper: Mapper, sim: Simulation, seen_world: npt.NDArray[np.float64], start_inv: Pose2D
) -> tuple[float, float]:
    """(precision, recall) of a mapper's grid against a simulation's world: the form of
    ``sim.scoring.map_scores`` for a ``Mapper`` and a ``Simulation`` (``start_inv`` is
    T_map_world)."""
    return scoring.map_scores(mapper.grid, sim.world, seen_world, start_inv)
