"""The control path's state: the safety supervisor, the PLC output and what the console is
told about them. Everything here runs on the control thread (``server.control.control_loop``).

:class:`ControlCore` is single-threaded and sans-thread: the control loop calls it, and unit
tests call it directly (``ControlLoop`` runs everything inline until it is started). Nothing
here touches the hub, the lease or the event log; what the main loop must learn is handed to
``to_main`` (the control loop makes that a ``call_soon_threadsafe`` onto the main loop).

Order of one step (a command, a sensor update or a tick): the supervisor decides; the PLC
output is set (the PLC driver sends it between polls as soon as the control loop is free);
then :meth:`flush` runs the event hooks (the e-stop latch is written and fsynced there,
``server.control.estop_store``) and only then hands the events and the ``SafetyState`` to the
main loop. So the tracks stop first, the latch is stored second, and the console hears of it
last.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from server.control.ports import PlcOutput
from server.control.safety import (
    ArmCommand,
    SafetyConfig,
    SafetyEvent,
    SafetyState,
    SafetySupervisor,
    TrackCommand,
)
from server.stream import protocol as p

log = logging.getLogger("amr.control")

#: Hands ``fn(*args)`` to the main loop (inline when there is no control thread).
ToMain = Callable[..., None]


@dataclass(frozen=True, slots=True)
class ControlSnapshot:
    """What the main loop may read of the control path at any time (replaced whole, never
    mutated, so a reader on another thread sees one consistent step)."""

    safety: SafetyState
    command: TrackCommand
    plc_attached: bool


class ControlCore:
    """The supervisor and the PLC output, driven only from the control thread.

    Args:
        safety_config: the supervisor's limits.
        clock: monotonic ns clock (shared with the supervisor).
        on_event: receives every safety event on the main loop (log, history, hub).
        publish: ``publish(topic, encoded)`` on the main loop (the hub's latest-value topics).
    """

    def __init__(
        self,
        safety_config: SafetyConfig,
        clock: Callable[[], int],
        on_event: Callable[[SafetyEvent], None],
        publish: Callable[[str, str], None],
    ) -> None:
        self._clock = clock
        self.safety = SafetySupervisor(safety_config, clock, self)
        self.plc: PlcOutput | None = None
        self._on_event = on_event
        self._publish = publish
        #: Hands work to the main loop; the control loop replaces it once it runs.
        self.to_main: ToMain = _inline
        #: Run on the control thread for every safety event, before anyone is told of it.
        self.event_hooks: list[Callable[[SafetyEvent], None]] = []
        self._pending: list[SafetyEvent] = []
        # The PLC re-arms its watchdog only on a live heartbeat at standstill, so after the
        # heartbeat (re)starts the setpoints stay zero for two PLC poll periods, and for as
        # long as the PLC's telemetry still reports its watchdog tripped.
        self.rearm_hold_ns = 100_000_000
        self._heartbeat_since_ns: int | None = None
        self._plc_faults: set[str] = set()
        self._plc_watchdog_tripped = False
        self._last_cmd = TrackCommand(0.0, 0.0, False, True)
        self._last_safety: p.SafetyState | None = None
        self.snapshot = ControlSnapshot(self.safety.state, self._last_cmd, False)
        self.steps = 0

    # ------------------------------------------------------------------ supervisor listener
    def on_safety_event(self, event: SafetyEvent) -> None:
        """The supervisor's listener: kept until :meth:`flush` (after the PLC was told)."""
        self._pending.append(event)

    # ------------------------------------------------------------------ PLC
    def attach_plc(self, plc: PlcOutput | None) -> None:
        self.plc = plc
        self._snap()

    def actuate(self) -> None:
        """Tick the supervisor and write its output to the PLC."""
        self.apply_tracks(self.safety.tick())

    def apply_tracks(self, cmd: TrackCommand) -> None:
        """Write one supervisor output (tracks, arms, heartbeat, enable) to the PLC."""
        now = self._clock()
        if not cmd.heartbeat:
            self._heartbeat_since_ns = None
        elif self._heartbeat_since_ns is None:
            self._heartbeat_since_ns = now
        rearming = (
            self._heartbeat_since_ns is not None and now - self._heartbeat_since_ns < self.rearm_hold_ns
        )
        # While the PLC reports its own watchdog tripped it re-arms only on a live heartbeat
        # with nothing commanded to move, so hold still until it says it has re-armed.
        if rearming or (cmd.heartbeat and self._plc_watchdog_tripped):
            cmd = TrackCommand(0.0, 0.0, cmd.heartbeat, cmd.enabled, _held(cmd.arms))
        self._last_cmd = cmd
        plc = self.plc
        if plc is None:
            return
        plc.set_enabled(cmd.enabled)
        plc.set_heartbeat(cmd.heartbeat)
        try:
            plc.set_tracks(cmd.left_mps, cmd.right_mps)
        except ValueError as exc:  # beyond what the PLC registers carry: stop instead
            log.error("track command refused by the PLC driver: %s", exc)
            plc.set_tracks(0.0, 0.0)
        a = cmd.arms
        try:
            plc.set_arms(a.front_target_rad, a.rear_target_rad, a.front_jog, a.rear_jog)
        except ValueError as exc:  # the supervisor validated it; a driver limit refused it
            log.error("arm command refused by the PLC driver: %s", exc)
            plc.set_arms(None, None, 0, 0)

    def set_camera(self, n: int) -> str | None:
        """Switch the video camera (a holder's command); refused while e-stopped."""
        if self.safety.state.estop:
            return "e-stop latched"
        if self.plc is None:
            return "the PLC is not connected"
        self.plc.set_camera(n)
        return None

    # ------------------------------------------------------------------ commands
    # Each returns a refusal reason or None. The supervisor decides, then the PLC is told at
    # once (no waiting for the next tick). Every command source (the teleop websocket, the
    # autonomy) calls these through ``ControlLoop.submit`` only.
    def drive(
        self, holder_ok: bool, seq: int, deadman: bool, linear_mps: float, angular_radps: float, user: str
    ) -> str | None:
        reason = self.safety.drive(holder_ok, seq, deadman, linear_mps, angular_radps, user)
        self.actuate()
        return reason

    def arms(
        self,
        holder_ok: bool,
        front_target_rad: float | None,
        rear_target_rad: float | None,
        front_jog: int,
        rear_jog: int,
        user: str,
    ) -> str | None:
        reason = self.safety.arms(holder_ok, front_target_rad, rear_target_rad, front_jog, rear_jog, user)
        self.actuate()
        return reason

    def estop(self, user: str | None, reason: str) -> str | None:
        """Latch the e-stop (anyone may) and stop at once."""
        self.safety.estop(user, reason)
        self.actuate()
        return None

    def reset_estop(self, user: str, role: str) -> str | None:
        reason = self.safety.reset_estop(user, role)
        self.actuate()
        return reason

    def operator_lost(self, user: str) -> str | None:
        """The holder's socket closed, its tab was hidden, it gave the lease up or lost it."""
        self.safety.on_operator_lost(user)
        self.actuate()
        return None

    def lease_change(self) -> str | None:
        """A new holder where there was none: start stopped and disarmed."""
        self.safety.on_lease_change()
        self.actuate()
        return None

    def stair_mode(self, on: bool, user: str) -> str | None:
        return self.safety.set_stair_mode(on, user)

    def shutdown(self) -> str | None:
        """The server stops: e-stop (not stored: the app removes the store's hook first)."""
        self.safety.estop(None, "server shutting down")
        self.actuate()
        return None

    # ------------------------------------------------------------------ sensors
    def on_plc_telemetry(
        self,
        ir_distances_m: Sequence[float | None],
        ir_bearings_rad: Sequence[float],
        arm_angles_rad: tuple[float, float],
        safety_faults: Sequence[str],
        plc_watchdog_tripped: bool,
    ) -> None:
        """The guards' part of one PLC poll: infrared, arm angles, PLC faults."""
        self.safety.on_ir(ir_distances_m, ir_bearings_rad)
        self.safety.on_arm_angles(*arm_angles_rad)
        reported = set(safety_faults)
        for name in sorted(reported | self._plc_faults):
            self.safety.on_device_fault(f"plc {name}", name in reported)
        self._plc_faults = reported
        self._plc_watchdog_tripped = plc_watchdog_tripped

    # ------------------------------------------------------------------ publishing
    def step(self) -> None:
        """One control tick: actuate, then flush (the control loop runs it at ``control_hz``)."""
        self.steps += 1
        self.actuate()
        self.flush()

    def flush(self, force: bool = False) -> None:
        """Run the event hooks, then hand the events and a changed ``SafetyState`` to the
        main loop, and refresh the snapshot."""
        pending, self._pending = self._pending, []
        for event in pending:
            for hook in list(self.event_hooks):
                try:
                    hook(event)
                except Exception:  # a hook's bug must not lose the event or stop the control path
                    log.exception("safety event hook failed")
            self.to_main(self._on_event, event)
        msg = self.safety_message()
        if force or msg != self._last_safety:
            self._last_safety = msg
            self.to_main(self._publish, "SafetyState", p.encode_json(msg))
        self._snap()

    def safety_message(self) -> p.SafetyState:
        st = self.safety.state
        cfg = self.safety.config
        return p.SafetyState(
            estop=st.estop,
            reasons=st.reasons,
            stair_mode=st.stair_mode,
            max_linear_mps=st.max_linear_mps,
            max_angular_radps=st.max_angular_radps,
            watchdog_s=cfg.watchdog_s,
            ir_stop_distance_m=cfg.ir_stop_distance_m,
            pitch_limit_rad=st.pitch_limit_rad,
            roll_limit_rad=st.roll_limit_rad,
        )

    def _snap(self) -> None:
        self.snapshot = ControlSnapshot(self.safety.state, self._last_cmd, self.plc is not None)


def _inline(fn: Callable[..., None], *args: object) -> None:
    fn(*args)


def _held(arms: ArmCommand) -> ArmCommand:
    return arms if not arms.moving else ArmCommand()
