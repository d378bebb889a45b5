"""Which devices feed the runtime: the simulated robot or the hardware links.

``start_devices(settings, runtime, stack)`` starts them inside ``stack`` (an
``AsyncExitStack`` owned by the app's lifespan) so they stop in reverse order at shutdown.

* Sim mode (``--sim`` or no device URL), ``sim.feed = "pty"`` (default):
  ``sim.embedded.EmbeddedSim`` runs the emulators on ptys and the real drivers below open
  them exactly as they would open hardware.
* ``sim.feed = "direct"``: ``server.devices.simfeed.InProcessSim`` hands typed samples straight to
  the runtime (no bytes); used to benchmark the server alone.
* Hardware: each configured URL gets its driver (laser, compass, PLC); a device without a
  URL is reported ``stopped`` with the reason.

Either way ``runtime.sim`` is a :class:`SimHandle` in sim mode (fault hooks, ground truth,
and the track setpoints as the PLC registers hold them), else None.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.plc.messages import PlcCommands
from drivers.state import DeviceState, LinkState
from mapping.types import Pose2D
from server.control.ports import SimFaults
from server.control.runtime import RobotRuntime

if TYPE_CHECKING:
    from drivers.plc.emulator import PlcEmulator
    from sim.simulation import Simulation
from server.settings import Settings
from server.video.source import DeviceSpec

#: How often the sim handle samples the PLC emulator's command registers (s).
REGISTER_SAMPLE_S = 0.005


class SimHandle:
    """The simulated robot as tests and the console's fault tools see it
    (``server.control.runtime.SimulatedRobot``).

    ``track_history`` holds ``(stamp_ns, left_mps, right_mps)`` as found in the PLC's command
    registers (sampled every ``REGISTER_SAMPLE_S`` for the pty feed; every write for the
    direct feed), newest last.
    """

    def __init__(
        self,
        faults: SimFaults,
        true_pose: Callable[[], Pose2D],
        simulation: Simulation,
        track_history: deque[tuple[int, float, float]],
        plc_state: Callable[[], PlcCommands],
        plc_emulator: PlcEmulator | None = None,
    ) -> None:
        self.faults = faults
        self._true_pose = true_pose
        self.simulation = simulation
        self.plc_emulator = plc_emulator
        self.track_history = track_history
        self._plc_state = plc_state

    def true_pose(self) -> Pose2D:
        return self._true_pose()

    def plc_commands(self) -> PlcCommands:
        """The latest PLC commands as the PLC holds them."""
        return self._plc_state()

    def drop_laser(self) -> None:
        self.faults.drop_laser()

    def restore_laser(self) -> None:
        self.faults.restore_laser()

    def drop_compass(self) -> None:
        self.faults.drop_compass()

    def restore_compass(self) -> None:
        self.faults.restore_compass()

    def stall_plc(self) -> None:
        self.faults.stall_plc()

    def resume_plc(self) -> None:
        self.faults.resume_plc()


def _absent(runtime: RobotRuntime, name: str) -> None:
    runtime.on_state(DeviceState(name, LinkState.STOPPED, f"no {name} URL configured", 0.0, 0, 0, 0, 0))


async def start_devices(settings: Settings, runtime: RobotRuntime, stack: contextlib.AsyncExitStack) -> None:
    """Start the devices for ``settings`` feeding ``runtime`` (see the module docstring)."""
    from drivers.plc.registers import PlcRegisterMap
    from server.devices.plc_map import register_map_from_dict

    clock = runtime.clock
    devices = settings.devices
    rmap: PlcRegisterMap = (
        register_map_from_dict(devices.plc.registers) if devices.plc.registers else PlcRegisterMap()
    )
    runtime.set_adc(rmap.adc)
    laser_url, compass_url, plc_url = devices.laser.url, devices.compass.url, devices.plc.url
    compass_format = devices.compass.format
    if settings.use_sim:
        from sim.simulation import SimConfig

        world = Path(settings.sim.world) if settings.sim.world else None
        config = SimConfig(seed=settings.sim.seed, world_path=world)
        if settings.sim.feed == "direct":
            await _start_direct(runtime, config, stack)
            return
        from sim.embedded import EmbeddedSim

        video = settings.devices.video
        sim = await stack.enter_async_context(
            EmbeddedSim(
                config,
                clock,
                compass_format=compass_format,
                register_map=rmap,
                cameras=video.wiring if video.enabled else None,
                camera_fps=video.fps,
            )
        )
        laser_url, compass_url, plc_url = sim.laser_url, sim.compass_url, sim.plc_url
        history: deque[tuple[int, float, float]] = deque(maxlen=8192)
        emulator = sim.faults.plc_emulator  # its registers are the ground truth
        task = asyncio.create_task(_sample_registers(emulator, history, clock), name="plc registers")
        stack.push_async_callback(_cancel, task)
        runtime.sim = SimHandle(
            sim.faults, sim.true_pose, sim.simulation, history, emulator.commands, emulator
        )
        specs = [DeviceSpec(cam.url, "rawvideo", cam.options) for cam in sim.cameras]
    else:
        v = devices.video
        specs = [
            DeviceSpec(url, v.format or None, {k: str(x) for k, x in v.options.items()}) for url in v.urls
        ]
    await _start_drivers(settings, runtime, stack, rmap, laser_url, compass_url, compass_format, plc_url)
    await start_video(settings, runtime, stack, specs)


async def start_video(
    settings: Settings, runtime: RobotRuntime, stack: contextlib.AsyncExitStack, specs: list[DeviceSpec]
) -> None:
    """Start the video service on ``specs`` (``server.video.service``), or report it absent."""
    video = settings.devices.video
    if not video.enabled or not specs:
        runtime.on_state(
            DeviceState(
                "video",
                LinkState.STOPPED,
                "video disabled" if not video.enabled else "no video URL configured",
                0.0,
                0,
                0,
                0,
                0,
            )
        )
        return
    from server.video.service import VideoService

    service = VideoService(
        video, specs, runtime.hub, runtime.on_state, lambda: runtime.recorder, runtime.clock
    )
    await service.start()
    stack.push_async_callback(service.stop)
    runtime.video = service
    stack.callback(setattr, runtime, "video", None)


async def _start_drivers(
    settings: Settings,
    runtime: RobotRuntime,
    stack: contextlib.AsyncExitStack,
    rmap: Any,
    laser_url: str | None,
    compass_url: str | None,
    compass_format: str,
    plc_url: str | None,
) -> None:
    from drivers.compass.driver import CompassDriver, CompassListener
    from drivers.laser.driver import LaserDriver
    from drivers.plc.driver import PlcDriver, PlcListener

    class _Plc(PlcListener):  # the drivers' listener base classes carry no-op defaults
        def on_telemetry(self, telemetry: Any) -> None:
            runtime.on_telemetry(telemetry)

        def on_state(self, state: DeviceState) -> None:
            runtime.on_state(state)

    class _Compass(CompassListener):
        def on_compass(self, msg: Any) -> None:
            runtime.on_compass(msg)

        def on_state(self, state: DeviceState) -> None:
            runtime.on_state(state)

    clock = runtime.clock
    d = settings.devices
    if plc_url:
        plc = PlcDriver(plc_url, rmap, _Plc(), d.plc.poll_hz, clock, timeout_s=d.plc.timeout_s)
        # On the control thread's loop: its Modbus client, polls and writes never wait for
        # the main loop (its telemetry and state callbacks arrive on the control thread).
        await runtime.control.enter_context(stack, plc)
        runtime.attach_plc(plc)
        stack.callback(runtime.attach_plc, None)
    else:
        _absent(runtime, "plc")
    if laser_url:
        mode = d.laser.mode
        laser = LaserDriver(
            laser_url, runtime, mode, d.laser.first_step, d.laser.last_step, d.laser.cluster, clock
        )
        await stack.enter_async_context(laser)
    else:
        _absent(runtime, "laser")
    if compass_url:
        compass = CompassDriver(compass_url, compass_format, _Compass(), clock)  # type: ignore[arg-type]
        await stack.enter_async_context(compass)
    else:
        _absent(runtime, "compass")


async def _start_direct(runtime: RobotRuntime, config: Any, stack: contextlib.AsyncExitStack) -> None:
    from server.devices.simfeed import InProcessSim

    feed = InProcessSim(runtime, config, runtime.clock)
    await feed.start()
    stack.push_async_callback(feed.stop)
    runtime.sim = SimHandle(feed, feed.sim.true_pose, feed.sim, feed.plc.history, lambda: feed.plc.commands)


async def _sample_registers(
    emulator: Any, history: deque[tuple[int, float, float]], clock: Callable[[], int]
) -> None:
    while True:
        await asyncio.sleep(REGISTER_SAMPLE_S)
        try:
            cmds = await emulator.read_holding_commands()
        except ValueError:  # a junk register value: the emulator keeps its previous commands
            continue
        if not history or history[-1][1:] != (cmds.left_speed_mps, cmds.right_speed_mps):
            history.append((clock(), cmds.left_speed_mps, cmds.right_speed_mps))


async def _cancel(task: asyncio.Task[None]) -> None:
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
