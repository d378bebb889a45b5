"""Global localization figures for ``amr-console bench`` (section ``localize``).

The default sim world (``sim.world.corridor_office_world``) is mapped as the server maps it
in sim mode (the sim robot's ``RobotConfig``: its grid, preprocessing and laser mount): noisy
simulated URG scans every 0.1 m along the default route (``sim.route``) are integrated into
an ``OccupancyGrid`` at their true poses (the route's map without pose error). Then, from
20 random free start poses (seeded), one simulated scan each is localized with
``server.control.localization.search_pose`` (branch and bound over the whole map, every
heading, accepted only when unique), as the server does after a restart.

A result is a *success* when accepted within 0.3 m and 5 deg of the true pose; *wrong*
when accepted farther off (the dangerous outcome); *refused* otherwise (the robot stays
not localized and the operator sets the pose). Times: wall clock per search (median,
max), the time to prepare the search grid once, and the 1-minute load average (2 shared
cores). A second pass gives each search a first guess 0.5 m and 10 deg off the truth (the
autosave's pose after a small push), tried first.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from typing import Any

import numpy as np

from mapping.config import RobotConfig
from mapping.frames import sensor_pose
from mapping.grid import OccupancyGrid
from mapping.preprocess import preprocess_urg
from mapping.scanmatch.global_search import BranchAndBoundGrid
from mapping.types import Beams, FloatArray, Pose2D
from server.control.localization import LocalizationConfig, robot_hits, search_beams, search_pose
from sim.evaluate import robot_config_for
from sim.route import CORRIDOR_OFFICE_ROUTE
from sim.sensors import LaserParams, SimLaser
from sim.simulation import SimConfig
from sim.world import World, corridor_office_world

SEED = 20261216
STARTS = 20
OK_XY_M = 0.3
OK_THETA_RAD = math.radians(5.0)


def sim_config() -> RobotConfig:
    """The robot configuration ``serve --sim`` maps with."""
    return robot_config_for(SimConfig(), "scanmatch")


def scan_at(laser: SimLaser, pose: Pose2D, config: RobotConfig, stamp_ns: int = 0) -> Beams:
    """One noisy simulated scan at the true ``pose``, preprocessed as the mapper does."""
    return preprocess_urg(laser.ranges_mm(pose), 0, 1, stamp_ns, config.preprocess)


def search_points(laser: SimLaser, pose: Pose2D, config: RobotConfig, cfg: LocalizationConfig) -> FloatArray:
    """The robot-frame hits the server's search uses, of one noisy scan at ``pose``."""
    beams = search_beams(laser.ranges_mm(pose), 0, 1, 0, config.preprocess, cfg.hit_range_m)
    return robot_hits(beams, config.laser_mount, cfg.max_points)


def free_poses(world: World, clearance_m: float, step_m: float) -> list[tuple[float, float]]:
    """Positions on a ``step_m`` lattice at least ``clearance_m`` from any occupied cell,
    inside the walls (reachable from the world's start)."""
    from scipy import ndimage

    res = world.resolution_m
    dist = ndimage.distance_transform_edt(~world.occupied) * res
    # Inside: the free region connected to the start pose.
    labels, _ = ndimage.label(~world.occupied)
    start = world.world_to_cell(world.start_pose.x_m, world.start_pose.y_m)
    assert start is not None
    inside = labels == labels[start[1], start[0]]
    out = []
    for y in np.arange(world.origin_y_m + step_m / 2, world.origin_y_m + world.height * res, step_m):
        for x in np.arange(world.origin_x_m + step_m / 2, world.origin_x_m + world.width * res, step_m):
            cell = world.world_to_cell(float(x), float(y))
            if cell is not None and inside[cell[1], cell[0]] and dist[cell[1], cell[0]] >= clearance_m:
                out.append((float(x), float(y)))
    return out


def route_poses(world: World, step_m: float = 0.1) -> list[Pose2D]:
    """True poses along the default route (``sim.route.CORRIDOR_OFFICE_ROUTE``) from the
    world's start, every ``step_m``, heading along each leg."""
    here = (world.start_pose.x_m, world.start_pose.y_m)
    out = []
    for goal in CORRIDOR_OFFICE_ROUTE:
        length = math.hypot(goal[0] - here[0], goal[1] - here[1])
        heading = math.atan2(goal[1] - here[1], goal[0] - here[0])
        for k in range(max(1, round(length / step_m))):
            f = k * step_m / length if length > 0 else 0.0
            out.append(Pose2D(here[0] + f * (goal[0] - here[0]), here[1] + f * (goal[1] - here[1]), heading))
        here = goal
    return out


