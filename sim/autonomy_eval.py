"""Scripted autonomy runs in the simulator, headless on a virtual clock (``sim-eval`` style).

The loop is ``sim.evaluate``'s: the true robot (``sim.robot``: slip, noise, accel limits,
its contact model) is stepped at the physics rate; encoders at 20 Hz, compass at 12 Hz and
the laser at 10 Hz feed one ``mapping.mapper.Mapper``; the navigator
(``mapping.planning.navigator``) runs at the encoder rate on the *mapper's* pose and map
(never the truth), and its velocity request goes through a ``VelocityGate`` to the tracks.

The gate is injected: ``direct_gate`` converts (v, omega) to track speeds with the sim's
tread and nothing else (tests); ``server.bench.autonomy`` passes one that goes through
``server.control.safety.SafetySupervisor`` (clamp, ramp, watchdog) exactly as the live
runtime will. The sim package itself imports nothing from ``server``.

Two runs:

- ``run_goals``: random goal poses (seeded) in free space with room to turn on the spot and
  reachable from the start, driven one after the other on a map that starts empty. Scored
  on the true pose: reached within ``reach_m`` and ``reach_rad``; contacts by the sim's
  contact model (``SimRobot.collided`` rising edges); driven length against the shortest
  8-connected grid path on the true world (lethal footprint inflation only).
- ``run_explore``: frontier exploration from the start pose; the share of the world's
  reachable free area (free cells connected to the start) that the mapper's grid knows as
  free at each checkpoint.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from mapping.frames import beams_to_laser_points, laser_to_world
from mapping.grid import GridConfig
from mapping.mapper import Mapper
from mapping.planning.costmap import CostmapConfig, costmap_of_grid
from mapping.planning.navigator import Goal, Navigator, NavigatorConfig
from mapping.planning.planner import plan
from mapping.preprocess import preprocess_urg
from mapping.types import Pose2D, wrap_angle
from sim.autonomy_truth import explored_share, reachable_free, sample_goals, shortest_costmap
from sim.evaluate import COMPASS_PERIOD_NS, ENCODER_PERIOD_NS, LASER_PERIOD_NS, robot_config_for
from sim.links import direct_links
from sim.simulation import SimConfig, Simulation
from sim.world import World

NS = 1_000_000_000


class VelocityGate(Protocol):
    """Where the navigator's request goes: ``request`` at the control rate, ``tick`` at the
    physics rate returns the (left, right) track speeds to command now."""

    def request(self, linear_mps: float, angular_radps: float, driving: bool) -> None: ...

    def tick(self) -> tuple[float, float]: ...


GateFactory = Callable[[Simulation], VelocityGate]


class _DirectGate:
    def __init__(self, tread_m: float) -> None:
        self._tread = tread_m
        self._v = self._w = 0.0

    def request(self, linear_mps: float, angular_radps: float, driving: bool) -> None:
        self._v, self._w = (linear_mps, angular_radps) if driving else (0.0, 0.0)

    def tick(self) -> tuple[float, float]:
        half = 0.5 * self._w * self._tread
        return self._v - half, self._v + half


def direct_gate(sim: Simulation) -> VelocityGate:
    """(v, omega) straight to track speeds with the sim's tread (offline harness only; the
    live path goes through the safety supervisor)."""
    return _DirectGate(sim.config.tracks.tread_m)


@dataclass(frozen=True)
class AutonomyEvalConfig:
    """What to run and how to score it."""

    seed: int = 0
    goals: int = 50
    goal_timeout_s: float = 120.0
    reach_m: float = 0.2
    reach_rad: float = math.radians(10.0)
    #: A mapping pose source, or ``"truth"``: the mapper integrates scans at the true pose
    #: and the navigator sees the true pose (planning and control alone, no localisation).
    pose_source: str = "scanmatch"
    #: The mapper's grid (centred on the start): 0.05 m cells, 60 m x 30 m, growing.
    grid: GridConfig = field(
        default_factory=lambda: GridConfig(
            resolution_m=0.05, width_cells=1200, height_cells=600, growth="grow"
        )
    )
    costmap_period_s: float = 0.5
    explore_checkpoints_s: tuple[float, ...] = (300.0, 600.0)
    costmap: CostmapConfig = field(default_factory=CostmapConfig)
    navigator: NavigatorConfig = field(default_factory=NavigatorConfig)


@dataclass(frozen=True)
class GoalOutcome:
    goal: Pose2D
    reached: bool
    state: str
    reason: str | None
    position_error_m: float
    heading_error_rad: float
    driven_m: float
    shortest_m: float
    sim_s: float
    #: The mapper's pose error against the truth at the end of the leg (localisation share).
    estimate_error_m: float = math.nan
    #: Reached by the mapper's own pose estimate (control alone, localisation aside).
    estimate_reached: bool = False


@dataclass(frozen=True)
class GoalsResult:
    outcomes: list[GoalOutcome]
    contacts: int
    contact_steps: int
    sim_s: float
    wall_s: float

    @property
    def reached_share(self) -> float:
        return sum(o.reached for o in self.outcomes) / len(self.outcomes) if self.outcomes else math.nan

    @property
    def estimate_reached_share(self) -> float:
        return (
            sum(o.estimate_reached for o in self.outcomes) / len(self.outcomes) if self.outcomes else math.nan
        )

    @property
    def length_ratios(self) -> list[float]:
        return [o.driven_m / o.shortest_m for o in self.outcomes if o.reached and o.shortest_m > 0.3]

    def to_json(self) -> dict[str, Any]:
        ratios = self.length_ratios
        return {
            "goals": len(self.outcomes),
            "reached_share": self.reached_share,
            "estimate_reached_share": self.estimate_reached_share,
            "contacts": self.contacts,
            "contact_steps": self.contact_steps,
            "path_ratio_median": float(np.median(ratios)) if ratios else math.nan,
            "path_ratio_p90": float(np.percentile(ratios, 90)) if ratios else math.nan,
            "sim_s": self.sim_s,
            "wall_s": self.wall_s,
            "failures": [
                {
                    "goal": [o.goal.x_m, o.goal.y_m, o.goal.theta_rad],
                    "state": o.state,
                    "reason": o.reason,
                    "error_m": o.position_error_m,
                    "error_deg": math.degrees(o.heading_error_rad),
                    "estimate_error_m": o.estimate_error_m,
                }
                for o in self.outcomes
                if not o.reached
            ],
        }


@dataclass(frozen=True)
class ExploreResult:
    #: (simulated seconds, explored share of the reachable free area)
    shares: list[tuple[float, float]]
    contacts: int
    contact_steps: int
    state: str
    reason: str | None
    distance_m: float
    wall_s: float

    def to_json(self) -> dict[str, Any]:
        return {
            "shares": [[t, s] for t, s in self.shares],
            "contacts": self.contacts,
            "contact_steps": self.contact_steps,
            "state": self.state,
            "reason": self.reason,
            "distance_m": self.distance_m,
            "wall_s": self.wall_s,
        }


# --- the loop ----------------------------------------------------------------------------------


class _Rig:
    """One simulation, one mapper, one navigator, one gate, stepped together."""

    def __init__(
        self, sim_config: SimConfig, cfg: AutonomyEvalConfig, gate: GateFactory, world: World | None
    ) -> None:
        self.cfg = cfg
        self.sim = Simulation(sim_config, world)
        self.link = direct_links(self.sim)
        self.truth = cfg.pose_source == "truth"
        source = "odometry" if self.truth else cfg.pose_source
        robot = replace(robot_config_for(sim_config, source), grid=cfg.grid)
        self.mount = robot.laser_mount
        self.mapper = Mapper(robot)
        self.pre = robot.preprocess
        self.start = self.sim.true_pose()
        self.start_inv = self.start.inverse()
        self.nav = Navigator(cfg.navigator, lambda: self.sim.now_ns, robot.kinematics)
        self.gate = gate(self.sim)
        self.scan_xy: npt.NDArray[np.float64] = np.zeros((0, 2))
        self.costmap = costmap_of_grid(self.mapper.grid, cfg.costmap)
        self.next_enc, self.next_compass, self.next_laser = 0, COMPASS_PERIOD_NS // 2, LASER_PERIOD_NS
        self.next_costmap = 0
        self.contacts = 0
        self.contact_steps = 0
        self.distance_m = 0.0
        self.seq = 0

    def to_map(self, pose_world: Pose2D) -> Pose2D:
        return self.start_inv.compose(pose_world)

    def pose(self) -> Pose2D:
        """The pose the navigator sees (map frame)."""
        return self.to_map(self.sim.true_pose()) if self.truth else self.mapper.pose

    def step(self) -> None:
        sim = self.sim
        self.link.tracks(*self.gate.tick())
        before = sim.true_pose()
        was = sim.robot.collided
        sim.step()
        if sim.robot.collided:
            self.contact_steps += 1
            if not was:
                self.contacts += 1
        after = sim.true_pose()
        self.distance_m += math.hypot(after.x_m - before.x_m, after.y_m - before.y_m)
        now = sim.now_ns
        if now >= self.next_enc:
            self.next_enc += ENCODER_PERIOD_NS
            self.mapper.on_encoders(self.link.encoders(now))
            cmd = self.nav.update(self.pose(), self.costmap, self.scan_xy)
            self.gate.request(cmd.linear_mps, cmd.angular_radps, cmd.driving)
        if now >= self.next_compass:
            self.next_compass += COMPASS_PERIOD_NS
            for comp in self.link.compass(now):
                self.mapper.on_compass(comp)
        if now >= self.next_laser:
            self.next_laser += LASER_PERIOD_NS
            scan = self.link.scan(now)
            if scan is None:
                return
            beams = preprocess_urg(
                scan.ranges_mm, scan.first_step, scan.cluster, scan.host_stamp_ns, self.pre
            )
            if self.truth:
                pose = self.to_map(self.sim.true_pose())
                self.mapper.integrate(beams, pose)
            else:
                pose = self.mapper.on_scan(beams).pose
            pts = beams_to_laser_points(beams)[beams.hit]
            self.scan_xy = laser_to_world(pts, pose, self.mount)
            if now >= self.next_costmap:
                self.next_costmap = now + round(self.cfg.costmap_period_s * NS)
                self.costmap = costmap_of_grid(self.mapper.grid, self.cfg.costmap, scan_xy=self.scan_xy)


def run_goals(
    sim_config: SimConfig,
    cfg: AutonomyEvalConfig | None = None,
    gate: GateFactory = direct_gate,
    wall_clock: Callable[[], int] = time.perf_counter_ns,
    world: World | None = None,
) -> GoalsResult:
    """Drive to ``cfg.goals`` random reachable goals, one after the other (module docstring)."""
    cfg = cfg if cfg is not None else AutonomyEvalConfig()
    started = wall_clock()
    rig = _Rig(sim_config, cfg, gate, world)
    world = rig.sim.world
    goals = sample_goals(world, rig.start, cfg.goals, np.random.default_rng(cfg.seed), cfg.costmap)
    shortest_cm = shortest_costmap(world, cfg.costmap)
    outcomes = []
    for goal in goals:
        leg_start = rig.sim.true_pose()
        driven0 = rig.distance_m
        t0 = rig.sim.now_ns
        g_map = rig.to_map(goal)
        rig.nav.go_to(Goal(g_map.x_m, g_map.y_m, g_map.theta_rad))
        deadline = t0 + round(cfg.goal_timeout_s * NS)
        while rig.sim.now_ns < deadline and rig.nav.state in ("active", "blocked"):
            rig.step()
        status = rig.nav.status
        if status.state in ("active", "blocked"):
            rig.nav.cancel("timeout")
        # Let the robot come to rest before scoring (and before the next leg).
        for _ in range(50):
            rig.step()
        pose = rig.sim.true_pose()
        err_m = math.hypot(pose.x_m - goal.x_m, pose.y_m - goal.y_m)
        err_rad = abs(wrap_angle(pose.theta_rad - goal.theta_rad))
        reached = _within(pose, goal, cfg)
        shortest = plan(shortest_cm, (leg_start.x_m, leg_start.y_m), (goal.x_m, goal.y_m)).length_m
        outcomes.append(
            GoalOutcome(
                goal,
                reached,
                status.state,
                status.reason,
                err_m,
                err_rad,
                rig.distance_m - driven0,
                shortest,
                (rig.sim.now_ns - t0) / NS,
                _estimate_error(rig),
                _within(rig.pose(), g_map, cfg),
            )
        )
    return GoalsResult(
        outcomes, rig.contacts, rig.contact_steps, rig.sim.now_ns / NS, (wall_clock() - started) / NS
    )


def _within(pose: Pose2D, goal: Pose2D, cfg: AutonomyEvalConfig) -> bool:
    return (
        math.hypot(pose.x_m - goal.x_m, pose.y_m - goal.y_m) <= cfg.reach_m
        and abs(wrap_angle(pose.theta_rad - goal.theta_rad)) <= cfg.reach_rad
    )


def _estimate_error(rig: _Rig) -> float:
    truth = rig.to_map(rig.sim.true_pose())
    est = rig.pose()
    return math.hypot(est.x_m - truth.x_m, est.y_m - truth.y_m)


def run_explore(
    sim_config: SimConfig,
    cfg: AutonomyEvalConfig | None = None,
    gate: GateFactory = direct_gate,
    wall_clock: Callable[[], int] = time.perf_counter_ns,
    world: World | None = None,
) -> ExploreResult:
    """Frontier exploration from the start pose; explored share at each checkpoint."""
    cfg = cfg if cfg is not None else AutonomyEvalConfig()
    started = wall_clock()
    rig = _Rig(sim_config, cfg, gate, world)
    reachable = reachable_free(rig.sim.world, rig.start)
    rig.nav.explore()
    shares = []
    for t_s in sorted(cfg.explore_checkpoints_s):
        end = round(t_s * NS)
        while rig.sim.now_ns < end:
            rig.step()
        shares.append((t_s, explored_share(rig.mapper, reachable, rig.sim.world, rig.start_inv)))
    status = rig.nav.status
    return ExploreResult(
        shares,
        rig.contacts,
        rig.contact_steps,
        status.state,
        status.reason,
        rig.distance_m,
        (wall_clock() - started) / NS,
    )
