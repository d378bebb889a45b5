"""Supervised autonomy end to end: websocket client -> server -> navigator thread -> safety
supervisor -> the simulated PLC over the real drivers (``serve --sim`` wiring)."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from server.control.autonomy_config import AutonomyConfig
from server.settings import Settings
from server.stream import protocol as p
from tests.server.control.test_teleop import FedDevices, first_zero_after, holder, ir_telemetry, left
from tests.server.harness import VIEWER, Running, WsClient, running_server

PLC_POLL_S = 0.05
#: The tests of everything but the link give the link a loaded machine's slack (the test
#: client shares the server's event loop and cores); the link tests use the default.
SLACK_LINK_S = 1.5


def autonomy_settings(**kw: Any) -> Settings:
    return Settings(autonomy=AutonomyConfig(**kw))


@pytest.fixture
async def server(tmp_path: Path) -> AsyncIterator[Running]:
    async with running_server(tmp_path / "state", autonomy_settings(link_timeout_s=SLACK_LINK_S)) as running:
        yield running


class Console:
    """What the browser console does while it holds the lease: a Drive release at 15 Hz
    (the link's heartbeat) and a Pong for every Ping."""

    def __init__(self, ws: WsClient) -> None:
        self.ws = ws
        self.seq = 1000
        self.silent = False
        self.period_s = 1 / 15
        self.last_sent_ns = 0
        self._pinged = 0
        self._task = asyncio.create_task(self._run())

    async def _run(self) -> None:
        while True:
            if not self.silent:
                self.seq += 1
                await self.ws.send(p.client_to_dict(p.Drive(self.seq, False, 0.0, 0.0)))
                self.last_sent_ns = time.monotonic_ns()
                pings = self.ws.of("Ping")
                for ping in pings[self._pinged :]:
                    await self.ws.send({"type": "Pong", "n": ping["n"]})
                self._pinged = len(pings)
            await asyncio.sleep(self.period_s)

    async def press(self, lin: float = 0.2) -> None:
        self.seq += 1
        await self.ws.send(p.client_to_dict(p.Drive(self.seq, True, lin, 0.0)))

    async def stop(self) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task


@contextlib.asynccontextmanager
async def console(server: Running) -> AsyncIterator[Console]:
    ws = await holder(server)
    auto = server.runtime.autonomy
    assert auto is not None
    await ws.wait_for(lambda _: auto.ready, 60000, "the planner compiled")
    c = Console(ws)
    try:
        yield c
    except BaseException:
        print("DEBUG", [(m["kind"], m["message"]) for m in ws.of("SafetyEvent")], ws.last("AutonomyState"))
        raise
    finally:
        await c.stop()
        await ws.close()


def ahead(server: Running, distance_m: float) -> tuple[float, float, float]:
    pose = server.runtime.mapper.pose
    return (
        pose.x_m + distance_m * math.cos(pose.theta_rad),
        pose.y_m + distance_m * math.sin(pose.theta_rad),
        pose.theta_rad,
    )


def state(c: WsClient) -> dict[str, Any] | None:
    return c.last("AutonomyState")


async def wait_state(c: WsClient, states: tuple[str, ...], timeout_ms: float, what: str) -> dict[str, Any]:
    result: dict[str, Any] = await c.wait_for(
        lambda c: (s := state(c)) is not None and s["state"] in states and s, timeout_ms, what
    )
    return result


async def test_goal_is_reached_through_the_supervisor(server: Running) -> None:
    async with console(server) as con:
        ws = con.ws
        # wait for a map around the robot, then send a goal 1.5 m ahead
        await ws.wait_for(lambda _: server.runtime.scans_integrated >= 20, 20000, "scans")
        x, y, th = ahead(server, 1.5)
        await ws.send({"type": "Goal", "x_m": x, "y_m": y, "theta_rad": th})
        st = await wait_state(ws, ("active", "blocked"), 3000, "mission on")
        assert st["mode"] == "goal" and st["owner"] == "olga"
        await ws.wait_for(lambda c: (s := state(c)) and len(s["path"]) >= 2, 5000, "a planned path")
        await ws.wait_for(lambda _: left(server) > 0, 5000, "the tracks move")
        end = await wait_state(ws, ("succeeded", "failed", "cancelled"), 60000, "mission end")
        assert end["state"] == "succeeded", (end["reason"], [e["message"] for e in ws.of("SafetyEvent")])
        pose = server.runtime.mapper.pose
        assert math.hypot(pose.x_m - x, pose.y_m - y) <= 0.2
        await ws.wait_for(lambda _: left(server) == 0.0, 2000, "tracks zero after the goal")


async def test_teleop_press_preempts_at_once(server: Running) -> None:
    async with console(server) as con:
        ws = con.ws
        await ws.wait_for(lambda _: server.runtime.scans_integrated >= 20, 20000, "scans")
        x, y, _th = ahead(server, 3.0)
        await ws.send({"type": "Goal", "x_m": x, "y_m": y, "theta_rad": None})
        await ws.wait_for(lambda _: left(server) > 0, 10000, "the tracks move")
        t = time.monotonic_ns()
        await con.press()
        st = await wait_state(ws, ("cancelled",), 2000, "pre-empted")
        assert "pre-empted: teleop input" in st["reason"]
        await ws.wait_for(lambda _: first_zero_after(server.runtime.sim.track_history, t), 1000, "zero")
        zero = first_zero_after(server.runtime.sim.track_history, t)
        assert zero is not None and (zero - t) / 1e9 <= PLC_POLL_S + 0.1


async def test_viewer_and_non_holder_cannot_start_and_bad_goals_get_errors(server: Running) -> None:
    viewer = await server.ws(await server.login(VIEWER))
    await viewer.wait_type("Hello")
    await viewer.send({"type": "Goal", "x_m": 1.0, "y_m": 0.0})
    err = await viewer.wait_type("Error")
    assert err["msg_type"] == "Goal" and "viewers" in err["reason"]
    for bad, why in (
        ({"type": "Goal", "x_m": "1", "y_m": 0.0}, "x_m: expected a number"),
        ({"type": "Goal", "x_m": 1.0}, "missing field 'y_m'"),
        ({"type": "Waypoints", "waypoints": [{"x_m": 1.0}]}, "waypoints[0]: missing field 'y_m'"),
        ({"type": "AutonomyControl", "action": "stop"}, "action: expected one of"),
    ):
        n = len(viewer.of("Error"))
        await viewer.send(bad)
        e = await viewer.wait_for(lambda c, n=n: len(c.of("Error")) > n and c.of("Error")[-1], 2000)
        assert why in e["reason"], (bad, e)
    async with console(server) as con:
        ws = con.ws
        assert state(ws) is not None and state(ws)["state"] == "idle"  # type: ignore[index]
        await ws.send({"type": "Waypoints", "waypoints": [], "run": True})
        e = await ws.wait_for(lambda c: [m for m in c.of("Error") if m["msg_type"] == "Waypoints"], 2000)
        assert "empty" in e[0]["reason"]
        await ws.send({"type": "AutonomyControl", "action": "pause"})
        e = await ws.wait_for(
            lambda c: [m for m in c.of("Error") if m["msg_type"] == "AutonomyControl"], 2000
        )
        assert "no mission" in e[0]["reason"]
    await viewer.close()


async def test_estop_during_autonomy_latches_and_cancels(server: Running) -> None:
    async with console(server) as con:
        ws = con.ws
        await ws.wait_for(lambda _: server.runtime.scans_integrated >= 20, 20000, "scans")
        x, y, _ = ahead(server, 3.0)
        await ws.send({"type": "Goal", "x_m": x, "y_m": y, "theta_rad": None})
        await ws.wait_for(lambda _: left(server) > 0, 10000, "the tracks move")
        await ws.send({"type": "EStop", "reason": "test"})
        st = await wait_state(ws, ("cancelled",), 2000, "cancelled by the e-stop")
        assert "e-stop" in st["reason"]
        await ws.wait_for(lambda _: left(server) == 0.0, 1000, "zero")
        assert server.runtime.safety_state.estop
        await ws.send({"type": "Goal", "x_m": x, "y_m": y})
        e = await ws.wait_for(lambda c: [m for m in c.of("Error") if m["msg_type"] == "Goal"], 2000)
        assert "e-stop latched" in e[0]["reason"]


async def test_not_localized_refuses_autonomy_and_a_set_pose_preempts_it(server: Running) -> None:
    async with console(server) as con:
        ws = con.ws
        x, y = await _goal_and_move(server, con, 3.0)
        pose = server.runtime.mapper.pose
        await ws.send({"type": "SetPose", "x_m": pose.x_m, "y_m": pose.y_m, "heading_rad": pose.theta_rad})
        st = await wait_state(ws, ("cancelled",), 2000, "pre-empted by the pose estimate")
        assert "the pose was set" in st["reason"]
        await ws.wait_for(lambda _: left(server) == 0.0, 1000, "zero")
        server.runtime.localization.require(None, "test")  # as after a restart on a saved map
        await ws.send({"type": "Goal", "x_m": x, "y_m": y})
        e = await ws.wait_for(lambda c: [m for m in c.of("Error") if m["msg_type"] == "Goal"], 2000)
        assert "not localized" in e[0]["reason"]
        assert left(server) == 0.0


async def _goal_and_move(server: Running, con: Console, distance_m: float) -> tuple[float, float]:
    ws = con.ws
    await ws.wait_for(lambda _: server.runtime.scans_integrated >= 20, 20000, "scans")
    x, y, _ = ahead(server, distance_m)
    await ws.send({"type": "Goal", "x_m": x, "y_m": y, "theta_rad": None})
    await ws.wait_for(lambda _: left(server) > 0, 10000, "the tracks move")
    return x, y


async def test_link_loss_stop_zeroes_the_tracks(tmp_path: Path) -> None:
    cfg = AutonomyConfig()  # the defaults: link_behaviour stop, link_timeout_s 0.25
    async with running_server(tmp_path / "state", Settings(autonomy=cfg)) as server, console(server) as con:
        ws = con.ws
        await _goal_and_move(server, con, 3.0)
        start = server.runtime.mapper.pose
        await ws.wait_for(
            lambda _: (
                math.hypot(
                    server.runtime.mapper.pose.x_m - start.x_m, server.runtime.mapper.pose.y_m - start.y_m
                )
                > 0.2
            ),
            10000,
            "under way",
        )
        con.silent = True  # the radio drops: the socket stays open, nothing arrives
        await asyncio.sleep(0)
        t_drop = con.last_sent_ns
        st = await wait_state(ws, ("paused",), 3000, "stopped by the link loss")
        assert "operator link lost" in st["reason"] and "waiting for the operator" in st["reason"]
        history = server.runtime.sim.track_history
        # the registers' final change to zero (one in passing, between two commands, is not it)
        await ws.wait_for(lambda _: history[-1][1:] == (0.0, 0.0), 1000, "zero at the registers")
        zero = history[-1][0]
        assert zero > t_drop
        took_s = (zero - t_drop) / 1e9
        print(f"link drop -> tracks zero at the PLC registers: {took_s * 1e3:.0f} ms")
        # not before the link timeout (the loss stopped it), and within it plus slack for this
        # loaded machine (the figure itself is measured by `amr-console bench --only autonomy_link`)
        assert cfg.link_timeout_s - 0.02 <= took_s <= cfg.link_timeout_s + 1.0
        events = [e for e in ws.of("SafetyEvent") if e["kind"] == "link_lost"]
        assert events and "link_behaviour stop" in events[0]["message"]
        con.silent = False
        await ws.wait_for(
            lambda c: [e for e in c.of("SafetyEvent") if e["kind"] == "link_back"], 3000, "back"
        )
        assert left(server) == 0.0  # the robot waits for the operator


async def test_link_loss_retreat_drives_back_to_the_last_good_point(tmp_path: Path) -> None:
    cfg = AutonomyConfig(link_behaviour="retreat", link_timeout_s=0.6)
    async with running_server(tmp_path / "state", Settings(autonomy=cfg)) as server, console(server) as con:
        ws = con.ws
        auto = server.runtime.autonomy
        assert auto is not None
        await _goal_and_move(server, con, 5.0)
        start = server.runtime.mapper.pose
        await ws.wait_for(
            lambda _: (
                math.hypot(
                    server.runtime.mapper.pose.x_m - start.x_m, server.runtime.mapper.pose.y_m - start.y_m
                )
                > 1.5
            ),
            20000,
            "1.5 m under way",
        )
        assert any(pt.good for pt in auto.link.trail)
        con.period_s = 0.4  # the link gets poor (gaps above half the timeout) before it drops
        poor = server.runtime.mapper.pose
        await ws.wait_for(
            lambda _: (
                math.hypot(
                    server.runtime.mapper.pose.x_m - poor.x_m, server.runtime.mapper.pose.y_m - poor.y_m
                )
                > 0.8
            ),
            20000,
            "0.8 m on a poor link",
        )
        con.silent = True
        st = await ws.wait_for(lambda c: (s := state(c)) and s["mode"] == "retreat" and s, 5000, "retreat")
        assert st["owner"] == "olga"
        good = [pt for pt in auto.link.trail if pt.good]
        target = good[-1]
        lost_at = server.runtime.mapper.pose
        end = await wait_state(ws, ("succeeded", "failed", "cancelled"), 60000, "retreat end")
        assert end["state"] == "succeeded", end["reason"]
        await ws.wait_for(lambda _: left(server) == 0.0, 2000, "stopped at the end of the retreat")
        pose = server.runtime.mapper.pose
        end_m = math.hypot(pose.x_m - target.x_m, pose.y_m - target.y_m)
        print(
            f"retreat: lost {math.hypot(lost_at.x_m - target.x_m, lost_at.y_m - target.y_m):.2f} m past the "
            f"last good point, stopped {end_m:.3f} m from it"
        )
        assert end_m <= 0.2
        kinds = [e["kind"] for e in ws.of("SafetyEvent")]
        assert "link_retreat" in kinds and "link_retreat_done" in kinds
        con.silent = False
        await ws.wait_for(
            lambda c: [e for e in c.of("SafetyEvent") if e["kind"] == "link_back"], 3000, "back"
        )
        assert left(server) == 0.0


# ---------------------------------------------------------------- guards on autonomous motion


@pytest.fixture
async def fed(tmp_path: Path) -> AsyncIterator[tuple[Running, FedDevices]]:
    """Hand-fed sensors (no laser: the map stays unknown, which the default costmap allows at
    a cost) and the sim PLC model recording every command: the robot does not move in the
    mapper, so the navigator keeps asking for forward motion."""
    devices = FedDevices()
    async with running_server(
        tmp_path / "state", autonomy_settings(link_timeout_s=SLACK_LINK_S), start_devices=devices
    ) as running:
        yield running, devices


def forward(devices: FedDevices) -> float:
    c = devices.plc.commands
    return float(c.left_speed_mps + c.right_speed_mps) / 2


async def _autonomy_driving(server: Running, devices: FedDevices) -> Console:
    ws = await holder(server)
    auto = server.runtime.autonomy
    assert auto is not None
    await ws.wait_for(lambda _: auto.ready, 60000, "the planner compiled")
    con = Console(ws)
    await ws.send({"type": "Goal", "x_m": 3.0, "y_m": 0.0, "theta_rad": None})
    await ws.wait_for(lambda _: devices.plc.commands.left_speed_mps > 0, 10000, "autonomous motion")
    return con


async def test_ir_guard_stops_autonomous_motion_toward_the_obstacle(fed: tuple[Running, FedDevices]) -> None:
    server, devices = fed
    rt = server.runtime
    con = await _autonomy_driving(server, devices)
    ws = con.ws
    try:
        rt.on_telemetry(ir_telemetry(0.25))  # 25 cm ahead, inside the 30 cm stop distance
        # the next control tick (50 Hz) writes it: no forward motion, turning stays allowed
        await ws.wait_for(lambda _: forward(devices) <= 1e-9, 200, "no forward motion at the PLC")
        st = await ws.wait_for(
            lambda c: (s := state(c)) and s["reason"] == "IR guard: obstacle ahead" and s, 3000, "IR reason"
        )
        assert st["state"] == "blocked"
        mark = len(devices.plc.history)
        auto = server.runtime.autonomy
        assert auto is not None
        n0 = auto.drive_requests
        await ws.wait_for(lambda _: auto.drive_requests >= n0 + 5, 3000, "more autonomous requests")
        assert max(lr + rr for _, lr, rr in list(devices.plc.history)[mark:]) <= 1e-9  # none toward it
        rt.on_telemetry(ir_telemetry(None))  # the obstacle is gone: motion resumes, as for teleop
        await ws.wait_for(lambda _: forward(devices) > 0, 5000, "motion again")
        # the drive reply comes back from the control thread: the state follows within a tick
        await wait_state(ws, ("active",), 1000, "active again")
    finally:
        await con.stop()
        await ws.close()


async def test_tip_guard_stops_and_pauses_autonomy(fed: tuple[Running, FedDevices]) -> None:
    server, devices = fed
    rt = server.runtime
    con = await _autonomy_driving(server, devices)
    ws = con.ws
    try:

        class Att:
            host_stamp_ns = time.monotonic_ns()
            yaw_rad = 0.0
            pitch_rad = math.radians(30.0)  # past the 20 deg limit
            roll_rad = 0.0

        rt.on_compass(Att())
        # the hard stop is the control thread's next step: at the PLC within a tick or two
        await ws.wait_for(
            lambda _: (
                devices.plc.commands.left_speed_mps == 0.0 and devices.plc.commands.right_speed_mps == 0.0
            ),
            200,
            "the tip guard's hard stop at the PLC",
        )
        st = await wait_state(ws, ("paused",), 3000, "paused by the tip guard")
        assert st["reason"].startswith("tip guard: tip alarm")
        Att.pitch_rad = 0.0
        rt.on_compass(Att())  # level again: the mission stays paused for the operator
        await ws.wait_for(lambda c: [e for e in c.of("SafetyEvent") if e["kind"] == "tip_clear"], 2000)
        mark = len(devices.plc.history)
        await ws.wait_for(
            lambda _: rt.safety_state.reasons is not None and len(ws.of("LinkQuality")) >= 2, 5000
        )
        assert max(left for _, left, _ in list(devices.plc.history)[mark:] or [(0, 0.0, 0.0)]) == 0.0
        assert state(ws)["state"] == "paused"  # type: ignore[index]
        await ws.send({"type": "AutonomyControl", "action": "resume"})
        await ws.wait_for(lambda _: devices.plc.commands.left_speed_mps > 0, 5000, "resumed")
    finally:
        await con.stop()
        await ws.close()


async def test_explore_reports_the_explored_area_against_time(server: Running) -> None:
    """``ExploreProgress`` over the real websocket: a sample a second from t = 0 while the
    exploration runs, the area measured from the planner's costmaps, and a last message
    (``active`` false) when it ends, which a client connecting later still gets."""
    async with console(server) as con:
        ws = con.ws
        await ws.wait_for(lambda _: server.runtime.scans_integrated >= 20, 20000, "scans")
        await ws.send({"type": "Explore", "return_home": False})
        await wait_state(ws, ("active", "blocked", "paused"), 10000, "exploring")

        def progressed(c: WsClient) -> Any:
            m = c.last("ExploreProgress")
            return m is not None and m["active"] and len(m["samples"]) >= 3 and m

        msg = await ws.wait_for(progressed, 20000, "three progress samples")
        times = [t for t, _ in msg["samples"]]
        assert times[0] == 0.0 and times == sorted(times) and msg["mission_s"] >= times[-1]
        # The known-free area of the live grid (the planner's copy is at most one costmap
        # period older, and mapping only adds to it while the robot explores slowly).
        grid = server.runtime.mapper.grid
        occ = grid.occupancy()
        live_m2 = float(((occ >= 0) & (occ <= 20)).sum()) * grid.resolution_m**2
        assert 0 < msg["explored_m2"] == msg["samples"][-1][1] <= live_m2 * 1.1 + 0.5
        await ws.send({"type": "AutonomyControl", "action": "cancel"})
        await wait_state(ws, ("cancelled",), 10000, "cancelled")
        end = await ws.wait_for(
            lambda c: (m := c.last("ExploreProgress")) is not None and not m["active"] and m, 10000, "the end"
        )
        assert len(end["samples"]) >= len(msg["samples"])
    late = await holder(server)
    try:
        kept = await late.wait_for(lambda c: c.last("ExploreProgress"), 10000, "the kept curve")
        assert kept["samples"] == end["samples"] and not kept["active"]
    finally:
        await late.close()
