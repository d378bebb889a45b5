"""Lease, watchdog, e-stop and guards end to end: websocket client -> server -> simulated PLC."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from drivers.plc.infrared import AdcConfig, distance_to_volts
from drivers.plc.messages import PlcTelemetry
from drivers.state import DeviceState, LinkState
from server.control.runtime import RobotRuntime
from server.devices.wiring import REGISTER_SAMPLE_S
from server.settings import Settings
from server.stream import protocol as p
from tests.server.harness import OPERATOR, OPERATOR2, VIEWER, Running, WsClient, running_server
from tests.util import MS

PLC_POLL_S = 0.05  # the PLC driver polls at 20 Hz (settings default); changed commands go out at once


def drive(seq: int, lin: float = 0.3, ang: float = 0.0, deadman: bool = True) -> dict[str, Any]:
    return p.client_to_dict(p.Drive(seq, deadman, lin, ang))


async def holder(server: Running, user: tuple[str, str] = OPERATOR) -> WsClient:
    ws = await server.ws(await server.login(user))
    hello = await ws.wait_type("Hello")
    await ws.send({"type": "TakeLease"})
    await ws.wait_for(
        lambda c: any(m["holder_session"] == hello["session_id"] for m in c.of("LeaseState")), 3000, "lease"
    )
    await release_when_ready(ws)
    return ws


def _last_reasons(c: WsClient) -> list[str] | None:
    st = c.last("SafetyState")
    return None if st is None else list(st["reasons"])


async def release_when_ready(ws: WsClient, seq: int = 0) -> None:
    """Wait until no device fault blocks motion, then release the deadman (a new holder starts
    disarmed, and a device coming up is a trip of its own) and wait until armed."""
    await ws.wait_for(
        lambda c: (r := _last_reasons(c)) is not None and not any("fault" in x for x in r), 5000, "devices up"
    )
    await ws.send(drive(seq, 0.0, deadman=False))
    await ws.wait_for(
        lambda c: (r := _last_reasons(c)) is not None and "release the deadman" not in r, 3000, "armed"
    )


async def drive_for(ws: WsClient, seconds: float, start_seq: int = 1, lin: float = 0.3) -> int:
    """Send drive commands at 20 Hz; returns the next sequence number."""
    seq = start_seq
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await ws.send(drive(seq, lin))
        seq += 1
        await asyncio.sleep(50 * MS)
    return seq


async def drive_until_moving(ws: WsClient, server: Running, start_seq: int = 1, lin: float = 0.3) -> int:
    """Drive at 20 Hz until the PLC's registers show the tracks moving (bounded: 5 s, for a
    loaded machine where the PLC's re-arm takes several polls); returns the next sequence."""
    seq = start_seq
    end = time.monotonic() + 5000 * MS
    while left(server) <= 0 and time.monotonic() < end:
        seq = await drive_for(ws, 0.05, seq, lin)
    assert left(server) > 0, "the tracks never moved"
    return seq


def left(server: Running) -> float:
    """The left track setpoint in the PLC's command registers now."""
    return float(server.runtime.sim.plc_commands().left_speed_mps)


def first_zero_after(history: Any, t_ns: int) -> int | None:
    for stamp, left, right in history:
        if stamp > t_ns and left == 0.0 and right == 0.0:
            return int(stamp)
    return None


async def test_lease_roles_and_take_over(server: Running) -> None:
    viewer = await server.ws(await server.login(VIEWER))
    await viewer.wait_type("Hello")
    await viewer.send({"type": "TakeLease"})
    err = await viewer.wait_type("Error")
    assert err["msg_type"] == "TakeLease" and "viewers" in err["reason"]
    await viewer.send(drive(1))
    err2 = await viewer.wait_for(lambda c: len(c.of("Error")) >= 2 and c.of("Error")[1], 3000)
    assert err2["msg_type"] == "Drive" and "viewers cannot drive" in err2["reason"]

    olga = await holder(server, OPERATOR)
    oscar = await server.ws(await server.login(OPERATOR2))
    await oscar.wait_type("Hello")
    driving = asyncio.create_task(drive_for(olga, 1.5))
    history = server.runtime.sim.track_history
    for _ in range(1000):  # wait (bounded) until the tracks move, however loaded the machine
        if left(server) > 0:
            break
        await asyncio.sleep(MS)
    assert left(server) > 0
    t_takeover = time.monotonic_ns()
    await oscar.send({"type": "TakeLease"})  # explicit take-over while olga drives
    events = await viewer.wait_for(
        lambda c: [e for e in c.of("SafetyEvent") if "took over control from olga" in e["message"]],
        3000,
        "take-over event",
    )
    assert events[0]["user"] == "oscar"
    await driving
    refusal = await olga.wait_for(lambda c: [e for e in c.of("Error") if e["msg_type"] == "Drive"], 3000)
    assert "lease" in refusal[-1]["reason"]
    # the take-over stopped the tracks at once: motion never carries over to the new holder
    zero = first_zero_after(history, t_takeover)
    assert zero is not None and (zero - t_takeover) / 1e9 <= PLC_POLL_S + 0.1
    assert viewer.last("LeaseState")["holder_user"] == "oscar"  # type: ignore[index]
    for c in (viewer, olga, oscar):
        await c.close()


