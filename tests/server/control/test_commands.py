"""``server/control/commands.py``: who may do what, and what each client message does to the
PLC, the supervisor and the lease. The PLC is the simulator's PLC model (``SimPlc``, the
same object ``serve --sim`` with the in-process feed drives); the clock is injected."""

from __future__ import annotations

import json
from collections.abc import Callable

import pytest

from drivers.compass.types import CompassMsg
from drivers.state import DeviceState, LinkState
from mapping.config import RobotConfig
from mapping.mapper import Mapper
from server.control.commands import ARM_PRESETS, handle_command
from server.control.runtime import RobotRuntime
from server.control.safety import SafetyConfig
from server.devices.simfeed import SimPlc
from server.settings import InfraredSettings
from server.stream import protocol as p
from server.stream import protocol_binary as pb
from server.stream.hub import ClientChannel, Hub
from server.stream.mapstream import MapStream
from sim.simulation import SimConfig, Simulation

#: Past the runtime's re-arm hold after the heartbeat starts (100 ms).
REARMED_NS = 200_000_000


class Robot:
    """A runtime with the simulated PLC attached, an operator pair and a viewer."""

    def __init__(self) -> None:
        self.now_ns = 10**9
        clock: Callable[[], int] = lambda: self.now_ns  # noqa: E731
        mapper = Mapper(RobotConfig())
        # A compass that never times out here (its loss has its own tests in test_safety.py).
        safety = SafetyConfig(attitude_timeout_s=3600.0)
        self.rt = RobotRuntime(
            mapper, Hub(MapStream(lambda: mapper.grid)), safety, InfraredSettings(), clock=clock
        )
        self.plc = SimPlc(Simulation(SimConfig()), clock)
        self.rt.attach_plc(self.plc)
        for name in ("laser", "plc"):  # never connected counts as faulted
            self.rt.on_state(DeviceState(name, LinkState.CONNECTED, None, 10.0, 0, 0, 0, 0))
        self.rt.on_compass(CompassMsg(self.now_ns, 0.0, 0.0, 0.0))
        self.ada = self.rt.hub.connect("ada", "operator")
        self.bob = self.rt.hub.connect("bob", "operator")
        self.eve = self.rt.hub.connect("eve", "viewer")
        self.seq = 0

    def send(self, ch: ClientChannel, msg: p.ClientMessage) -> str | None:
        """One message; the control loop is not started, so it runs inline and has replied."""
        replies: list[str | None] = []
        handle_command(self.rt, ch, msg, replies.append)
        assert len(replies) == 1, replies  # every message is answered exactly once
        return replies[0]

    def drive(self, ch: ClientChannel, linear_mps: float = 0.2, deadman: bool = True) -> str | None:
        self.seq += 1
        return self.send(ch, p.Drive(self.seq, deadman, linear_mps, 0.0))

    def holding(self, ch: ClientChannel) -> None:
        """``ch`` takes the lease and releases the deadman (a new holder starts disarmed)."""
        assert self.send(ch, p.TakeLease()) is None
        assert self.drive(ch, 0.0, deadman=False) is None

    def driving(self, ch: ClientChannel) -> None:
        """``ch`` takes the lease and drives forward until the tracks move."""
        self.holding(ch)
        assert self.drive(ch) is None
        self.now_ns += REARMED_NS
        assert self.drive(ch) is None
        assert self.plc.left_mps > 0 and self.plc.right_mps > 0

    def events(self, ch: ClientChannel) -> list[str]:
        return [f for f in ch.take_batch() if isinstance(f, str)]


@pytest.fixture
def robot() -> Robot:
    return Robot()


def test_viewers_cannot_drive_take_the_lease_or_send_operator_commands(robot: Robot) -> None:
    assert robot.drive(robot.eve) == "viewers cannot drive"
    assert robot.send(robot.eve, p.TakeLease()) == "viewers cannot take control"
    assert robot.send(robot.eve, p.SaveMap()) == "viewers cannot send SaveMap"
    assert robot.send(robot.eve, p.Camera(2)) == "viewers cannot send Camera"
    assert robot.send(robot.eve, p.Recording("start")) == "viewers cannot send Recording"
    assert robot.rt.lease.holder is None
    assert robot.plc.writes == 0 and robot.plc.camera == 1


def test_only_the_lease_holder_moves_the_tracks(robot: Robot) -> None:
    assert robot.drive(robot.ada) == "not the control lease holder"
    assert robot.plc.left_mps == 0.0
    robot.driving(robot.ada)
    assert robot.drive(robot.bob) == "not the control lease holder"
    assert robot.plc.left_mps > 0  # bob's refusal did not disturb ada's motion


