"""Supervised autonomy on the live map: goals, waypoints, exploration, and the link-loss behaviour.

:class:`AutonomyService` lives on the event loop. It owns a ``mapping.planning`` navigator
that runs on its own thread (``server.control.autonomy_worker``); every control period it
hands that thread the pose, a copy of the grid when it changed and the latest scan, and the
thread answers with a velocity request. That request goes to the tracks *only* as a drive
request of the lease holder through ``server.control.commands.drive_request`` - the entry
point of the websocket teleop path - so the safety supervisor applies the lease, e-stop,
clamp, ramp, watchdog, IR guard, tip guard and device faults to it exactly as to teleop.
Nothing here writes to the PLC.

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
heartbeat. ``link_timeout_s`` without any message from the holder is a lost link:
``stop`` stops at once (hard stop) and pauses the mission for the operator to resume;
``retreat`` drives back along the recorded trail (``server.control.link``) to the last
point with a good link and stops there. Both are logged as safety events (``link_lost``,
``link_retreat``, ``link_retreat_done``, ``link_back``); when the link returns during a
retreat the robot stops and waits for the operator. The retreat drives on the lease the
silent holder still has: when the server closes that socket (operator loss) it stops.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from mapping.planning.navigator import Goal, NavCommand, Navigator, NavStatus
from server.control.autonomy_config import AutonomyConfig
from server.control.autonomy_worker import GridCopy, NavInputs, NavWorker
from server.control.commands import drive_request, restart_drive_sequence
from server.control.link import LinkMonitor
from server.control.safety import SafetyEvent
from server.stream import protocol as p

if TYPE_CHECKING:
    from server.control.runtime import RobotRuntime
    from server.stream.hub import ClientChannel

log = logging.getLogger("amr.autonomy")

NS = 1_000_000_000
#: The loop-side tick (link check, pings, status) runs at this rate.
TICK_HZ = 20.0
#: A tick this many periods late means the loop stalled (see ``_tick``).
STALL_TICKS = 3
#: Most points of the path polyline in ``AutonomyState``.
MAX_PATH_POINTS = 200
#: Safety events that cancel the mission, and those that pause it.
_CANCEL_ON = {"estop": "e-stop", "operator_lost": "operator lost"}
_PAUSE_ON = {"tip_alarm": "tip guard", "device_fault": "device fault"}
_ON = ("active", "blocked", "paused")


@dataclass(slots=True)
class _Owner:
    client_id: str
    user: str


def _goal(w: p.Waypoint | p.Goal) -> Goal:
    return Goal(w.x_m, w.y_m, w.theta_rad)


def _waypoint(g: Goal) -> p.Waypoint:
    return p.Waypoint(g.x_m, g.y_m, g.theta_rad)


def _run_list(goals: list[Goal]) -> Callable[[Navigator], None]:
    def op(nav: Navigator) -> None:
        nav.set_waypoints(goals)
        nav.run_waypoints()

    return op


def _thin(path: tuple[tuple[float, float], ...], n: int) -> tuple[tuple[float, float], ...]:
    if len(path) <= n:
        return tuple((round(x, 3), round(y, 3)) for x, y in path)
    idx = np.linspace(0, len(path) - 1, n).round().astype(int)
    return tuple((round(path[i][0], 3), round(path[i][1], 3)) for i in idx)


class AutonomyService:
    """Runs the navigator for the lease holder (see the module docstring).

    Create, ``attach`` to the runtime (``runtime.autonomy``), ``await start()``,
    ``await stop()``. All methods run on the event loop thread.
    """

    def __init__(self, runtime: RobotRuntime, config: AutonomyConfig | None = None) -> None:
        self.config = config if config is not None else AutonomyConfig()
        self._rt = runtime
        self._clock = runtime.clock
        nav = Navigator(self.config.navigator, runtime.clock, runtime.mapper.config.kinematics)
        self._worker = NavWorker(nav, self.config.costmap, self._from_thread)
        wireless = Path(self.config.wireless_path) if self.config.wireless_path else None
        self.link = LinkMonitor(
            runtime.clock,
            self.config.link_timeout_s,
            self.config.good_rtt_s,
            self.config.trail_spacing_m,
            self.config.trail_max_points,
            wireless,
        )
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread = 0
        self._task: asyncio.Task[None] | None = None
        self._gen = 0
        self._owner: _Owner | None = None
        self._engaged = False  # autonomous drive requests are going to the supervisor
        self._needs_release = True
        self._seq = 0
        self._status: NavStatus | None = None
        self._waypoints: tuple[p.Waypoint, ...] = ()
        self._override: str | None = None  # a reason shown instead of the navigator's
        self._retreating = False
        self._link_lost = False
        self._leg_total_m = 0.0
        self._leg_goal: Goal | None = None
        self._last_msg: p.AutonomyState | None = None
        self._holder_seen: str | None = None
        self._grid_version = -1
        self._next_grid_ns = 0
        self._scan_xy: npt.NDArray[np.float64] | None = None
        self._ticks = 0
        self._last_tick_ns: int | None = None
        self._stall_grace = 0
        self.plan_ms: list[float] = []
        self.drive_refusals = 0
        self.drive_requests = 0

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
        self._end_motion()
        with contextlib.suppress(ValueError):
            self._rt.safety_event_hooks.remove(self._on_safety_event)
        with contextlib.suppress(ValueError):
            self._rt.scan_listeners.remove(self._on_scan)
        await asyncio.to_thread(self._worker.close)

    # ------------------------------------------------------------------ status
    @property
    def active(self) -> bool:
        """A mission is on (driving, blocked or paused)."""
        return self._owner is not None and (self._status is None or self._status.state in _ON)

    @property
    def ready(self) -> bool:
        """The planner thread is up (its kernels compiled)."""
        return self._worker.ready.is_set()

    @property
    def engaged(self) -> bool:
        """Autonomous drive requests are going to the supervisor now."""
        return self._engaged

    def message(self) -> p.AutonomyState:
        st = self._status
        behaviour = self.config.link_behaviour
        owner = self._owner.user if self._owner is not None else None
        if st is None:
            return p.AutonomyState(
                "idle", "none", None, self._waypoints, 0, (), 0.0, 0.0, None, owner, 0, behaviour, self.ready
            )
        state, reason = st.state, st.reason
        if self._override is not None and state in _ON:
            state = "blocked" if state == "active" else state
            reason = self._override
        remaining = st.remaining_m if state in _ON else 0.0
        progress = 1.0 if st.state == "succeeded" else 0.0
        if self._leg_total_m > 0 and state in _ON:
            progress = max(0.0, min(1.0, 1.0 - remaining / self._leg_total_m))
        mode = "retreat" if self._retreating else st.mode
        return p.AutonomyState(
            state,
            mode,
            _waypoint(st.goal) if st.goal is not None else None,
            self._waypoints,
            st.waypoint_index,
            _thin(st.path, MAX_PATH_POINTS) if state in _ON else (),
            round(remaining, 3),
            round(progress, 3),
            reason,
            owner,
            st.goals_reached,
            behaviour,
            self.ready,
        )

    def _publish(self, force: bool = False) -> None:
        msg = self.message()
        if force or msg != self._last_msg:
            self._last_msg = msg
            self._rt.hub.publish("AutonomyState", p.encode_json(msg))

    def link_message(self) -> p.LinkQuality:
        gap = self.link.gap_s()
        return p.LinkQuality(
            None if self.link.rtt_s is None else round(self.link.rtt_s, 4),
            None if gap is None else round(gap, 3),
            self.link.wifi_dbm,
            self.link.good(),
        )

    # ------------------------------------------------------------------ client messages
    def observe(self, ch: ClientChannel, msg: p.ClientMessage) -> bool:
        """Every validated client message, before it is executed. Returns True when the
        message is consumed here (an idle release of the holder while autonomy drives)."""
        rt = self._rt
        if not rt.lease.holds(ch.id):
            return False
        self.link.heard()
        if self._link_lost:
            self._link_back()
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
        if isinstance(msg, p.Arms) and (
            msg.front_jog
            or msg.rear_jog
            or msg.preset is not None
            or msg.front_target_rad is not None
            or msg.rear_target_rad is not None
        ):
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
        if not holder:
            return "take the control lease first"
        if not self.config.enabled:
            return "autonomy is disabled on this server (autonomy.enabled)"
        starting = isinstance(msg, p.Goal | p.Explore) or (isinstance(msg, p.Waypoints) and msg.run)
        if starting and not self.ready:
            return "autonomy is starting up (compiling the planner); try again in a few seconds"
        if starting and rt.safety_state.estop:
            return "e-stop latched: reset it before starting autonomy"
        if starting and not rt.localization.localized:
            return "not localized: set the pose (or wait for the search) before starting autonomy"
        if isinstance(msg, p.Goal):
            goal = _goal(msg)
            self._begin(ch, lambda nav: nav.go_to(goal))
            return None
        if isinstance(msg, p.Waypoints):
            self._waypoints = msg.waypoints
            goals = [_goal(w) for w in msg.waypoints]
            if msg.run:
                if not goals:
                    return "the waypoint list is empty"
                self._begin(ch, _run_list(goals))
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
                self._end_motion()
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
        self._cancel(f"pre-empted: {reason}")

    def cancel(self, reason: str) -> None:
        self._cancel(reason)

    def _cancel(self, reason: str) -> None:
        self._gen += 1
        self._retreating = False
        self._override = None
        self._worker.submit(self._gen, lambda nav: nav.cancel(reason))
        self._end_motion()
        if self._status is not None:  # show the end now, before the thread confirms it
            s = self._status
            self._status = NavStatus(
                "cancelled",
                s.mode,
                s.goal,
                s.waypoints,
                s.waypoint_index,
                (),
                0.0,
                reason,
                self._clock(),
                s.goals_reached,
            )
        self._publish()

    def pause(self, reason: str) -> None:
        if not self.active:
            return
        self._gen += 1
        self._worker.submit(self._gen, lambda nav: nav.pause())
        self._end_motion()
        self._override = reason

    def _begin(
        self, ch: ClientChannel | _Owner, op: Callable[[Navigator], object], new_mission: bool = True
    ) -> None:
        client_id = ch.client_id if isinstance(ch, _Owner) else ch.id
        self._gen += 1
        self._end_motion()  # whatever moved stops; the drive sequence restarts for autonomy
        self._owner = _Owner(client_id, ch.user)
        self._override = None
        if new_mission:
            self._retreating = False
            self._leg_total_m = 0.0
            self._leg_goal = None
        self._worker.submit(self._gen, op)
        self._status = None if new_mission else self._status
        self._next_grid_ns = 0  # a fresh grid copy with the first update
        self._publish()

    def _end_motion(self) -> None:
        """Hard stop of autonomous motion and a fresh drive sequence for the next source."""
        self._engaged = False
        self._needs_release = True
        restart_drive_sequence(self._rt)

    # ------------------------------------------------------------------ safety and link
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

    def _check_link(self) -> None:
        rt = self._rt
        holder = rt.lease.holder
        if holder != self._holder_seen:
            self._holder_seen = holder
            self.link.reset()
            self._link_lost = False
        if holder is None or self._link_lost or not self.link.lost():
            return
        st = rt.safety_state
        if not self.active and st.linear_mps == 0.0 and st.angular_radps == 0.0:
            return  # nothing moving: a quiet link is no loss (the console may be closing)
        self._link_lost = True
        gap = self.link.gap_s() or 0.0
        user = rt.lease.holder_user
        behaviour = self.config.link_behaviour
        if behaviour == "retreat" and not self._retreating:
            pose = rt.mapper.pose
            path = self.link.retreat_path()
            back = [xy for xy in path or () if math.hypot(xy[0] - pose.x_m, xy[1] - pose.y_m) > 0.1]
            if back:
                why = (
                    f"operator link lost ({gap:.2f} s silent): retreating {len(back)} trail points "
                    f"to the last good-link place ({back[-1][0]:.2f}, {back[-1][1]:.2f})"
                )
                self._emit("link_retreat", why, user)
                goals = [Goal(x, y) for x, y in back]
                self._waypoints = tuple(p.Waypoint(g.x_m, g.y_m) for g in goals)
                self._begin(_Owner(holder, user or ""), _run_list(goals))
                self._retreating = True
                return
        # Teleop keeps today's behaviour: the supervisor's watchdog stops a held deadman.
        what = "autonomy stopped" if self.active else "teleop: the safety watchdog stops the tracks"
        why = f"operator link lost ({gap:.2f} s silent): {what} (link_behaviour {behaviour})"
        self._emit("link_lost", why, user)
        if self.active:
            # Stopped and waiting for the operator: the mission is kept, paused, to resume.
            self.pause(f"operator link lost ({gap:.2f} s silent): stopped, waiting for the operator")
            self._publish()

    def _link_back(self) -> None:
        self._link_lost = False
        user = self._rt.lease.holder_user
        if self._retreating and self.active:
            self._emit("link_back", "operator link back: retreat stopped, waiting for the operator", user)
            self._cancel("link back during the retreat: stopped, waiting for the operator")
        else:
            self._emit("link_back", "operator link back", user)

    def _emit(self, kind: str, message: str, user: str | None) -> None:
        self._rt.on_safety_event(SafetyEvent(self._clock(), kind, message, user))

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
        now = self._clock()
        stalled = self._last_tick_ns is not None and now - self._last_tick_ns > STALL_TICKS / TICK_HZ * NS
        self._last_tick_ns = now
        if stalled:
            # The loop itself was held up: the holder's messages may be waiting in the socket
            # unread. Judge the link again once they had a tick to arrive.
            self._stall_grace = 2
        if self._stall_grace > 0:
            self._stall_grace -= 1
        else:
            self._check_link()
        pose = rt.mapper.pose
        self.link.record(pose.x_m, pose.y_m)
        if self._ticks % ping_every == 0 and rt.lease.holder is not None:
            ch = rt.hub.clients.get(rt.lease.holder)
            if ch is not None:
                ch.put("Ping", p.encode_json(p.Ping(self.link.ping())))
        if self._ticks % round(TICK_HZ) == 0:
            self.link.sample_wifi()
            rt.hub.publish("LinkQuality", p.encode_json(self.link_message()))
        if self.active and self._ticks % nav_every == 0:
            self._worker.feed(NavInputs(pose, self._grid_copy(), self._scan_xy))
        if self._ticks % status_every == 0:
            self._publish()

    def _grid_copy(self) -> GridCopy | None:
        now = self._clock()
        grid = self._rt.mapper.grid
        if grid.version == self._grid_version and self._next_grid_ns:
            return None
        if now < self._next_grid_ns:
            return None
        self._next_grid_ns = now + int(self.config.costmap_period_s * NS)
        self._grid_version = grid.version
        return GridCopy(grid.occupancy(), grid.resolution_m, grid.origin_x_m, grid.origin_y_m, grid.version)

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
            if self._engaged:
                self._end_motion()
            if status.state in ("succeeded", "failed", "cancelled") and self._retreating:
                self._retreating = False
                self._emit(
                    "link_retreat_done",
                    f"retreat ended ({status.state}): stopped, waiting for the operator",
                    owner.user if owner else None,
                )
            self._publish()
            return
        self._drive(owner, cmd)
        self._publish()

    def _drive(self, owner: _Owner, cmd: NavCommand) -> None:
        rt = self._rt
        if self._needs_release:
            self._seq += 1
            drive_request(rt, rt.lease.holds(owner.client_id), self._seq, False, 0.0, 0.0, owner.user)
            self._needs_release = False
        self._engaged = True
        self.drive_requests += 1
        self._seq += 1
        drive_request(
            rt,
            rt.lease.holds(owner.client_id),
            self._seq,
            cmd.driving,
            cmd.linear_mps,
            cmd.angular_radps,
            owner.user,
            lambda reason: self._drive_result(cmd, reason),
        )

    def _drive_result(self, cmd: NavCommand, reason: str | None) -> None:
        """The supervisor's answer to one autonomous drive request (on the main loop, once
        the control thread has run it)."""
        self._override = None
        if reason is None:
            reasons = self._rt.safety_state.reasons
            if cmd.driving and cmd.linear_mps > 0 and "infrared: obstacle ahead" in reasons:
                self._override = "IR guard: obstacle ahead"
            elif cmd.driving and cmd.linear_mps < 0 and "infrared: obstacle behind" in reasons:
                self._override = "IR guard: obstacle behind"
            return
        self.drive_refusals += 1
        if reason.startswith("not the control lease"):
            self.preempt("lease lost")
        elif "e-stop" in reason:
            self.preempt("e-stop")
        elif "release the deadman" in reason:
            self._needs_release = True  # after the supervisor's own trip (watchdog): re-arm
            self._override = f"safety: {reason}"
        else:
            self._override = f"safety: {reason}"
