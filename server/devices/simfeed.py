"""An in-process simulated robot that feeds the runtime typed samples (no emulators, no ptys).

``serve --sim`` uses ``sim.embedded.EmbeddedSim`` (the real drivers reading the emulators
over ptys) when it is available; this feed is the fallback, and what the benchmarks use to
time the server alone (scan integrated -> websocket delta) without pty noise.

It steps ``sim.simulation.Simulation`` on the event loop at real time and calls the
runtime's listener methods at the devices' rates: laser 10 Hz (steps 44..725, cluster 3),
compass 12 Hz, PLC telemetry 20 Hz. The PLC side (:class:`SimPlc`) is the same PLC as the
bus emulator's, without the bus: the PLC program's safety logic
(:class:`drivers.plc.safety_logic.PlcSafetyLogic`: heartbeat watchdog, e-stop latch, enable)
gates the commands, and the machine behind it is :class:`sim.plc_model.SimPlcModel`
(arm jogs move toward the limit while they last; telemetry is ``PlcTelemetry``).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace

from drivers.compass.types import CompassMsg
from drivers.plc.command_setters import PlcCommandSetters
from drivers.plc.infrared import AdcConfig
from drivers.plc.messages import PlcCommands, PlcStatus, PlcTelemetry
from drivers.plc.registers import PlcRegisterMap
from drivers.plc.safety_logic import PlcSafetyLogic
from drivers.state import DeviceState, LinkState
from server.control.runtime import RobotRuntime
from sim.links import direct_links
from sim.plc_model import SimPlcModel
from sim.simulation import SimConfig, Simulation


class SimPlc(PlcCommandSetters):
    """The PLC as the runtime sees it (``PlcOutput``), commanding the simulated robot.

    The heartbeat counter advances once per :meth:`step` while running, as the PLC driver
    advances it once per poll.

    Args:
        sim: the simulated robot.
        clock: the PLC's clock.
        register_map: its watchdog timeout, infrared ring and A/D converter.
    """

    def __init__(
        self, sim: Simulation, clock: Callable[[], int], register_map: PlcRegisterMap | None = None
    ) -> None:
        rmap = register_map if register_map is not None else PlcRegisterMap()
        self.clock = clock
        self.model = SimPlcModel(sim, rmap.adc, rmap.ir_count, clock)
        self.logic = PlcSafetyLogic(rmap.watchdog_timeout_ms, clock)
        self.commands = PlcCommands()
        self._heartbeat_running = False
        self.writes = 0
        #: (stamp_ns, left_mps, right_mps) of every track write, newest last (bounded).
        self.history: deque[tuple[int, float, float]] = deque(maxlen=4096)

    @property
    def left_mps(self) -> float:
        """The left track setpoint the PLC holds."""
        return self.commands.left_speed_mps

    @property
    def right_mps(self) -> float:
        """The right track setpoint the PLC holds."""
        return self.commands.right_speed_mps

    @property
    def camera(self) -> int:
        """The selected camera."""
        return self.commands.camera

    def _commands_now(self) -> PlcCommands:
        return self.commands

    def _set(self, cmds: PlcCommands) -> None:
        cmds.check()
        self.commands = cmds
        self.model.apply(self.logic.gate(cmds))

    def set_tracks(self, left_mps: float, right_mps: float) -> None:
        self.writes += 1
        self.history.append((self.clock(), left_mps, right_mps))
        self._set(replace(self.commands, left_speed_mps=left_mps, right_speed_mps=right_mps))

    def set_heartbeat(self, running: bool) -> None:
        self._heartbeat_running = running

    def step(self) -> None:
        """One PLC scan: advance the heartbeat if running, gate and apply the commands."""
        if self._heartbeat_running:
            self.commands = replace(self.commands, heartbeat=(self.commands.heartbeat + 1) & 0xFFFF)
        self.model.apply(self.logic.gate(self.commands))

    def stop_all(self) -> None:
        """What a PLC without a bus does: its watchdog stops tracks and arms."""
        self.logic.watchdog_tripped = True
        self.model.apply(self.logic.gate(self.commands))

    def telemetry(self) -> PlcTelemetry:
        """The robot's state as the PLCs report it now (with the watchdog and e-stop bits)."""
        t = self.model.telemetry()
        status = PlcStatus(t.status)
        if self.logic.watchdog_tripped:
            status |= PlcStatus.WATCHDOG_TRIPPED
        if self.logic.estop_latched:
            status |= PlcStatus.ESTOP
        return replace(t, status=int(status))