async def test_watchdog_zeroes_tracks_after_last_command(server: Running) -> None:
    ws = await holder(server)
    seq = await drive_until_moving(ws, server)
    await drive_for(ws, 0.3, seq)
    t_last = time.monotonic_ns()
    assert left(server) > 0
    beat = server.runtime.sim.plc_commands().heartbeat
    await asyncio.sleep(600 * MS)
    history = server.runtime.sim.track_history
    zero = first_zero_after(history, t_last)
    assert zero is not None, "tracks never reached zero"
    assert (zero - t_last) / 1e9 <= 0.3 + PLC_POLL_S + REGISTER_SAMPLE_S
    assert (zero - t_last) / 1e9 >= 0.2  # not stopped early either: the watchdog did it
    stopped_beat = server.runtime.sim.plc_commands().heartbeat
    assert stopped_beat != beat  # it was running ...
    await asyncio.sleep(150 * MS)
    assert server.runtime.sim.plc_commands().heartbeat == stopped_beat  # ... and now it stopped
    events = [e["kind"] for e in ws.of("SafetyEvent")]
    assert "watchdog" in events
    await ws.close()


async def test_socket_drop_stops_tracks(server: Running) -> None:
    ws = await holder(server)
    await drive_until_moving(ws, server)
    assert left(server) > 0
    t_drop = time.monotonic_ns()
    ws.conn.transport.abort()  # the network goes away: no close handshake
    await asyncio.sleep(500 * MS)
    zero = first_zero_after(server.runtime.sim.track_history, t_drop)
    assert zero is not None and (zero - t_drop) / 1e9 <= 0.3 + PLC_POLL_S + REGISTER_SAMPLE_S
    assert server.runtime.lease.holder is None


async def test_hidden_tab_stops_tracks(server: Running) -> None:
    ws = await holder(server)
    seq = await drive_until_moving(ws, server)
    assert left(server) > 0
    t = time.monotonic_ns()
    await ws.send({"type": "Visibility", "visible": False})
    await ws.wait_for(lambda c: [e for e in c.of("SafetyEvent") if e["kind"] == "operator_lost"], 2000)
    await asyncio.sleep(150 * MS)
    zero = first_zero_after(server.runtime.sim.track_history, t)
    assert zero is not None and (zero - t) / 1e9 <= PLC_POLL_S + 2 * REGISTER_SAMPLE_S + 0.05
    await ws.send(drive(seq))  # the sequence restarts after operator loss, any seq is fresh
    await ws.close()


async def test_estop_latches_any_client_operator_resets_never_restarts(server: Running) -> None:
    op = await holder(server)
    viewer = await server.ws(await server.login(VIEWER))
    await viewer.wait_type("Hello")
    seq = await drive_for(op, 0.5)
    await viewer.send({"type": "EStop", "reason": "viewer saw a person"})
    state = await op.wait_for(lambda c: [s for s in c.of("SafetyState") if s["estop"]], 2000, "estop state")
    assert "e-stop latched" in state[0]["reasons"]
    await op.wait_for(
        lambda c: left(server) == 0.0 and not server.runtime.sim.plc_commands().enabled,  # type: ignore[union-attr]
        1000,
        "tracks zero and disabled at the PLC",
    )
    mark = len(op.of("Error"))
    await op.send(drive(seq))
    seq += 1
    err = await op.wait_for(lambda c: [e for e in c.of("Error")[mark:] if e["msg_type"] == "Drive"], 2000)
    assert "e-stop" in err[0]["reason"]
    await viewer.send({"type": "EStopReset"})
    verr = await viewer.wait_for(lambda c: [e for e in c.of("Error") if e["msg_type"] == "EStopReset"], 2000)
    assert "operator" in verr[0]["reason"]
    assert server.runtime.safety_state.estop
    await op.send({"type": "EStopReset"})
    await op.wait_for(lambda c: c.last("SafetyState") and not c.last("SafetyState")["estop"], 2000, "reset")
    # the reset never restarts motion: a held deadman must be released first
    n_err = len(op.of("Error"))
    await op.send(drive(seq))
    seq += 1
    await op.wait_for(lambda c: len(c.of("Error")) > n_err, 2000, "refusal after reset")
    assert "release the deadman" in op.of("Error")[-1]["reason"]
    await asyncio.sleep(100 * MS)
    assert left(server) == 0.0
    await op.send(drive(seq, deadman=False))
    seq += 1
    await drive_for(op, 0.6, seq)
    assert left(server) > 0.0 and server.runtime.sim.plc_commands().enabled
    kinds = [e["kind"] for e in viewer.of("SafetyEvent")]
    assert "estop" in kinds and "estop_reset" in kinds
    await op.close()
    await viewer.close()


