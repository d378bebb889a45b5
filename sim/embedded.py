"""The simulated robot behind real byte-level emulators on pseudo-terminals.

``EmbeddedSim`` is what ``amr-console serve --sim`` runs: the simulation steps at a fixed
rate on the asyncio loop, and three emulators speak the devices' protocols from it, each on
its own pty, so the real drivers open them like hardware:

* laser: ``drivers.laser.emulator.LaserEmulator`` (SCIP 2.0) fed by the simulated raycast;
* compass: ``drivers.compass.emulator.CompassEmulator`` (``compass_format``, 12 Hz) fed by
  the simulated compass (yaw with noise and disturbance, terrain pitch/roll);
* PLC: ``drivers.plc.emulator.PlcEmulator`` (Modbus RTU, the PLC watchdog and e-stop) whose
  model (``sim.plc_model.SimPlcModel``) passes the track and arm commands to the robot.

Usage::

    async with EmbeddedSim(SimConfig(seed=1)) as sim:
        laser = LaserDriver(sim.laser_url, ...)
        compass = CompassDriver(sim.compass_url, sim.compass_format, ...)
        plc = PlcDriver(sim.plc_url, sim.register_map, ...)
        sim.true_pose()            # ground truth T_world_robot (world frame)
        sim.true_pose_in_map()     # ground truth in the mapper's frame (start = origin)
        sim.map_scores(grid)       # (precision, recall) of a built map against the walls
        sim.faults.drop_laser()    # the laser "unplugged" ...
        sim.faults.restore_laser() # ... and back

Fault hooks (``sim.faults``; each is idempotent and safe to call at any time while running):

* ``drop_laser()`` / ``restore_laser()``, ``drop_compass()`` / ``restore_compass()``: close
  the device's pty, as on unplug or power loss; the driver's reads fail with
  ``DeviceDisconnected``. ``laser_url``/``compass_url`` are symlinks in a private folder that
  ``restore_*`` re-points at the new pty, so a reconnecting driver finds the device again at
  the same path; the device comes back in its power-up state.
* ``drop_camera()`` / ``restore_camera()``: unplug and replug the capture device(s)
  (``sim.camera_device.CameraDevice``; present when ``cameras`` is given).
* ``stall_plc()`` / ``resume_plc()``: the PLC stops answering (requests are lost: the
  driver sees Modbus timeouts); the PLC program keeps running, so its watchdog stops the
  tracks when the PC's heartbeat stops arriving.

``faults.active()`` names the faults in force. Leaving the ``async with`` stops everything
and removes the links.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

from mapping.types import Pose2D
from sim.scoring import GridLike, SeenWalls, map_scores
from sim.simulation import SimConfig, Simulation
from sim.sources import COMPASS_RATE_HZ, AttitudeFromSim, ScanFromSim


class SimFaults:
    """Fault injection into a running ``EmbeddedSim`` (see the module docstring)."""

    def __init__(self, laser_host: Any, compass_host: Any, plc: Any, cameras: tuple[Any, ...] = ()) -> None:
        self._laser = laser_host
        self._compass = compass_host
        self._plc = plc
        self._cameras = cameras
        self.plc_stalled = False

    def drop_camera(self) -> None:
        for cam in self._cameras:
            cam.drop()

    def restore_camera(self) -> None:
        for cam in self._cameras:
            cam.restore()

    def drop_laser(self) -> None:
        self._laser.drop()

    def restore_laser(self) -> None:
        self._laser.restore()

    def drop_compass(self) -> None:
        self._compass.drop()

    def restore_compass(self) -> None:
        self._compass.restore()

    def stall_plc(self) -> None:
        self._plc.stall()
        self.plc_stalled = True

    def resume_plc(self) -> None:
        self._plc.resume()
        self.plc_stalled = False

    @property
    def plc_emulator(self) -> Any:
        """The running ``drivers.plc.emulator.PlcEmulator`` (its registers, ``commands()``)."""
        return self._plc

    def active(self) -> list[str]:
        """Names of the faults in force: ``laser_dropped``, ``compass_dropped``, ``plc_stalled``."""
        out = []
        if not self._laser.connected:
            out.append("laser_dropped")
        if not self._compass.connected:
            out.append("compass_dropped")
        if any(not cam.connected for cam in self._cameras):
            out.append("camera_dropped")
        if self.plc_stalled:
            out.append("plc_stalled")
        return out


class EmbeddedSim:
    """The simulated robot on ptys (async context manager).

    Args:
        config: the simulated robot and world.
        clock: monotonic ns clock shared with the drivers (the sim runs at its real time).
        compass_format: one of ``drivers.compass.types.COMPASS_FORMATS``.
        register_map: the PLC register map (``drivers.plc.registers.PlcRegisterMap``);
            default map when None.
        cameras: the capture devices to emulate (``sim.camera_device``): ``switched`` (one,
            showing the camera PLC1's video switch selects), ``per_camera`` (three, one per
            mount) or None (no video).
        camera_fps: their frame rate.

    Attributes (valid inside the ``async with``): ``laser_url``, ``compass_url``,
    ``compass_format``, ``plc_url``, ``register_map``, ``simulation``, ``faults``,
    ``cameras`` (the ``CameraDevice`` s: their ``url`` and ``options`` open them with PyAV).
    """

    def __init__(
        self,
        config: SimConfig | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        *,
        compass_format: str = "hmr3000",
        register_map: Any = None,
        cameras: str | None = None,
        camera_fps: float = 15.0,
    ) -> None:
        from drivers.compass.types import COMPASS_FORMATS
        from drivers.plc.registers import PlcRegisterMap

        if compass_format not in COMPASS_FORMATS:
            raise ValueError(
                f"unknown compass format {compass_format!r}; choose one of {', '.join(COMPASS_FORMATS)}"
            )
        self.config = config if config is not None else SimConfig()
        self.clock = clock
        self.compass_format = compass_format
        self.register_map = register_map if register_map is not None else PlcRegisterMap()
        if cameras not in (None, "switched", "per_camera"):
            raise ValueError(f"cameras must be 'switched', 'per_camera' or None, got {cameras!r}")
        self.camera_wiring = cameras
        self.camera_fps = camera_fps
        self.cameras: tuple[Any, ...] = ()
        self.simulation = Simulation(self.config, start_ns=clock())
        self.start_pose = self.simulation.true_pose()
        #: True laser hits of every scan the emulator took (for ``map_scores``).
        self.seen_walls = SeenWalls()
        self.laser_url = ""
        self.compass_url = ""
        self.plc_url = ""
        self._stack: contextlib.AsyncExitStack | None = None
        self._task: asyncio.Task[None] | None = None
        self._dir: Path | None = None
        self._faults: SimFaults | None = None

    @property
    def faults(self) -> SimFaults:
        if self._faults is None:
            raise RuntimeError("EmbeddedSim is not running (use `async with`)")
        return self._faults

    def true_pose(self) -> Pose2D:
        """The robot's true pose T_world_robot in the world frame."""
        return self.simulation.true_pose()

    def true_pose_in_map(self) -> Pose2D:
        """The true pose in the mapper's frame (the robot's start pose is the map origin)."""
        return self.simulation.true_pose().relative_to(self.start_pose)

    def map_scores(self, grid: GridLike, map_from_world: Pose2D | None = None) -> tuple[float, float]:
        """(precision, recall) of ``grid`` against the walls (``sim.scoring``), recall over
        the walls the laser has truly hit so far. ``map_from_world`` defaults to the start
        pose's inverse: a mapper that starts at the origin of its map."""
        t = map_from_world if map_from_world is not None else self.start_pose.inverse()
        return map_scores(grid, self.simulation.world, self.seen_walls.points(), t)

    async def __aenter__(self) -> EmbeddedSim:
        from drivers.compass.emulator import CompassEmulator
        from drivers.io.emulator_host import PtyHost
        from drivers.laser.emulator import LaserEmulator
        from drivers.plc.emulator import PlcEmulator
        from sim.plc_model import SimPlcModel

        sim, clock = self.simulation, self.clock
        self._dir = Path(tempfile.mkdtemp(prefix="amr-sim-"))
        stack = contextlib.AsyncExitStack()
        try:
            stack.callback(shutil.rmtree, self._dir, True)
            source = ScanFromSim(sim, on_scan=lambda: self.seen_walls.add(sim))
            laser_host = PtyHost(LaserEmulator(source, clock=clock), clock, link=self._dir / "laser")
            compass = CompassEmulator(AttitudeFromSim(sim), self.compass_format, COMPASS_RATE_HZ, clock)  # type: ignore[arg-type]
            compass_host = PtyHost(compass, clock, link=self._dir / "compass")
            await stack.enter_async_context(laser_host)
            await stack.enter_async_context(compass_host)
            model = SimPlcModel(sim, self.register_map.adc, self.register_map.ir_count, clock)
            plc = PlcEmulator(self.register_map, model=model, clock=clock)
            self.plc_url = await plc.start(pty=True)
            stack.push_async_callback(plc.close)
            self.cameras = await self._start_cameras(stack)
            self._task = asyncio.create_task(self._physics(), name="sim physics")
            stack.push_async_callback(self._stop_physics)
        except BaseException:
            await stack.aclose()
            raise
        self.laser_url = laser_host.path
        self.compass_url = compass_host.path
        self._faults = SimFaults(laser_host, compass_host, plc, self.cameras)
        self._stack = stack
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        stack, self._stack = self._stack, None
        self._faults = None
        if stack is not None:
            await stack.aclose()

    async def _start_cameras(self, stack: contextlib.AsyncExitStack) -> tuple[Any, ...]:
        from sim.camera_device import CameraDevice

        sim = self.simulation
        if self.camera_wiring == "switched":
            devices = [CameraDevice(sim, lambda: sim.video_switch, self.camera_fps)]
        elif self.camera_wiring == "per_camera":
            devices = [CameraDevice(sim, functools.partial(int, n), self.camera_fps) for n in (1, 2, 3)]
        else:
            devices = []
        for dev in devices:
            await stack.enter_async_context(dev)
        return tuple(devices)

    async def _physics(self) -> None:
        sim = self.simulation
        period_s = sim.dt_ns * 1e-9
        while True:
            await asyncio.sleep(period_s)
            sim.advance_to(self.clock())

    async def _stop_physics(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