class InProcessSim:
    """Runs a simulated robot feeding ``runtime``. ``await start()``, ``await stop()``.

    Fault hooks (as ``EmbeddedSim.faults``): :meth:`drop_laser`, :meth:`restore_laser`,
    :meth:`drop_compass`, :meth:`restore_compass`, :meth:`stall_plc`, :meth:`resume_plc`.
    """

    def __init__(
        self,
        runtime: RobotRuntime,
        config: SimConfig | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        laser_hz: float = 10.0,
    ) -> None:
        self.runtime = runtime
        self.sim = Simulation(config or SimConfig())
        self.links = direct_links(self.sim)
        self.clock = clock
        self.plc = SimPlc(self.sim, clock)
        self._adc = AdcConfig()
        self._laser_period_ns = int(1e9 / laser_hz)
        self._laser_up = True
        self._compass_up = True
        self._plc_up = True
        self._task: asyncio.Task[None] | None = None

    def true_pose(self) -> tuple[float, float, float]:
        p = self.sim.true_pose()
        return (p.x_m, p.y_m, p.theta_rad)

    async def start(self) -> None:
        self.runtime.attach_plc(self.plc)
        for name in ("laser", "compass", "plc"):
            self._state(name, LinkState.CONNECTED, None)
        self._task = asyncio.create_task(self._run(), name="sim")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        self.runtime.attach_plc(None)

    def _state(self, name: str, link: LinkState, error: str | None) -> None:
        rate = {"laser": 10.0, "compass": 12.0, "plc": 20.0}[name] if link == LinkState.CONNECTED else 0.0
        self.runtime.on_state(DeviceState(name, link, error, rate, 0, 0, 0, self.clock()))

    # -- faults
    def drop_laser(self) -> None:
        self._laser_up = False
        self._state("laser", LinkState.FAULTED, "simulated laser unplugged")

    def restore_laser(self) -> None:
        self._laser_up = True
        self._state("laser", LinkState.CONNECTED, None)

    def drop_compass(self) -> None:
        self._compass_up = False
        self._state("compass", LinkState.FAULTED, "simulated compass unplugged")

    def restore_compass(self) -> None:
        self._compass_up = True
        self._state("compass", LinkState.CONNECTED, None)

    def stall_plc(self) -> None:
        self._plc_up = False
        self.plc.stop_all()  # the PLC's own watchdog: no bus, no motion
        self._state("plc", LinkState.FAULTED, "simulated PLC not answering")

    def resume_plc(self) -> None:
        self._plc_up = True
        self._state("plc", LinkState.CONNECTED, None)

    async def _run(self) -> None:
        t0_ns = self.clock()
        self.sim.now_ns = 0
        next_laser = next_compass = next_plc = 0
        compass_ns, plc_ns = int(1e9 / 12.0), int(1e9 / 20.0)
        while True:
            now = self.clock()
            rel = now - t0_ns
            if self._plc_up:
                self.plc.step()
            else:
                self.plc.stop_all()
            self.sim.advance_to(rel)
            if rel >= next_plc:
                next_plc = rel + plc_ns
                if self._plc_up:
                    self.runtime.on_telemetry(self.plc.telemetry())
            if rel >= next_compass:
                next_compass = rel + compass_ns
                if self._compass_up:
                    yaw, pitch, roll = self.sim.compass_reading()
                    self.runtime.on_compass(CompassMsg(now, yaw, pitch, roll))
            if rel >= next_laser:
                next_laser = rel + self._laser_period_ns
                scan = self.links.scan(now)
                if scan is not None and self._laser_up:
                    self.runtime.on_scan(scan)
            wake = min(next_laser, next_compass, next_plc, rel + 10_000_000)
            await asyncio.sleep(max(0.0, (wake - (self.clock() - t0_ns)) / 1e9))
