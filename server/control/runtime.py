"""The robot runtime: sensor data -> pose -> mapper -> hub, and commands -> safety -> PLC.

:class:`RobotRuntime` is the drivers' listener (``on_scan``, ``on_compass``,
``on_telemetry``, ``on_state``) and the lease's listener. Two threads:

* the **control thread** (``server.control.control_loop.ControlLoop``, ``.control``) owns
  the safety supervisor and the PLC output (``server.control.control_core.ControlCore``):
  the 50 Hz tick, commands, the guards' sensor inputs, the PLC driver itself. Nothing on
  the main loop can delay it;
* the **main loop** (uvicorn's) runs everything else: the mapper, the hub, the lease, the
  websocket handlers, the publishing loops.

A callback splits its work: the guards' part goes to the control thread
(``control.submit``), the rest to the main loop (``control.to_main``); each is inline when
it already runs on that thread. Websocket commands go through :meth:`handle` and
``server.control.commands``, which hand drive, arms, e-stop, reset and lease changes to the
control thread and answer refusals later through ``reply``.

Timing: the control thread ticks the supervisor at ``control_hz`` (50 Hz) and writes the
result to the PLC; an accepted command is ticked and written at once (the PLC driver sends
it immediately when it can, so command -> register does not wait for a poll). State topics
are published at fixed rates (pose 20 Hz, telemetry 10 Hz, health 1 Hz and on change),
``SafetyState`` by the control thread on change, the map and scan as each scan is integrated.

Which devices feed it (real hardware or the simulator's emulators) is decided in
``server.devices.wiring``; the runtime never knows.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from drivers.compass.types import CompassMsg
from drivers.laser.messages import LaserScanMsg
from drivers.plc.infrared import AdcConfig
from drivers.plc.messages import PlcStatus, PlcTelemetry
from drivers.state import DeviceState, LinkState
from mapping.frames import beams_to_laser_points, laser_to_robot, robot_to_world
from mapping.mapper import Mapper, MapUpdate
from mapping.preprocess import preprocess_urg
from mapping.types import Beams, CompassSample, EncoderSample, Pose2D
from server.control.commands import handle_command
from server.control.control_core import ControlCore
from server.control.control_loop import ControlLoop, Reply
from server.control.lease import ControlLease
from server.control.localization import Localizer
from server.control.ports import (
    FoxgloveSink,
    PlcOutput,
    RecorderFactory,
    RecorderSink,
    SimulatedRobot,
    VideoSelect,
    View3D,
)
from server.control.pose_worker import PoseWorker
from server.control.recompose import Recomposer
from server.control.runtime_sinks import RuntimeSinks
from server.control.safety import SafetyConfig, SafetyEvent, SafetyState, SafetySupervisor
from server.control.telemetry import (
    LatestTelemetry,
    fault_names,
    infrared_ring,
    safety_fault_names,
    telemetry_message,
)
from server.settings import InfraredSettings
from server.stream import protocol as p
from server.stream import protocol_binary as pb
from server.stream.hub import ClientChannel, Hub

if TYPE_CHECKING:
    from server.control.autonomy import AutonomyService

log = logging.getLogger("amr.runtime")


def _guarded(method: Callable[..., None]) -> Callable[..., None]:
    """Driver callbacks must never raise into the driver's loop (it would stop reading the
    device); a failure is logged and counted instead."""

    @functools.wraps(method)
    def wrapper(self: RobotRuntime, *args: Any) -> None:
        try:
            method(self, *args)
        except Exception:
            self.callback_errors += 1
            log.exception("runtime %s failed", method.__name__)

    return wrapper


class RobotRuntime(RuntimeSinks):
    """Wires mapper, hub, safety and the PLC together. Create, ``await control.start()``,
    ``await start()``; at the end ``await stop()``, close the devices, ``await control.stop()``.

    Args:
        mapper: the live mapper (possibly continuing a restored map).
        hub: the websocket fan-out.
        safety_config: limits for the safety supervisor this runtime owns (``.safety``, on
            the control thread; read ``.safety_state`` elsewhere; the control lease is
            ``.lease``, on the main loop); both report their events to this runtime.
        infrared: IR bearings and A/D config.
        clock: monotonic ns clock (the supervisor must use the same one).
        control_hz: safety tick rate.
        control_rt_priority: ``SCHED_FIFO`` priority of the control thread, 0 = normal
            (``server.control.control_loop``).
    """

    def __init__(
        self,
        mapper: Mapper,
        hub: Hub,
        safety_config: SafetyConfig,
        infrared: InfraredSettings,
        clock: Callable[[], int] = time.monotonic_ns,
        control_hz: float = 50.0,
        pose_hz: float = 20.0,
        telemetry_hz: float = 10.0,
        control_rt_priority: int = 0,
    ) -> None:
        self.mapper = mapper
        # Scan matching runs off the event loop; the cheap pose sources run inline.
        self.pose_worker = PoseWorker(mapper, threaded=mapper.config.pose_source == "scanmatch")
        self.hub = hub
        # After a loop closure the map is re-composed from its submaps on a worker thread.
        self.recomposer = Recomposer(mapper, self._map_recomposed)
        # Not localized on a continued or uploaded map: scans are then streamed, not mapped.
        self.localization = Localizer(
            lambda: self.mapper.grid,
            lambda: self.mapper.pose,
            self.pose_worker,
            hub,
            mapper.config.laser_mount,
            mapper.config.preprocess,
            clock=clock,
        )
        # The supervisor starts with the laser and the PLC faulted: never connected is faulted.
        self.control_core = ControlCore(safety_config, clock, self.on_safety_event, hub.publish)
        self.control = ControlLoop(self.control_core, 1.0 / control_hz, control_rt_priority)
        #: The supervisor: touch it on the control thread only (``control.submit``).
        self.safety: SafetySupervisor = self.control_core.safety
        self.lease = ControlLease(clock, self)
        self._ir_bearings = infrared.bearings_rad
        self._adc = AdcConfig(infrared.adc_bits, infrared.adc_vref_v)
        self._clock = clock
        self.clock = clock
        self._periods = (1.0 / pose_hz, 1.0 / telemetry_hz)
        self.devices: dict[str, DeviceState] = {}
        self._latest = LatestTelemetry()
        self._pose_stamp_ns = 0
        self._tasks: list[asyncio.Task[None]] = []
        self.recording: p.RecordingState = p.RecordingState(False, None)
        self.on_save_map: Callable[[], object] | None = None
        #: (kind, message, user) of every safety event, for the shared history (app wiring).
        self.on_event: Callable[[str, str, str | None], object] | None = None
        self.recordings_dir: Path | None = None
        # Set by the app (server.sinks.recorder.Recorder); None: recording is not configured.
        self.recorder_factory: RecorderFactory | None = None
        #: called with the map stamp after each integrated scan (the server benchmark's probe)
        self.scan_listeners: list[Callable[[int], None]] = []
        self.scans_integrated = 0
        self.scan_errors = 0
        self.callback_errors = 0
        self.sim: SimulatedRobot | None = None  # the simulated robot in sim mode
        self.recorder: RecorderSink | None = None  # while recording
        self.viz: View3D | None = None  # when the 3D view runs
        self.foxglove: FoxgloveSink | None = None  # when the Foxglove bridge is enabled
        #: Run on the control thread for every supervisor event before it is published.
        self.safety_event_hooks: list[Callable[[SafetyEvent], None]] = self.control_core.event_hooks
        self.video: VideoSelect | None = None  # server.video.service.VideoService when there is video
        #: server.control.autonomy.AutonomyService when autonomy runs (the app wires it)
        self.autonomy: AutonomyService | None = None
        #: the latest integrated scan's hit points in the map frame (for the planner's costmap)
        self.last_scan_world: npt.NDArray[np.float64] | None = None
        self._reported_camera: int | None = None
        self._viz_map_ns = 0
        self._viz_job: asyncio.Future[None] | None = None

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        """Start the publishing loops (the control thread ticks on its own: ``control``)."""
        self.publish_lease()
        await self.control.call(lambda c: c.flush(force=True))
        self._publish_health()
        self.hub.publish("RecordingState", p.encode_json(self.recording))
        self.localization.publish()
        pose, telemetry = self._periods
        self._tasks = [
            asyncio.create_task(self._every(pose, self._publish_pose), name="pose"),
            asyncio.create_task(self._every(telemetry, self._publish_telemetry), name="telemetry"),
            asyncio.create_task(self._every(1.0, self._publish_health), name="health"),
        ]

    async def stop(self) -> None:
        """Stop the loops and command the tracks to zero with the heartbeat stopped."""
        if self.recorder is not None:
            self.recording_action("stop")
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        self._tasks = []
        self.pose_worker.close()
        self.recomposer.close()
        self.localization.close()
        await self.control.call(ControlCore.shutdown)

    async def _every(self, period_s: float, step: Callable[[], None]) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            try:
                step()
            except Exception:  # a bug in one step must not stop the publishing loop
                log.exception("runtime step %s failed", getattr(step, "__name__", step))
            next_t += period_s
            delay = next_t - loop.time()
            if delay < -period_s:  # fell behind (loop was busy): do not burst to catch up
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    # ------------------------------------------------------------------ PLC side
    @property
    def plc(self) -> PlcOutput | None:
        """The PLC output the control thread writes to (None: no PLC attached)."""
        return self.control_core.plc

    def attach_plc(self, plc: PlcOutput | None) -> None:
        self.control.submit(lambda c: c.attach_plc(plc))

    def set_adc(self, adc: AdcConfig) -> None:
        """The A/D converter the PLC reads the infrared ring with."""
        self._adc = adc

    @property
    def safety_state(self) -> SafetyState:
        """The supervisor's state after the control thread's last step (any thread)."""
        return self.control_core.snapshot.safety

    # ------------------------------------------------------------------ driver listener
    @_guarded
    def on_scan(self, msg: LaserScanMsg) -> None:
        """A ``LaserScanMsg``: preprocess, estimate the pose, integrate, stream tiles, pose, scan.

        With scan matching the estimate runs on the pose worker's thread and the rest follows
        on the loop when it is ready (see :mod:`server.control.pose_worker`).
        """
        if self.recorder is not None:
            self.recorder.record_scan(msg)
        if self.foxglove is not None:
            self.foxglove.publish_scan(msg)
        try:
            beams = preprocess_urg(
                msg.ranges_mm, msg.first_step, msg.cluster, msg.host_stamp_ns, self.mapper.config.preprocess
            )
            if not self.localization.localized:
                self._scan_unmapped(beams)
                self.localization.offer_scan(msg)
                return
            self.pose_worker.scan(beams, lambda update: self._scan_integrated(beams, update))
        except ValueError as exc:
            self.scan_errors += 1
            log.warning("scan refused: %s", exc)

    @_guarded
    def _scan_integrated(self, beams: Beams, update: MapUpdate) -> None:
        self.scans_integrated += 1
        rec = self.recorder
        if rec is not None:
            rec.record_pose(update.stamp_ns, update.pose)
            rec.record_grid(update.stamp_ns, self.mapper.grid)
        change = update.change
        self.hub.map_changed(change.tiles, change.grew)
        pose = update.pose
        self._pose_stamp_ns = update.stamp_ns
        pts = beams_to_laser_points(beams)[np.asarray(beams.hit, dtype=bool)]
        robot_pts = laser_to_robot(pts, self.mapper.config.laser_mount) if len(pts) else pts
        self.last_scan_world = robot_to_world(robot_pts, pose) if len(robot_pts) else None
        scan = pb.scan_from_points(update.stamp_ns, (pose.x_m, pose.y_m, pose.theta_rad), robot_pts)
        self.hub.publish("Scan", pb.encode(scan))
        self._publish_pose()
        if self.viz is not None:
            self._feed_viz(self.viz, pose, robot_pts)
        if self.foxglove is not None:
            self.foxglove.publish_pose(update.stamp_ns, pose)
            self.foxglove.publish_grid(update.stamp_ns, self.mapper.grid)
        for cb in self.scan_listeners:
            cb(update.stamp_ns)
        self.recomposer.poke()

    def _scan_unmapped(self, beams: Beams) -> None:
        """Not localized: the scan is shown at the current pose (and offered to the search)."""
        pts = beams_to_laser_points(beams)[np.asarray(beams.hit, dtype=bool)]
        robot_pts = laser_to_robot(pts, self.mapper.config.laser_mount) if len(pts) else pts
        pose = self.mapper.pose
        scan = pb.scan_from_points(beams.stamp_ns, (pose.x_m, pose.y_m, pose.theta_rad), robot_pts)
        self.hub.publish("Scan", pb.encode(scan))

    @_guarded
    def on_compass(self, msg: CompassMsg) -> None:
        """A ``CompassMsg``: the tip guard first (pitch, roll; control thread), then the
        mapper and the recorder."""
        pitch, roll = msg.pitch_rad, msg.roll_rad
        self.control.submit(lambda c: c.safety.on_attitude(pitch, roll))
        self.control.to_main(self._compass_main, msg)

    @_guarded
    def _compass_main(self, msg: CompassMsg) -> None:
        self._latest.pitch_rad = msg.pitch_rad
        self._latest.roll_rad = msg.roll_rad
        self.pose_worker.compass(CompassSample(msg.host_stamp_ns, msg.yaw_rad, msg.pitch_rad, msg.roll_rad))
        if self.recorder is not None:
            self.recorder.record_compass(msg.host_stamp_ns, msg.yaw_rad, msg.pitch_rad, msg.roll_rad)

    @_guarded
    def on_telemetry(self, t: PlcTelemetry) -> None:
        """A ``PlcTelemetry``: the guards first (infrared, PLC faults, arm angles), then the
        encoders to the mapper, the recorder and the console.

        Called on the control thread by the PLC driver (the guards run inline there), or on
        the main loop by the in-process sim feed."""
        ir, distances = infrared_ring(t.ir_counts, self._ir_bearings, self._adc)
        bearings, arms = self._ir_bearings, (t.front_arm_rad, t.rear_arm_rad)
        faults = safety_fault_names(t.faults)
        tripped = bool(t.status & PlcStatus.WATCHDOG_TRIPPED)
        self.control.submit(lambda c: c.on_plc_telemetry(distances, bearings, arms, faults, tripped))
        self.control.to_main(self._telemetry_main, t, ir)

    @_guarded
    def _telemetry_main(self, t: PlcTelemetry, ir: tuple[p.IrDistance, ...]) -> None:
        lat = self._latest
        lat.ir = ir
        lat.plc_faults = fault_names(t.faults)
        lat.left_mps, lat.right_mps = t.left_speed_mps, t.right_speed_mps
        lat.front_arm_rad, lat.rear_arm_rad = t.front_arm_rad, t.rear_arm_rad
        lat.camera = t.camera if 1 <= t.camera <= 3 else lat.camera
        if lat.camera != self._reported_camera:
            self._reported_camera = lat.camera
            if self.video is not None:  # per-camera wiring: capture from the camera now selected
                self.video.select(lat.camera)
        if t.gps is not None and t.gps.valid:
            g = t.gps
            lat.gps = p.GpsFix(g.latitude_deg, g.longitude_deg, g.fix_quality, g.satellites or 0)
        self.pose_worker.encoders(EncoderSample(t.host_stamp_ns, t.left_count, t.right_count))
        if self.recorder is not None:
            self.recorder.record_encoders(t.host_stamp_ns, t.left_count, t.right_count)
            self.recorder.record_telemetry(t.host_stamp_ns, t)

    @_guarded
    def on_state(self, state: DeviceState) -> None:
        """A driver's health: shown in the console; a laser or PLC that is not connected
        (never yet, lost or faulted) stops the tracks and arms (on the control thread)."""
        if state.name in ("laser", "plc"):
            name, faulted = state.name, state.link != LinkState.CONNECTED
            self.control.submit(lambda c: c.safety.on_device_fault(name, faulted))
        self.control.to_main(self._state_main, state)

    @_guarded
    def _state_main(self, state: DeviceState) -> None:
        previous = self.devices.get(state.name)
        self.devices[state.name] = state
        if previous is None or previous.link != state.link or previous.last_error != state.last_error:
            self._publish_health()

    def on_safety_event(self, event: SafetyEvent) -> None:
        """Every safety event is logged and streamed (queued in full), on the main loop. The
        supervisor's events arrive here after the control thread ran its hooks (the e-stop
        latch is stored before anyone is told, ``server.control.estop_store``)."""
        log.info("safety %s: %s (user %s)", event.kind, event.message, event.user)
        if self.on_event is not None:
            self.on_event(event.kind, event.message, event.user)  # the shared history
        self.hub.publish_event(
            p.encode_json(p.SafetyEvent(event.stamp_ns, event.kind, event.message, event.user))
        )

    # ------------------------------------------------------------------ publishing
    @property
    def pose(self) -> Pose2D:
        return self.mapper.pose

    def _publish_pose(self) -> None:
        pose = self.mapper.pose
        stamp = self._pose_stamp_ns or self._clock()
        self.hub.publish("Pose", p.encode_json(p.Pose(pose.x_m, pose.y_m, pose.theta_rad, stamp)))

    def telemetry_message(self) -> p.Telemetry:
        snap = self.control_core.snapshot
        return telemetry_message(self._clock(), self._latest, snap.command, snap.safety)

    def _publish_telemetry(self) -> None:
        self.hub.publish("Telemetry", p.encode_json(self.telemetry_message()))

    def health_message(self) -> p.DeviceHealth:
        return p.DeviceHealth(
            {
                name: p.DeviceStatus(s.link.value, s.last_error, s.message_rate_hz)  # type: ignore[arg-type]
                for name, s in sorted(self.devices.items())
            }
        )

    def _publish_health(self) -> None:
        self.hub.publish("DeviceHealth", p.encode_json(self.health_message()))

    def lease_message(self) -> p.LeaseState:
        return p.LeaseState(self.lease.holder_user, self.lease.holder)

    def publish_lease(self) -> None:
        self.hub.publish("LeaseState", p.encode_json(self.lease_message()))

    def show_camera(self, n: int) -> None:
        """The camera just selected (telemetry confirms it at the next PLC poll)."""
        self._latest.camera = n

    def replace_grid(self, grid: Any) -> None:
        """Continue mapping on another grid (an uploaded map); clients get a snapshot."""
        self.mapper.replace_grid(grid)
        self.hub.map_changed((), grew=True)
        if self.autonomy is not None:
            self.autonomy.preempt("a map was loaded")  # its path and goals were in the old map
            self.autonomy.forget_trail()  # so was the link trail
        self.localization.require(None, "a map was loaded")

    # ------------------------------------------------------------------ clients
    def client_gone(self, ch: ClientChannel) -> None:
        """A websocket closed: if it held the lease, the tracks stop now."""
        if self.video is not None:
            self.video.stop_client(ch.id)
        if self.autonomy is not None and self.autonomy.socket_gone(ch):
            self.publish_lease()  # the server keeps the lease for the retreat
            return
        if self.lease.drop_client(ch.id):
            user = ch.user
            self.control.submit(lambda c: c.operator_lost(user))
            self.publish_lease()

    def handle(self, ch: ClientChannel, msg: p.ClientMessage, reply: Reply) -> None:
        """Execute one validated client message; ``reply(reason)`` gets the refusal reason
        or None on the main loop (later, when the control thread decides)."""
        if self.recorder is not None:
            self.recorder.record_command(self._clock(), {"user": ch.user, **p.client_to_dict(msg)})
        handle_command(self, ch, msg, reply)