def test_take_over_stops_the_tracks_and_names_both_users(robot: Robot) -> None:
    robot.driving(robot.ada)
    robot.events(robot.eve)
    assert robot.send(robot.bob, p.TakeLease()) is None
    assert robot.rt.lease.holder == robot.bob.id
    assert (robot.plc.left_mps, robot.plc.right_mps) == (0.0, 0.0)  # motion never carries over
    frames = robot.rt.hub.clients[robot.eve.id].take_batch()
    assert any("bob took over control from ada" in f for f in frames if isinstance(f, str))
    lease = [json.loads(f) for f in frames if isinstance(f, str) and '"LeaseState"' in f]
    assert lease[-1]["holder_user"] == "bob"


def test_release_and_hiding_the_tab_stop_the_tracks(robot: Robot) -> None:
    robot.driving(robot.ada)
    assert robot.send(robot.ada, p.Visibility(False)) is None
    assert robot.plc.left_mps == 0.0
    assert robot.rt.lease.holds(robot.ada.id)  # hidden, not released
    robot.driving(robot.ada)
    assert robot.send(robot.ada, p.ReleaseLease()) is None
    assert robot.rt.lease.holder is None and robot.plc.left_mps == 0.0
    assert robot.send(robot.bob, p.ReleaseLease()) is None  # not the holder: nothing happens


def test_anyone_may_estop_only_operators_reset_it(robot: Robot) -> None:
    robot.driving(robot.ada)
    assert robot.send(robot.eve, p.EStop("viewer saw a person")) is None
    assert robot.rt.safety.state.estop
    assert robot.plc.left_mps == 0.0
    assert robot.drive(robot.ada) == "e-stop latched"
    assert robot.send(robot.ada, p.Arms(preset="flat")) == "e-stop latched"
    assert robot.send(robot.eve, p.EStopReset()) is not None
    assert robot.rt.safety.state.estop
    assert robot.send(robot.ada, p.EStopReset()) is None
    assert not robot.rt.safety.state.estop


def test_arms_presets_targets_and_jogs_reach_the_plc(robot: Robot) -> None:
    assert robot.send(robot.ada, p.Arms(preset="stairs_up")) == "take the control lease first"
    robot.holding(robot.ada)
    robot.now_ns += REARMED_NS
    assert robot.send(robot.ada, p.Arms(preset="stairs_up")) is None
    cmds = robot.plc.commands
    assert (cmds.front_arm_target_rad, cmds.rear_arm_target_rad) == ARM_PRESETS["stairs_up"]
    assert robot.send(robot.ada, p.Arms(front_target_rad=0.1, rear_target_rad=None)) is None
    cmds = robot.plc.commands
    assert (cmds.front_arm_target_rad, cmds.rear_arm_target_rad) == (0.1, None)  # None: no target
    assert robot.send(robot.ada, p.Arms(front_jog=1)) is None
    assert (robot.plc.commands.front_arm_jog, robot.plc.commands.front_arm_target_rad) == (1, None)
    assert robot.send(robot.ada, p.Arms()) is None  # the button let go: the arms hold
    assert robot.plc.commands.front_arm_jog == 0
    assert "outside the arm limits" in (robot.send(robot.ada, p.Arms(front_target_rad=3.0)) or "")


def test_camera_switch_reaches_the_plc_and_the_telemetry(robot: Robot) -> None:
    robot.send(robot.ada, p.TakeLease())
    assert robot.send(robot.ada, p.Camera(3)) is None
    assert robot.plc.camera == 3
    assert robot.rt.telemetry_message().camera == 3


def test_holder_commands_without_a_plc_are_refused(robot: Robot) -> None:
    robot.rt.attach_plc(None)
    robot.send(robot.ada, p.TakeLease())
    assert robot.send(robot.ada, p.Camera(2)) == "the PLC is not connected"
    assert robot.send(robot.ada, p.StairMode(True)) is None  # stair mode is the supervisor's
    assert robot.rt.safety.state.stair_mode


def test_save_map_needs_a_configured_saver(robot: Robot) -> None:
    assert robot.send(robot.ada, p.SaveMap()) == "map saving is not configured"
    saved: list[int] = []
    robot.rt.on_save_map = lambda: saved.append(1)
    assert robot.send(robot.bob, p.SaveMap()) is None  # any operator, no lease needed
    assert saved == [1]


def test_recording_without_a_folder_is_refused_with_a_reason(robot: Robot) -> None:
    assert robot.send(robot.ada, p.Recording("start")) == "recording is not configured"
    assert not robot.rt.recording.active


def test_resume_hands_the_client_only_the_missed_tiles(robot: Robot) -> None:
    ch = robot.eve
    ch.take_batch()
    version = robot.rt.hub.stream.version
    robot.rt.hub.map_changed([(0, 0)])
    assert robot.send(ch, p.Resume(version)) is None
    (frame,) = [f for f in ch.take_batch() if not isinstance(f, str)]
    tiles = pb.decode(frame)
    assert isinstance(tiles, pb.MapTiles)  # the missed tile, not a whole snapshot
    assert [(t.tile_col, t.tile_row) for t in tiles.tiles] == [(0, 0)]
