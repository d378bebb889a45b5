"""One simulated robot in one world, stepped at a fixed rate on a virtual or real clock.

``Simulation`` owns the world, the robot and every sensor model, and their random streams
(one child of the seed per component, so adding a sensor never changes another's noise).
It is pure: no I/O, no asyncio; ``sim.embedded`` and ``sim.evaluate`` drive it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from drivers.plc.infrared import distance_to_volts
from mapping.types import Pose2D
from sim.robot import ArmParams, SimRobot, TrackParams
from sim.sensors import (
    CompassParams,
    GpsParams,
    InfraredParams,
    LaserParams,
    SimCompass,
    SimGps,
    SimInfrared,
    SimLaser,
)
from sim.world import World, corridor_office_world, world_from_map


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a simulated run.

    ``world_path`` replaces the default corridor-and-office world when given: a map as
    ``amr-console`` writes them (YAML + image, npz; see ``sim.world.world_from_map``) or a
    plain PGM/PNG occupancy image at ``world_resolution_m``. ``step_hz`` is the physics rate.
    """

    seed: int = 0
    step_hz: float = 100.0
    world_path: Path | None = None
    world_resolution_m: float = 0.05
    tracks: TrackParams = field(default_factory=TrackParams)
    arms: ArmParams = field(default_factory=ArmParams)
    laser: LaserParams = field(default_factory=LaserParams)
    compass: CompassParams = field(default_factory=CompassParams)
    infrared: InfraredParams = field(default_factory=InfraredParams)
    gps: GpsParams = field(default_factory=GpsParams)

    def build_world(self) -> World:
        if self.world_path is None:
            return corridor_office_world(self.world_resolution_m)
        return world_from_map(Path(self.world_path), self.world_resolution_m)


class Simulation:
    """The whole simulated robot. ``now_ns`` is the simulation's own time.

    Call ``command_tracks``/``command_arms`` whenever commands arrive and ``advance_to(t)``
    (or ``step()``) to move time on; sensor reads sample the state at the current time.
    """

    def __init__(self, config: SimConfig, world: World | None = None, start_ns: int = 0) -> None:
        self.config = config
        self.world = world if world is not None else config.build_world()
        seeds = np.random.SeedSequence(config.seed).spawn(5)
        rngs = [np.random.default_rng(s) for s in seeds]
        self.robot = SimRobot(self.world, config.tracks, config.arms, rngs[0])
        self.laser = SimLaser(self.world, config.laser, rngs[1])
        self.compass = SimCompass(config.compass, rngs[2])
        self.infrared = SimInfrared(self.world, config.infrared, rngs[3], distance_to_volts)
        self.gps = SimGps(config.gps, rngs[4])
        self.dt_ns = round(1e9 / config.step_hz)
        self.now_ns = start_ns
        self.steps = 0
        #: The camera (1..3) PLC1's video switch passes to the transmitter (``sim.plc_model``).
        self.video_switch = 1

    def command_tracks(self, left_mps: float, right_mps: float) -> None:
        self.robot.command_tracks(left_mps, right_mps)

    def command_arms(self, front_target_rad: float, rear_target_rad: float) -> None:
        self.robot.command_arms(front_target_rad, rear_target_rad)

    def step(self) -> None:
        """Advance one physics step of ``1 / step_hz`` seconds."""
        dt_s = self.dt_ns * 1e-9
        self.robot.step(dt_s)
        self.compass.step(dt_s)
        self.now_ns += self.dt_ns
        self.steps += 1

    def advance_to(self, t_ns: int, max_steps: int = 1000) -> int:
        """Step until ``now_ns`` reaches ``t_ns``; returns the steps taken.

        At most ``max_steps`` are taken per call so a clock jump (a suspended laptop, a
        debugger) cannot stall the caller; the simulation then skips ahead.
        """
        taken = 0
        while self.now_ns + self.dt_ns <= t_ns and taken < max_steps:
            self.step()
            taken += 1
        if self.now_ns + self.dt_ns <= t_ns:
            self.now_ns = t_ns
        return taken

    def true_pose(self) -> Pose2D:
        return self.robot.pose

    def laser_ranges_mm(self) -> npt.NDArray[np.uint32]:
        """A scan of all 769 steps from the current true pose."""
        return self.laser.ranges_mm(self.robot.pose)

    def compass_reading(self) -> tuple[float, float, float]:
        """(yaw_rad, pitch_rad, roll_rad) as the compass reports them now."""
        return self.compass.read(self.world, self.robot.pose)

    def encoder_counts(self) -> tuple[int, int]:
        return self.robot.encoder_counts()

    def infrared_volts(self) -> list[float]:
        return self.infrared.volts(self.robot.pose)

    def gps_fix(self) -> tuple[float, float] | None:
        return self.gps.fix(self.robot.pose)

    def arm_angles_rad(self) -> tuple[float, float]:
        return self.robot.front_arm_rad, self.robot.rear_arm_rad
