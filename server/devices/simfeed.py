"""An in-process simulated robot that feeds the runtime typed samples (no emulators, no ptys).

``serve --sim`` uses ``sim.embedded.EmbeddedSim`` (the real drivers reading the emulators
over ptys) when it is available; this feed is the fallback, and what the benchmarks use to
time the server alone (scan integrated -> websocket delta) without pty noise.

It steps ``sim.simulation.Simulation`` on the event loop at real time and calls the
runtime's listener methods at the devices' rates: laser 10 Hz (steps 44..725, cluster 3),
compass 12 Hz, PLC telemetry 20 Hz, with the drivers' own message types (``CompassMsg``,
``PlcTelemetry``). The PLC side (:class:`SimPlc`) implements the PLC's
own watchdog: if the heartbeat stops advancing for ``plc_watchdog_s`` the tracks go to zero.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.compass.types import CompassMsg
from drivers.plc.infrared import AdcConfig
from drivers.plc.messages import PlcTelemetry
from drivers.state import DeviceState, LinkState
from server.control.runtime import RobotRuntime
from sim.links import direct_links
from sim.simulation import SimConfig, Simulation


@dataclass(slots=True)
class SimPlc:
    """The PLC as the runtime sees it, applying commands to the simulation."""

    sim: Simulation
    clock: Callable[[], int]
    watchdog_s: float = 0.5
    left_mps: float = 0.0
    right_mps: float = 0.0
    enabled: bool = True
    heartbeat: bool = False
    camera: int = 1
    arm_targets: list[float] = field(default_factory=lambda: [0.0, 0.0])
    _last_beat_ns: int = 0
    writes: int = 0
    #: (stamp_ns, left_mps, right_mps) of every track write, newest last (bounded).
    history: deque[tuple[int, float, float]] = field(default_factory=lambda: deque(maxlen=4096))

    def set_tracks(self, left_mps: float, right_mps: float) -> None:
        self.left_mps, self.right_mps = left_mps, right_mps
        self.writes += 1
        self.history.append((self.clock(), left_mps, right_mps))
        self._command()

    def set_heartbeat(self, running: bool) -> None:
        self.heartbeat = running
        if running:
            self._last_beat_ns = self.clock()

    def set_enabled(self, enabled: bool) -> None:
        self.enabled = enabled

    def set_arms(
        self,
        front_target_rad: float | None,
        rear_target_rad: float | None,
        front_jog: int = 0,
        rear_jog: int = 0,
    ) -> None:
        jog = math.radians(5.0)
        if front_target_rad is not None:
            self.arm_targets[0] = front_target_rad
        if rear_target_rad is not None:
            self.arm_targets[1] = rear_target_rad
        self.arm_targets[0] += front_jog * jog
        self.arm_targets[1] += rear_jog * jog
        self.sim.command_arms(self.arm_targets[0], self.arm_targets[1])

    def set_camera(self, n: int) -> None:
        self.camera = n

    def _command(self) -> None:
        alive = self.enabled and (self.clock() - self._last_beat_ns) <= self.watchdog_s * 1e9
        if alive:
            self.sim.command_tracks(self.left_mps, self.right_mps)
        else:
            self.sim.command_tracks(0.0, 0.0)


class InProcessSim:
    """Runs a simulated robot feeding ``runtime``. ``await start()``, ``await stop()``.

    Fault hooks (as ``EmbeddedSim.faults``): :meth:`drop_laser`, :meth:`restore_laser`,
    :meth:`stall_plc`, :meth:`resume_plc`.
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
        self._plc_up = True
        self._task: asyncio.Task[None] | None = None
        self._prev_counts: tuple[int, int] | None = None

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

    def stall_plc(self) -> None:
        self._plc_up = False
        self.sim.command_tracks(0.0, 0.0)  # the PLC's own watchdog: no bus, no motion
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
                self.plc._command()
            self.sim.advance_to(rel)
            if rel >= next_plc:
                next_plc = rel + plc_ns
                if self._plc_up:
                    self.runtime.on_telemetry(self._telemetry(now))
            if rel >= next_compass:
                next_compass = rel + compass_ns
                yaw, pitch, roll = self.sim.compass_reading()
                self.runtime.on_compass(CompassMsg(now, yaw, pitch, roll))
            if rel >= next_laser:
                next_laser = rel + self._laser_period_ns
                scan = self.links.scan(now)
                if scan is not None and self._laser_up:
                    self.runtime.on_scan(scan)
            wake = min(next_laser, next_compass, next_plc, rel + 10_000_000)
            await asyncio.sleep(max(0.0, (wake - (self.clock() - t0_ns)) / 1e9))

    def _telemetry(self, now: int) -> PlcTelemetry:
        enc = self.links.encoders(now)
        volts = self.sim.infrared_volts()
        counts = tuple(self._adc.volts_to_counts(v) for v in volts)
        front, rear = self.sim.arm_angles_rad()
        robot = self.sim.robot
        return PlcTelemetry(
            now,
            enc.left_count,
            enc.right_count,
            robot.left_speed_mps,
            robot.right_speed_mps,
            front,
            rear,
            counts,
            self.plc.camera,
            status=0,
            faults=0,
        )