async def test_speed_clamped_on_server(server: Running) -> None:
    ws = await holder(server)
    await drive_for(ws, 1.5, lin=5.0)  # the browser asks for 5 m/s
    limit = server.runtime.safety.config.max_linear_mps
    assert max(v for _, v, _ in server.runtime.sim.track_history) <= limit + 1e-3
    assert left(server) == pytest.approx(limit, abs=1e-3)  # registers hold mm/s
    await ws.close()


# ---------------------------------------------------------------- guards, with hand-fed sensors


class FedDevices:
    """Devices replaced by the test: it feeds samples itself; the PLC is the sim PLC model."""

    def __init__(self) -> None:
        self.runtime: RobotRuntime | None = None

    async def __call__(
        self, settings: Settings, runtime: RobotRuntime, stack: contextlib.AsyncExitStack
    ) -> None:
        from server.devices.simfeed import SimPlc
        from sim.simulation import SimConfig, Simulation

        self.runtime = runtime
        self.plc = SimPlc(Simulation(SimConfig()), time.monotonic_ns)
        runtime.attach_plc(self.plc)
        for name in ("laser", "plc", "compass"):
            runtime.on_state(DeviceState(name, LinkState.CONNECTED, None, 10.0, 0, 0, 0, 0))


@pytest.fixture
async def fed(tmp_path: Path) -> AsyncIterator[tuple[Running, FedDevices]]:
    devices = FedDevices()
    async with running_server(tmp_path / "state", start_devices=devices) as running:
        yield running, devices


def ir_telemetry(front_m: float | None) -> PlcTelemetry:
    adc = AdcConfig()
    far = adc.volts_to_counts(distance_to_volts(1.4))
    near = far if front_m is None else adc.volts_to_counts(distance_to_volts(front_m))
    counts = (far, near, far, far, far, far, far, far)  # sensor 1 looks straight ahead
    return PlcTelemetry(time.monotonic_ns(), 0, 0, 0.0, 0.0, 0.0, 0.0, counts, 1, status=0, faults=0)


async def test_infrared_guard_refuses_motion_toward_obstacle(fed: tuple[Running, FedDevices]) -> None:
    server, devices = fed
    rt = server.runtime
    ws = await holder(server)
    rt.on_telemetry(ir_telemetry(0.25))  # 25 cm ahead, inside the 30 cm stop distance
    seq = await drive_for(ws, 0.3, 1, lin=0.3)
    assert max(left for _, left, _ in devices.plc.history) == 0.0  # no motion toward it
    state = await ws.wait_for(
        lambda c: [s for s in c.of("SafetyState") if "infrared: obstacle ahead" in s["reasons"]], 2000
    )
    assert state
    tele = await ws.wait_for(
        lambda c: [t for t in c.of("Telemetry") if t["ir"] and t["ir"][1]["status"] == "in_range"], 2000
    )
    assert tele[-1]["ir"][1]["distance_m"] == pytest.approx(0.25, abs=0.03)
    seq = await drive_for(ws, 0.4, seq, lin=-0.2)  # moving away is allowed
    assert devices.plc.commands.left_speed_mps < 0
    rt.on_telemetry(ir_telemetry(None))
    await ws.send(drive(seq, deadman=False))
    await drive_for(ws, 0.4, seq + 1, lin=0.2)
    assert devices.plc.commands.left_speed_mps > 0
    await ws.close()


async def test_tip_guard_stops_and_alarms_stair_mode_raises_limit(fed: tuple[Running, FedDevices]) -> None:
    server, devices = fed
    rt = server.runtime
    ws = await holder(server)
    seq = await drive_for(ws, 0.3)
    assert devices.plc.commands.left_speed_mps > 0
    pitch = math.radians(30.0)  # past the 20 deg normal limit, inside the 40 deg stair limit

    class Att:
        host_stamp_ns = time.monotonic_ns()
        yaw_rad = 0.0
        pitch_rad = pitch
        roll_rad = 0.0

    rt.on_compass(Att())
    alarm = await ws.wait_for(lambda c: [e for e in c.of("SafetyEvent") if e["kind"] == "tip_alarm"], 2000)
    assert "pitch 30.0" in alarm[0]["message"]
    await asyncio.sleep(60 * MS)
    assert devices.plc.commands.left_speed_mps == 0.0
    await ws.send({"type": "StairMode", "on": True})
    await ws.wait_for(lambda c: c.last("SafetyState") and c.last("SafetyState")["stair_mode"], 2000)
    assert ws.last("SafetyState")["pitch_limit_rad"] == pytest.approx(math.radians(40))  # type: ignore[index]
    rt.on_compass(Att())  # the same pitch is now within limits
    await ws.send(drive(seq, deadman=False))
    await drive_for(ws, 0.4, seq + 1)
    assert devices.plc.commands.left_speed_mps > 0
    await ws.close()
