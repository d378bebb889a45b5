"""What the autonomy service does when the lease holder's link is lost, and when it returns.

``link_timeout_s`` without any message from the holder is a lost link (judged by
``server.control.link.LinkMonitor``) when a mission is on or the robot moves under teleop;
a quiet link with nothing moving is no loss. ``stop`` stops at once (hard stop) and pauses
the mission for the operator to resume; ``retreat`` drives back along the recorded trail to
the last point with a good link and stops there. Both are logged as safety events
(``link_lost``, ``link_retreat``, ``link_retreat_done``, ``link_back``); when the link
returns during a retreat the robot stops and waits for the operator.

**The lease during a retreat.** While the silent holder's socket is open the retreat drives
on that holder's lease. When the socket closes (uvicorn's keepalive gives up after 20 to
40 s of silence, or the connection drops outright, which with ``retreat`` and the robot
moving starts the retreat there and then) the server keeps the lease for the retreat: the
lease passes to the server's own holder ``RETREAT_HOLDER`` (user ``retreat (<user>)``, a
``lease`` safety event says so) instead of being freed, the supervisor's drive sequence
restarts as on every change of holder, and the retreat carries on through the supervisor
(lease, e-stop, clamp, ramp, watchdog, IR and tip guards, faults). The server gives the
lease up when the retreat ends (the robot stops and waits), when it is cancelled (e-stop,
tip alarm or fault pause it for the operator, who takes over to resume or cancel), and when
the link returns: any message from an operator's console (the lost operator reconnecting,
or another one) stops the retreat and frees the lease; an operator's ``TakeLease`` takes it
over at any time, which stops the robot as every take-over does.

A stall of the server's own loop (a tick more than ``STALL_TICKS`` periods late) is not
counted against the link: the holder's messages may be waiting unread in the socket, so it
is judged again two ticks later.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

from mapping.planning.navigator import Goal
from server.control.autonomy_config import LinkBehaviour
from server.control.autonomy_status import Owner
from server.control.link import LinkMonitor

if TYPE_CHECKING:
    from server.control.runtime import RobotRuntime

NS = 1_000_000_000
#: A tick this many periods late means the loop stalled.
STALL_TICKS = 3
#: Trail points closer than this to the robot are not driven to.
NEAR_M = 0.1
#: The lease holder id of a retreat after the operator's socket closed (never a client id:
#: the hub's ids are hex tokens).
RETREAT_HOLDER = "server:retreat"


class Missions(Protocol):
    """What the link-loss behaviour needs of the autonomy service."""

    @property
    def active(self) -> bool: ...

    def start_retreat(self, owner: Owner, goals: list[Goal]) -> None: ...

    def change_owner(self, owner: Owner) -> None: ...

    def pause(self, reason: str) -> None: ...

    def cancel(self, reason: str) -> None: ...

    def publish(self) -> None: ...

    def emit(self, kind: str, message: str, user: str | None) -> None: ...


class LinkLossBehaviour:
    """The link check of every loop tick and the behaviour it triggers (module docstring).
    All methods run on the event loop thread."""

    def __init__(
        self, runtime: RobotRuntime, link: LinkMonitor, behaviour: LinkBehaviour, tick_hz: float
    ) -> None:
        self._rt = runtime
        self._link = link
        self._behaviour = behaviour
        self._stall_ns = int(STALL_TICKS / tick_hz * NS)
        self._lost = False
        self._holder_seen: str | None = None
        self._last_tick_ns: int | None = None
        self._stall_grace = 0
        #: a retreat mission is running (the service shows mode ``retreat``)
        self.retreating = False

    @property
    def lost(self) -> bool:
        return self._lost

    def tick(self, missions: Missions, now_ns: int) -> None:
        """The link check, once per loop tick (skipped just after a stall of the loop)."""
        stalled = self._last_tick_ns is not None and now_ns - self._last_tick_ns > self._stall_ns
        self._last_tick_ns = now_ns
        if stalled:
            # The loop itself was held up: the holder's messages may be waiting in the socket
            # unread. Judge the link again once they had a tick to arrive.
            self._stall_grace = 2
        if self._stall_grace > 0:
            self._stall_grace -= 1
        else:
            self.check(missions)

    def check(self, missions: Missions) -> None:
        rt = self._rt
        holder = rt.lease.holder
        if holder != self._holder_seen:
            self._holder_seen = holder
            self._link.reset()
            self._lost = False
        if holder is None or holder == RETREAT_HOLDER or self._lost or not self._link.lost():
            return
        st = rt.safety_state
        if not missions.active and st.linear_mps == 0.0 and st.angular_radps == 0.0:
            return  # nothing moving: a quiet link is no loss (the console may be closing)
        self._lost = True
        gap = self._link.gap_s() or 0.0
        user = rt.lease.holder_user
        behaviour = self._behaviour
        lost = f"operator link lost ({gap:.2f} s silent)"
        if (
            behaviour == "retreat"
            and not self.retreating
            and self._retreat(missions, Owner(holder, user or ""), lost)
        ):
            return
        # Teleop keeps today's behaviour: the supervisor's watchdog stops a held deadman.
        what = "autonomy stopped" if missions.active else "teleop: the safety watchdog stops the tracks"
        why = f"operator link lost ({gap:.2f} s silent): {what} (link_behaviour {behaviour})"
        missions.emit("link_lost", why, user)
        if missions.active:
            # Stopped and waiting for the operator: the mission is kept, paused, to resume.
            missions.pause(f"operator link lost ({gap:.2f} s silent): stopped, waiting for the operator")
            missions.publish()

    def _retreat(self, missions: Missions, owner: Owner, why: str) -> bool:
        """Start the retreat along the trail, if there is a way back and the pose means
        something (localized); True when it started."""
        rt = self._rt
        if not rt.localization.localized:
            return False
        pose = rt.mapper.pose
        path = self._link.retreat_path()
        back = [xy for xy in path or () if math.hypot(xy[0] - pose.x_m, xy[1] - pose.y_m) > NEAR_M]
        if not back:
            return False
        message = (
            f"{why}: retreating {len(back)} trail points to the last good-link place "
            f"({back[-1][0]:.2f}, {back[-1][1]:.2f})"
        )
        missions.emit("link_retreat", message, owner.user or None)
        missions.start_retreat(owner, [Goal(x, y) for x, y in back])
        self.retreating = True
        return True

    def socket_gone(self, missions: Missions, client_id: str, user: str) -> bool:
        """The lease holder's socket closed. True when the server keeps the lease for a
        retreat (the caller then skips the operator-lost stop); see the module docstring."""
        rt = self._rt
        if self._behaviour != "retreat" or not rt.lease.holds(client_id):
            return False
        st = rt.safety_state
        moving = missions.active or st.linear_mps != 0.0 or st.angular_radps != 0.0
        if not self.retreating:
            # Closed with nothing heard missing first (the connection dropped outright).
            if not (moving and self._retreat(missions, Owner(client_id, user), "operator socket closed")):
                return False
        elif not missions.active:
            return False
        server_user = f"retreat ({user})"
        rt.lease.hand_over(
            client_id,
            RETREAT_HOLDER,
            server_user,
            f"{user} disconnected during the retreat: the server holds control until the retreat "
            "ends or an operator takes over",
        )
        self._holder_seen = RETREAT_HOLDER
        self._lost = True
        missions.change_owner(Owner(RETREAT_HOLDER, server_user))
        return True

    def operator_heard(self, missions: Missions, user: str) -> None:
        """A message from an operator's console while the server holds the lease: the link is
        back. The retreat stops, the lease is free, the robot waits for the operator."""
        if self._rt.lease.holder != RETREAT_HOLDER:
            return
        self._lost = False
        missions.emit(
            "link_back", f"operator link back ({user}): retreat stopped, waiting for the operator", user
        )
        missions.cancel("link back during the retreat: stopped, waiting for the operator")
        self.release()

    def release(self) -> None:
        """Give up the server's retreat lease (no-op when it does not hold it)."""
        rt = self._rt
        if rt.lease.holder == RETREAT_HOLDER:
            rt.lease.release(RETREAT_HOLDER)
            rt.publish_lease()

    def back(self, missions: Missions) -> None:
        """The holder was heard again after a loss."""
        self._lost = False
        user = self._rt.lease.holder_user
        if self.retreating and missions.active:
            missions.emit("link_back", "operator link back: retreat stopped, waiting for the operator", user)
            missions.cancel("link back during the retreat: stopped, waiting for the operator")
        else:
            missions.emit("link_back", "operator link back", user)
