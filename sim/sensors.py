"""Simulated sensors: URG-04LX laser, compass/AHRS, infrared ring, GPS.

Each model reads the true state of a ``SimRobot`` in a ``World`` and draws its noise from
its own ``numpy.random.Generator``, so a seed reproduces a run exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from mapping.types import Pose2D, wrap_angle
from sim.world import World

#: URG-04LX geometry (protocols.md 1.4): steps 0..768, 1024 steps per turn, front step 384.
URG_STEPS = 769
URG_FIRST_VALID = 44
URG_LAST_VALID = 725
URG_FRONT_STEP = 384
URG_RAD_PER_STEP = 2.0 * math.pi / 1024.0
#: URG error codes (protocols.md 1.6) the model emits.
URG_CODE_NO_ECHO = 0  # nothing returned within range ("object possibly at 22 m")
URG_CODE_LOW_INTENSITY = 1
URG_CODE_NON_MEASURABLE = 19


def urg_step_angles_rad() -> npt.NDArray[np.float64]:
    """Laser-frame bearing of every step 0..768 (0 = forward, CCW positive)."""
    return (np.arange(URG_STEPS, dtype=np.float64) - URG_FRONT_STEP) * URG_RAD_PER_STEP


@dataclass(frozen=True, slots=True)
class LaserParams:
    """Laser model. ``mount`` is T_robot_laser (paper: 0.3 m ahead of the centre).

    Range noise is Gaussian with std ``noise_floor_m`` below 1 m and ``noise_fraction`` of
    the range beyond (URG-04LX: +-10 mm to 1 m, 1 % beyond). ``dropout_prob`` is the chance a
    beam returns the low-intensity code instead of a distance.
    """

    mount: Pose2D = field(default_factory=lambda: Pose2D(0.3, 0.0, 0.0))
    min_range_m: float = 0.02
    max_range_m: float = 5.6
    noise_floor_m: float = 0.01
    noise_fraction: float = 0.01
    dropout_prob: float = 0.002


class SimLaser:
    """Raycasts the URG-04LX's 769 steps from the robot's true pose."""

    def __init__(self, world: World, params: LaserParams, rng: np.random.Generator) -> None:
        self.world = world
        self.params = params
        self._rng = rng
        self._angles = urg_step_angles_rad()

    def true_ranges_m(self, robot_pose: Pose2D) -> npt.NDArray[np.float64]:
        """Noise-free ranges for steps 0..768 (inf where nothing is within ``max_range_m``)."""
        lp = robot_pose.compose(self.params.mount)
        return self.world.raycast(lp.x_m, lp.y_m, self._angles + lp.theta_rad, self.params.max_range_m)

    def true_hit_points(self, robot_pose: Pose2D, max_range_m: float) -> npt.NDArray[np.float64]:
        """World (x, y) of the noise-free hits of steps 44..725 nearer than ``max_range_m``.

        Each point is nudged a micrometre along its ray so it lies inside the wall cell
        it struck (a ray stops on the cell's face).
        """
        d = self.true_ranges_m(robot_pose)
        lp = robot_pose.compose(self.params.mount)
        a = self._angles + lp.theta_rad
        ok = np.isfinite(d) & (d < max_range_m)
        ok[:URG_FIRST_VALID] = False
        ok[URG_LAST_VALID + 1 :] = False
        r = d[ok] + 1e-6
        return np.stack([lp.x_m + r * np.cos(a[ok]), lp.y_m + r * np.sin(a[ok])], axis=1)

    def ranges_mm(self, robot_pose: Pose2D) -> npt.NDArray[np.uint32]:
        """One scan as the device encodes it: mm per step 0..768, error codes (< 20) where
        there is no valid distance."""
        p = self.params
        true_m = self.true_ranges_m(robot_pose)
        finite = np.isfinite(true_m)
        safe = np.where(finite, true_m, 0.0)
        std = np.maximum(p.noise_floor_m, p.noise_fraction * safe)
        noisy = safe + self._rng.normal(0.0, 1.0, URG_STEPS) * std
        out = np.rint(noisy * 1000.0).astype(np.int64)
        out = np.where(finite & (noisy <= p.max_range_m), out, URG_CODE_NO_ECHO)
        out = np.where(finite & (noisy < p.min_range_m), URG_CODE_NON_MEASURABLE, out)
        drop = self._rng.random(URG_STEPS) < p.dropout_prob
        out = np.where(drop & finite, URG_CODE_LOW_INTENSITY, out)
        result: npt.NDArray[np.uint32] = out.astype(np.uint32)
        return result


@dataclass(frozen=True, slots=True)
class CompassParams:
    """Compass/AHRS model.

    Yaw = true heading + ``yaw_offset_rad`` (the compass zero vs the world x axis) + a slow
    magnetic disturbance (Ornstein-Uhlenbeck, stationary std ``disturbance_std_rad``, time
    constant ``disturbance_tau_s``) + white noise ``yaw_noise_std_rad``. Pitch and roll are
    the terrain's plus white noise ``tilt_noise_std_rad``.
    """

    yaw_offset_rad: float = 0.0
    yaw_noise_std_rad: float = math.radians(0.5)
    disturbance_std_rad: float = math.radians(1.5)
    disturbance_tau_s: float = 30.0
    tilt_noise_std_rad: float = math.radians(0.2)


class SimCompass:
    """Compass readings; call ``step(dt_s)`` with the simulation so the disturbance evolves."""

    def __init__(self, params: CompassParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self.disturbance_rad = 0.0

    def step(self, dt_s: float) -> None:
        p = self.params
        if p.disturbance_std_rad <= 0.0:
            return
        a = math.exp(-dt_s / p.disturbance_tau_s)
        self.disturbance_rad = a * self.disturbance_rad + float(
            self._rng.normal(0.0, p.disturbance_std_rad * math.sqrt(1.0 - a * a))
        )

    def read(self, world: World, pose: Pose2D) -> tuple[float, float, float]:
        """(yaw_rad, pitch_rad, roll_rad): yaw CCW, REP-103 pitch/roll (see World.attitude)."""
        p = self.params
        pitch, roll = world.attitude(pose.x_m, pose.y_m, pose.theta_rad)
        yaw = pose.theta_rad + p.yaw_offset_rad + self.disturbance_rad
        yaw += float(self._rng.normal(0.0, p.yaw_noise_std_rad))
        n_pitch, n_roll = self._rng.normal(0.0, p.tilt_noise_std_rad, 2)
        return wrap_angle(yaw), pitch + float(n_pitch), roll + float(n_roll)


def default_ir_mounts(length_m: float = 1.0, width_m: float = 0.5) -> tuple[Pose2D, ...]:
    """Eight sensors around the body: three front, one per side, three rear."""
    hl, hw = 0.5 * length_m, 0.5 * width_m
    return (
        Pose2D(hl, hw * 0.8, math.radians(30)),
        Pose2D(hl, 0.0, 0.0),
        Pose2D(hl, -hw * 0.8, math.radians(-30)),
        Pose2D(0.0, hw, math.radians(90)),
        Pose2D(0.0, -hw, math.radians(-90)),
        Pose2D(-hl, hw * 0.8, math.radians(150)),
        Pose2D(-hl, 0.0, math.pi),
        Pose2D(-hl, -hw * 0.8, math.radians(-150)),
    )


@dataclass(frozen=True, slots=True)
class InfraredParams:
    """Sharp GP2Y0A02YK ring: sensor poses T_robot_sensor and output noise in volts."""

    mounts: tuple[Pose2D, ...] = field(default_factory=default_ir_mounts)
    noise_std_v: float = 0.01
    max_range_m: float = 3.0


class SimInfrared:
    """True distances along each sensor's axis turned into volts through the datasheet curve.

    ``distance_to_volts`` maps metres to the sensor's output voltage (the simulation passes
    ``drivers.plc.infrared.distance_to_volts``, the GP2Y0A02YK curve).
    """

    def __init__(
        self,
        world: World,
        params: InfraredParams,
        rng: np.random.Generator,
        distance_to_volts: Callable[[float], float],
    ) -> None:
        self.world = world
        self.params = params
        self._rng = rng
        self._to_volts = distance_to_volts

    def distances_m(self, pose: Pose2D) -> list[float]:
        """Noise-free distance per sensor (inf beyond ``max_range_m``)."""
        out = []
        for mount in self.params.mounts:
            sp = pose.compose(mount)
            d = self.world.raycast(sp.x_m, sp.y_m, np.array([sp.theta_rad]), self.params.max_range_m)
            out.append(float(d[0]))
        return out

    def volts(self, pose: Pose2D) -> list[float]:
        """Output voltage per sensor, with noise, never below 0."""
        noise = self._rng.normal(0.0, self.params.noise_std_v, len(self.params.mounts))
        return [
            max(0.0, self._to_volts(d if math.isfinite(d) else self.params.max_range_m) + float(n))
            for d, n in zip(self.distances_m(pose), noise, strict=True)
        ]


@dataclass(frozen=True, slots=True)
class GpsParams:
    """A fix at ``lat0_deg``/``lon0_deg`` for world (0, 0), world +x east, +y north."""

    lat0_deg: float = 39.9590
    lon0_deg: float = 116.3560
    noise_std_m: float = 2.5
    enabled: bool = True


_EARTH_RADIUS_M = 6_371_000.0


class SimGps:
    """Latitude/longitude of the robot on a local tangent plane, with noise."""

    def __init__(self, params: GpsParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng

    def fix(self, pose: Pose2D) -> tuple[float, float] | None:
        """(lat_deg, lon_deg), or None when the receiver is disabled."""
        p = self.params
        if not p.enabled:
            return None
        nx, ny = self._rng.normal(0.0, p.noise_std_m, 2)
        lat = p.lat0_deg + math.degrees((pose.y_m + ny) / _EARTH_RADIUS_M)
        lon = p.lon0_deg + math.degrees(
            (pose.x_m + nx) / (_EARTH_RADIUS_M * math.cos(math.radians(p.lat0_deg)))
        )
        return lat, lon
