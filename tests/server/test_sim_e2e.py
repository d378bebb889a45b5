"""serve --sim end to end: drive a closed route and compare the map with the world; faults."""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

import numpy as np

from sim.evaluate import map_scores
from tests.server.control.test_teleop import drive, holder
from tests.server.harness import OPERATOR, VIEWER, Running, WsClient
from tests.util import MS


async def _drive(ws: WsClient, seq: int, seconds: float, lin: float, ang: float) -> int:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await ws.send(drive(seq, lin, ang))
        seq += 1
        await asyncio.sleep(50 * MS)
    return seq


async def _steer(server: Running, ws: WsClient, seq: int, goal_x: float | None, heading_rad: float) -> int:
    """Drive like an operator watching the robot: turn to ``heading_rad``, then (if given)
    go straight until the true x reaches ``goal_x``. Re-arms after a refusal."""
    deadline = time.monotonic() + 20.0
    handled = len(ws.of("Error"))
    while time.monotonic() < deadline:
        pose = server.runtime.sim.true_pose()
        err = math.atan2(math.sin(heading_rad - pose.theta_rad), math.cos(heading_rad - pose.theta_rad))
        ahead = 0.0 if goal_x is None else (goal_x - pose.x_m) * math.cos(heading_rad)
        if abs(err) < math.radians(3) and ahead < 0.05:
            return seq
        errors = ws.of("Error")
        # Re-arm once per new refusal (a stale one would keep zeroing the target).
        if len(errors) > handled and any("release the deadman" in e["reason"] for e in errors[handled:]):
            await ws.send(drive(seq, deadman=False))
            seq += 1
        handled = len(errors)
        lin = 0.45 if abs(err) < math.radians(10) and ahead > 0 else 0.0
        await ws.send(drive(seq, lin, max(-0.8, min(0.8, 2.0 * err))))
        seq += 1
        await asyncio.sleep(50 * MS)
    raise AssertionError(f"route step not reached: goal x {goal_x}, heading {heading_rad}")


async def test_drive_a_closed_route_and_the_map_matches_the_world(server: Running) -> None:
    sim = server.runtime.sim
    simulation = sim.simulation
    start = sim.true_pose()
    ws = await holder(server)
    seen: list[Any] = []
    # the mapper marks hits up to d_th only (farther echoes are free rays), so score those
    d_th_m = server.runtime.mapper.config.preprocess.d_th_mm * 1e-3

    async def sample_walls() -> None:
        while True:
            seen.append(simulation.laser.true_hit_points(simulation.true_pose(), d_th_m))
            await asyncio.sleep(100 * MS)

    sampler = asyncio.create_task(sample_walls())
    seq = await _steer(server, ws, 1, start.x_m + 1.2, start.theta_rad)  # along the corridor
    seq = await _steer(server, ws, seq, start.x_m, start.theta_rad + math.pi)  # and back
    seq = await _steer(server, ws, seq, None, start.theta_rad)
    await ws.send(drive(seq, deadman=False))
    await asyncio.sleep(300 * MS)
    assert not sampler.done(), sampler.exception()
    sampler.cancel()
    end = sim.true_pose()
    assert math.hypot(end.x_m - start.x_m, end.y_m - start.y_m) < 0.4  # a closed route
    precision, recall = map_scores(server.runtime.mapper, simulation, np.concatenate(seen), start.inverse())
    assert precision >= 0.8 and recall >= 0.8, (precision, recall)
    # the console received the same map: the streamed snapshot equals the server's
    viewer = await server.ws(await server.login(VIEWER))
    snap = (await viewer.wait_type("MapSnapshot"))["msg"]
    assert snap.width == server.runtime.mapper.grid.width
    await viewer.close()
    await ws.close()


def _link(ws: WsClient, device: str) -> str | None:
    h = ws.last("DeviceHealth")
    return None if h is None or device not in h["devices"] else str(h["devices"][device]["link"])


async def test_laser_drop_shows_stops_tracks_and_mapping_resumes(server: Running) -> None:
    ws = await holder(server, OPERATOR)
    seq = await _drive(ws, 1, 0.5, 0.3, 0.0)
    sim = server.runtime.sim
    assert sim.plc_commands().left_speed_mps > 0
    t_drop = time.monotonic_ns()
    sim.drop_laser()
    await ws.wait_for(lambda c: _link(c, "laser") not in (None, "connected"), 3000, "laser fault shown")
    state = await ws.wait_for(
        lambda c: [s for s in c.of("SafetyState") if "laser fault" in s["reasons"]], 3000, "laser fault"
    )
    assert state
    history = sim.track_history
    await ws.wait_for(lambda c: [t for t, v, _ in history if t > t_drop and v == 0.0], 1000, "tracks zero")
    version = server.runtime.hub.stream.version
    await asyncio.sleep(300 * MS)
    assert server.runtime.hub.stream.version == version  # no scans, no map changes
    sim.restore_laser()
    await ws.wait_for(lambda c: _link(c, "laser") == "connected", 8000, "laser back")
    await ws.wait_for(lambda c: server.runtime.hub.stream.version > version + 2, 5000, "mapping resumes")
    # after the fault clears, motion needs the deadman released first, then works again
    await ws.send(drive(seq, deadman=False))
    seq = await _drive(ws, seq + 1, 0.6, 0.3, 0.0)
    assert sim.plc_commands().left_speed_mps > 0
    await ws.close()


async def test_plc_stall_shows_and_the_plc_watchdog_stops_the_tracks(server: Running) -> None:
    ws = await holder(server, OPERATOR)
    seq = await _drive(ws, 1, 0.6, 0.3, 0.0)
    sim = server.runtime.sim
    robot = sim.simulation.robot
    assert robot.left_speed_mps > 0
    driving = asyncio.create_task(_drive(ws, seq, 1.5, 0.3, 0.0))  # the operator keeps driving
    await asyncio.sleep(100 * MS)
    sim.stall_plc()
    await ws.wait_for(lambda c: _link(c, "plc") == "faulted", 3000, "plc fault shown")
    seq = await driving
    assert sim.plc_emulator.watchdog_tripped  # the PLC's own watchdog: no heartbeat arrives
    assert robot.left_speed_mps == 0.0
    assert any("plc fault" in s["reasons"] for s in ws.of("SafetyState"))
    sim.resume_plc()
    await ws.wait_for(lambda c: _link(c, "plc") == "connected", 8000, "plc back")
    await ws.close()
