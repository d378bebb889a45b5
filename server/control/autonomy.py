"""Supervised autonomy on the live map: goals, waypoints, exploration, and the link-loss behaviour.

:class:`AutonomyService` lives on the event loop. It owns a ``mapping.planning`` navigator
that runs on its own thread (``server.control.autonomy_worker``); every control period it
hands that thread the pose, a copy of the grid when it changed and the latest scan, and the
thread answers with a velocity request. That request goes to the tracks *only* as a drive
request of the lease holder through ``server.control.autonomy_drive`` (the entry point of
the websocket teleop path), so the safety supervisor applies the lease, e-stop, clamp, ramp,
watchdog, IR guard, tip guard and device faults to it exactly as to teleop. Nothing here
writes to the PLC.

Who may do what (``commands.handle_command`` dispatches): only the lease holder starts a
mission (``Goal``, ``Waypoints`` with ``run``, ``Explore``) or resumes it; it is then the
mission's *owner*. Pre-emption is immediate and a hard stop (the supervisor's drive
sequence restarts, so the console's own requests are fresh again and motion needs a
release first, as after any trip): any teleop input of the holder (a ``Drive`` with the
deadman or an ``Arms`` press), the e-stop, operator loss, a lease change. A tip alarm or a
device fault pauses the mission (the operator resumes it); the IR guard shows the mission
as blocked while the supervisor holds the motion toward the obstacle.

While the mission runs the holder's console keeps sending its idle ``Drive`` releases; they
are not forwarded (they would zero every autonomous request) but count as the link's
heartbeat. What a lost link does is ``server.control.autonomy_link_loss``; the messages
are built in ``server.control.autonomy_status``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from mapping.planning.navigator import Goal, NavCommand, Navigator, NavStatus
from server.control.autonomy_config import AutonomyConfig
from server.control.autonomy_drive import DriveBridge
from server.control.autonomy_link_loss import RETREAT_HOLDER, LinkLossBehaviour
from server.control.autonomy_status import (
    ON_STATES,
    Owner,
    cancelled,
    is_arm_input,
    link_message,
    run_list,
    start_refusal,
    state_message,
    to_goal,
)
from server.control.autonomy_worker import GridFeed, KeepoutSource, NavInputs, NavWorker
from server.control.explore_progress import ExploreProgress
from server.control.link import LinkMonitor
from server.control.link_trail_store import SAVE_PERIOD_S, TrailSaver, load_trail
from server.control.safety import SafetyEvent
from server.stream import protocol as p

if TYPE_CHECKING:
    from server.control.runtime import RobotRuntime
    from server.stream.hub import ClientChannel

log = logging.getLogger("amr.autonomy")

#: The loop-side tick (link check, pings, status) runs at this rate.
TICK_HZ = 20.0
#: Safety events that cancel the mission, and those that pause it.
_CANCEL_ON = {"estop": "e-stop", "operator_lost": "operator lost"}
_PAUSE_ON = {"tip_alarm": "tip guard", "device_fault": "device fault"}


class AutonomyService:
    """Runs the navigator for the lease holder (see the module docstring).

    Create, ``attach`` to the runtime (``runtime.autonomy``), ``await start()``,
    ``await stop()``. All methods run on the event loop thread.
    """

    def __init__(
        self,
        runtime: RobotRuntime,
        config: AutonomyConfig | None = None,
        keepout: KeepoutSource | None = None,
        trail_path: Path | None = None,
        restore_trail: bool = False,
    ) -> None:
        """``keepout``: the keep-out cells source; ``trail_path``: where the link trail is
        kept (``server.control.link_trail_store``; None: in memory only); ``restore_trail``:
        continue the stored one (the server continues the saved map, the frame the trail is in)."""
        self.config = config if config is not None else AutonomyConfig()
        self._rt = runtime
        self._clock = runtime.clock
        nav = Navigator(self.config.navigator, runtime.clock, runtime.mapper.config.kinematics)
        self._worker = NavWorker(nav, self.config.costmap, self._from_thread, keepout)
        self.progress = ExploreProgress()
        wireless = Path(self.config.wireless_path) if self.config.wireless_path else None
        self.link = LinkMonitor(
            runtime.clock,
            self.config.link_timeout_s,
            self.config.good_rtt_s,
            self.config.trail_spacing_m,
            self.config.trail_max_points,
            wireless,
        )
        self._trail: TrailSaver | None = None
        if trail_path is not None:
            if restore_trail:
                self.link.trail.extend(load_trail(trail_path, self.config.trail_max_points))
            self._trail = TrailSaver(trail_path, self.link.trail)
        self._link_loss = LinkLossBehaviour(runtime, self.link, self.config.link_behaviour, TICK_HZ)
        self._bridge = DriveBridge(runtime)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread = 0
        self._task: asyncio.Task[None] | None = None
        self._gen = 0
        self._owner: Owner | None = None
        self._status: NavStatus | None = None
        self._waypoints: tuple[p.Waypoint, ...] = ()
        self._override: str | None = None  # a reason shown instead of the navigator's
        self._leg_total_m = 0.0
        self._leg_goal: Goal | None = None
        self._last_msg: p.AutonomyState | None = None
        self._grid_feed = GridFeed(self.config.costmap_period_s)
        self._scan_xy: npt.NDArray[np.float64] | None = None
        self._ticks = 0
        self.plan_ms: list[float] = []

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        self._rt.safety_event_hooks.append(self._on_safety_event)
        self._rt.scan_listeners.append(self._on_scan)
        self._worker.start()
        self._publish(force=True)
        self._task = asyncio.create_task(self._run(), name="autonomy")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        self._bridge.end_motion()
        with contextlib.suppress(ValueError):
            self._rt.safety_event_hooks.remove(self._on_safety_event)
        with contextlib.suppress(ValueError):
            self._rt.scan_listeners.remove(self._on_scan)
        await asyncio.to_thread(self._worker.close)
        if self._trail is not None:
            await self._trail.close()

    # ------------------------------------------------------------------ the trail on disk
    def forget_trail(self) -> None:
        """Another map was loaded: the trail was in the old frame."""
        self.link.trail.clear()

    # ------------------------------------------------------------------ status
    @property
    def active(self) -> bool:
        """A mission is on (driving, blocked or paused)."""
        return self._owner is not None and (self._status is None or self._status.state in ON_STATES)

    @property
    def ready(self) -> bool:
        """The planner thread is up (its kernels compiled)."""
        return self._worker.ready.is_set()

    @property
    def engaged(self) -> bool:
        """Autonomous drive requests are going to the supervisor now."""
        return self._bridge.engaged

    @property
    def drive_requests(self) -> int:
        return self._bridge.requests

    @property
    def drive_refusals(self) -> int:
        return self._bridge.refusals

    def message(self) -> p.AutonomyState:
        return state_message(
            self._status,
            override=self._override,
            owner=self._owner,
            waypoints=self._waypoints,
            leg_total_m=self._leg_total_m,
            retreating=self._link_loss.retreating,
            behaviour=self.config.link_behaviour,
            ready=self.ready,
        )

    def publish(self) -> None:
        """Broadcast ``AutonomyState`` if it changed."""
        self._publish()

    def _publish(self, force: bool = False) -> None:
        msg = self.message()
        if force or msg != self._last_msg:
            self._last_msg = msg
            self._rt.hub.publish("AutonomyState", p.encode_json(msg))

    def link_message(self) -> p.LinkQuality:
        return link_message(self.link)

    # ------------------------------------------------------------------ client messages
    def observe(self, ch: ClientChannel, msg: p.ClientMessage) -> bool:
        """Every validated client message, before it is executed. Returns True when the
        message is consumed here (an idle release of the holder while autonomy drives)."""
        rt = self._rt
        if rt.lease.holder == RETREAT_HOLDER and ch.role == "operator":
            self._link_loss.operator_heard(self, ch.user)
        if not rt.lease.holds(ch.id):
            return False
        self.link.heard()
        if self._link_loss.lost:
            self._link_loss.back(self)
        if isinstance(msg, p.Pong):
            self.link.pong(msg.n)
            return True
        if not self.active:
            return False
        if isinstance(msg, p.Drive):
            if msg.deadman:
                self.preempt("teleop input")
                return False
            return True  # the console's idle release: it would zero every autonomous request
        if is_arm_input(msg):
            self.preempt("teleop input (arms)")
        return False

    def command(self, ch: ClientChannel, msg: p.ClientMessage) -> str | None:
        """``Goal``, ``Waypoints``, ``Explore``, ``AutonomyControl``; returns a refusal or None."""
        rt = self._rt
        holder = rt.lease.holds(ch.id)
        if isinstance(msg, p.AutonomyControl) and msg.action == "cancel":
            if not self.active:
                return "no mission to cancel"
            self.cancel(f"cancelled by {ch.user}")
            return None
        refusal = start_refusal(
            msg, holder, self.config.enabled, self.ready, rt.safety_state.estop, rt.localization.localized
        )
        if refusal is not None:
            return refusal
        if isinstance(msg, p.Goal):
            goal = to_goal(msg)
            self._begin(ch, lambda nav: nav.go_to(goal))
            return None
        if isinstance(msg, p.Waypoints):
            self._waypoints = msg.waypoints
            goals = [to_goal(w) for w in msg.waypoints]
            if msg.run:
                if not goals:
                    return "the waypoint list is empty"
                self._begin(ch, run_list(goals))
            else:
                self._worker.submit(self._gen, lambda nav: nav.set_waypoints(goals))
                self._publish()
            return None
        if isinstance(msg, p.Explore):
            home = msg.return_home
            self._begin(ch, lambda nav: nav.explore(home))
            return None
        if isinstance(msg, p.AutonomyControl):
            if not self.active:
                return "no mission to pause or resume"
            if msg.action == "pause":
                self._gen += 1
                self._worker.submit(self._gen, lambda nav: nav.pause())
                self._bridge.end_motion()
                return None
            if rt.safety_state.estop:
                return "e-stop latched: reset it before resuming"
            self._begin(ch, lambda nav: nav.resume(), new_mission=False)
            return None
        return f"unsupported message {type(msg).__name__}"  # pragma: no cover

    # ------------------------------------------------------------------ verbs
    def preempt(self, reason: str) -> None:
        """Stop the mission now (hard stop) and cancel it with ``pre-empted: reason``."""
        if not self.active:
            return
        log.info("autonomy pre-empted: %s", reason)
        self.cancel(f"pre-empted: {reason}")

    def cancel(self, reason: str) -> None:
        self._gen += 1
        self._link_loss.retreating = False
        self._override = None
        self._worker.submit(self._gen, lambda nav: nav.cancel(reason))
        self._bridge.end_motion()
        if self._status is not None:  # show the end now, before the thread confirms it
            self._status = cancelled(self._status, reason, self._clock())
        self._link_loss.release()
        self._publish()

    def pause(self, reason: str) -> None:
        if not self.active:
            return
        self._gen += 1
        self._worker.submit(self._gen, lambda nav: nav.pause())
        self._bridge.end_motion()
        self._override = reason

    def start_retreat(self, owner: Owner, goals: list[Goal]) -> None:
        """Drive ``goals`` (the trail back) as a waypoint mission of ``owner``."""
        self._waypoints = tuple(p.Waypoint(g.x_m, g.y_m) for g in goals)
        self._begin(owner, run_list(goals))

    def change_owner(self, owner: Owner) -> None:
        """The mission carries on for another lease holder (the server's, for a retreat):
        a hard stop and a fresh drive sequence, as on every change of holder."""
        self._owner = owner
        self._bridge.end_motion()
        self._publish()

    def socket_gone(self, ch: ClientChannel) -> bool:
        """The socket of ``ch`` closed; True when the server keeps the lease for a retreat
        (``server.control.autonomy_link_loss``), so the runtime must not stop for operator loss."""
        return self._link_loss.socket_gone(self, ch.id, ch.user)

    def emit(self, kind: str, message: str, user: str | None) -> None:
        """Log a safety event (``SafetyEvent``) through the runtime."""
        self._rt.on_safety_event(SafetyEvent(self._clock(), kind, message, user))

    def _begin(
        self, ch: ClientChannel | Owner, op: Callable[[Navigator], object], new_mission: bool = True
    ) -> None:
        client_id = ch.client_id if isinstance(ch, Owner) else ch.id
        self._gen += 1
        self._bridge.end_motion()  # whatever moved stops; the drive sequence restarts for autonomy
        self._owner = Owner(client_id, ch.user)
        self._override = None
        if new_mission:
            self._link_loss.retreating = False
            self._leg_total_m = 0.0
            self._leg_goal = None
        self._worker.submit(self._gen, op)
        self._status = None if new_mission else self._status
        self._grid_feed.refresh()  # a fresh grid copy with the first update
        self._publish()

    # ------------------------------------------------------------------ safety events
    def _on_safety_event(self, event: SafetyEvent) -> None:
        loop = self._loop
        if loop is None:
            return
        if threading.get_ident() != self._loop_thread:
            loop.call_soon_threadsafe(self._on_safety_event, event)
            return
        if event.kind in ("operator_lost",):
            self.link.reset()
        if not self.active:
            return
        if event.kind in _CANCEL_ON:
            self.preempt(_CANCEL_ON[event.kind])
        elif event.kind in _PAUSE_ON:
            self.pause(f"{_PAUSE_ON[event.kind]}: {event.message}")
            self._publish()

    # ------------------------------------------------------------------ the loop side
    def _on_scan(self, stamp_ns: int) -> None:
        scan = self._rt.last_scan_world
        if scan is not None:
            self._scan_xy = scan

    async def _run(self) -> None:
        period = 1.0 / TICK_HZ
        nav_every = max(1, round(TICK_HZ / self.config.control_hz))
        status_every = max(1, round(TICK_HZ / self.config.status_hz))
        ping_every = max(1, round(TICK_HZ / self.config.ping_hz))
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            try:
                self._tick(nav_every, status_every, ping_every)
            except Exception:
                log.exception("autonomy tick failed")
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    def _tick(self, nav_every: int, status_every: int, ping_every: int) -> None:
        self._ticks += 1
        rt = self._rt
        self._link_loss.tick(self, self._clock())
        pose = rt.mapper.pose
        if rt.localization.localized:  # a pose that is not known yet is no place on the trail
            self.link.record(pose.x_m, pose.y_m)
        if self._ticks % ping_every == 0 and rt.lease.holder is not None:
            ch = rt.hub.clients.get(rt.lease.holder)
            if ch is not None:
                ch.put("Ping", p.encode_json(p.Ping(self.link.ping())))
        if self._ticks % round(TICK_HZ) == 0:
            self.link.sample_wifi()
            rt.hub.publish("LinkQuality", p.encode_json(self.link_message()))
            mode = self._status.mode if self._status is not None else "none"
            exploring = self.active and mode in ("explore", "return")
            if self.progress.update(self._clock(), exploring, self._worker.explored_m2):
                rt.hub.publish("ExploreProgress", p.encode_json(self.progress.message()))
        if self.active and self._ticks % nav_every == 0:
            self._worker.feed(
                NavInputs(pose, self._grid_feed.copy(rt.mapper.grid, self._clock()), self._scan_xy)
            )
        if self._ticks % status_every == 0:
            self._publish()
        if self._trail is not None and self._ticks % round(TICK_HZ * SAVE_PERIOD_S) == 0:
            self._trail.save_soon()

    def _from_thread(self, gen: int, cmd: NavCommand, status: NavStatus, ms: float) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                loop.call_soon_threadsafe(self._on_result, gen, cmd, status, ms)

    def _on_result(self, gen: int, cmd: NavCommand, status: NavStatus, ms: float) -> None:
        if gen != self._gen:
            return  # from before a pre-emption or a new mission
        self.plan_ms.append(ms)
        del self.plan_ms[:-200]
        self._status = status
        if status.goal != self._leg_goal:
            self._leg_goal = status.goal
            self._leg_total_m = status.remaining_m
        elif status.remaining_m > self._leg_total_m:
            self._leg_total_m = status.remaining_m
        owner = self._owner
        if owner is None or status.state not in ("active", "blocked"):
            if self._bridge.engaged:
                self._bridge.end_motion()
            if status.state in ("succeeded", "failed", "cancelled") and self._link_loss.retreating:
                self._link_loss.retreating = False
                self.emit(
                    "link_retreat_done",
                    f"retreat ended ({status.state}): stopped, waiting for the operator",
                    owner.user if owner else None,
                )
                self._link_loss.release()
            self._publish()
            return
        self._bridge.drive(owner, cmd, self._drive_result)
        self._publish()

    def _drive_result(self, cmd: NavCommand, reason: str | None) -> None:
        """The supervisor's answer to one autonomous drive request (on the main loop, once
        the control thread has run it)."""
        self._override, preempt = self._bridge.judge(cmd, reason)
        if preempt is not None:
            self.preempt(preempt)