def survey_map(world: World, config: RobotConfig, rng: np.random.Generator) -> OccupancyGrid:
    """The map of ``world`` the default route makes: noisy scans every 0.1 m at true poses."""
    laser = SimLaser(world, LaserParams(), rng)
    grid = OccupancyGrid(config.grid)
    for pose in route_poses(world):
        grid.integrate(sensor_pose(pose, config.laser_mount), scan_at(laser, pose, config))
    return grid


def random_starts(world: World, n: int, rng: np.random.Generator) -> list[Pose2D]:
    """``n`` free poses (0.4 m clearance), uniform over the free lattice, uniform headings."""
    cells = free_poses(world, 0.4, 0.1)
    picks = rng.choice(len(cells), size=n, replace=False)
    return [Pose2D(cells[i][0], cells[i][1], float(rng.uniform(-math.pi, math.pi))) for i in picks]


def _error(a: Pose2D, b: Pose2D) -> tuple[float, float]:
    d = math.atan2(math.sin(a.theta_rad - b.theta_rad), math.cos(a.theta_rad - b.theta_rad))
    return math.hypot(a.x_m - b.x_m, a.y_m - b.y_m), abs(d)


def _pass(
    bb: BranchAndBoundGrid,
    laser: SimLaser,
    config: RobotConfig,
    starts: list[Pose2D],
    guesses: list[Pose2D | None],
    cfg: LocalizationConfig,
) -> dict[str, Any]:
    ok = wrong = refused = 0
    times: list[float] = []
    for truth, guess in zip(starts, guesses, strict=True):
        pts = search_points(laser, truth, config, cfg)
        t0 = time.perf_counter()
        outcome = search_pose(bb, pts, guess, cfg)
        times.append((time.perf_counter() - t0) * 1000.0)
        if outcome.pose is None:
            refused += 1
            continue
        dxy, dth = _error(outcome.pose, truth)
        if dxy <= OK_XY_M and dth <= OK_THETA_RAD:
            ok += 1
        else:
            wrong += 1
    return {
        "starts": len(starts),
        "success": ok,
        "wrong": wrong,
        "refused": refused,
        "success_rate": round(ok / len(starts), 3),
        "median_ms": round(statistics.median(times), 1),
        "max_ms": round(max(times), 1),
    }


def run(quick: bool, starts: int = STARTS, seed: int = SEED) -> dict[str, Any]:
    """The ``localize`` bench section (see the module docstring)."""
    rng = np.random.default_rng(seed)
    world = corridor_office_world()
    config = sim_config()
    grid = survey_map(world, config, rng)
    cfg = LocalizationConfig()
    # Warm-up: the numba kernels are compiled (or loaded from their cache) once.
    BranchAndBoundGrid(np.zeros((8, 8)), 0.2, (0.0, 0.0), kind="log_odds")
    t0 = time.perf_counter()
    bb = BranchAndBoundGrid(
        grid.logodds, grid.resolution_m, (grid.origin_x_m, grid.origin_y_m), kind="log_odds"
    )
    prepare_ms = (time.perf_counter() - t0) * 1000.0
    laser = SimLaser(world, LaserParams(), rng)
    poses = random_starts(world, starts, rng)
    search_pose(bb, search_points(laser, poses[0], config, cfg), None, cfg)
    blind = _pass(bb, laser, config, poses, [None] * len(poses), cfg)
    guesses: list[Pose2D | None] = []
    for p in poses:
        a = float(rng.uniform(-math.pi, math.pi))
        guesses.append(
            Pose2D(p.x_m + 0.5 * math.cos(a), p.y_m + 0.5 * math.sin(a), p.theta_rad + math.radians(10))
        )
    guessed = _pass(bb, laser, config, poses, guesses, cfg)
    return {
        "localize_map": {
            "world": world.name,
            "cells": f"{grid.width}x{grid.height}@{grid.resolution_m}",
            "prepare_ms": round(prepare_ms, 1),
        },
        "localize_global_no_guess": blind,
        "localize_with_first_guess_0.5m_10deg": guessed,
        "localize_load_avg_1min": round(os.getloadavg()[0], 2),
    }
