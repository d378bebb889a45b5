"""The PLC program's own safety duties, sans-I/O (documented in docs/plc-registers.md).

Both simulated PLCs use this one implementation: the bus emulator
(:mod:`drivers.plc.emulator`) on every scan cycle, and the server's direct sim feed
(``server.devices.simfeed``) on every step. :meth:`PlcSafetyLogic.gate` takes the commands
as the PC wrote them and returns what the motors and arm actuators actually get:

* **Watchdog** (PLC2): if ``heartbeat`` has not changed for ``watchdog_timeout_ms`` the
  watchdog trips: the tracks stop, the arm jogs go to 0 and the arms hold where they are
  (no target, no jog: a jog sitting in the register would otherwise drive the arm to its
  end stop after the PC is gone). ``WATCHDOG_TRIPPED`` is set. It re-arms only when the
  heartbeat moves again *and* both track setpoints and both jogs are zero, so a link that
  comes back never restarts motion on a stale setpoint. At power-up the watchdog is tripped.
* **E-stop**: the ``ESTOP`` control bit stops tracks and arms and latches until the control
  word is written with both ``ENABLE`` and ``ESTOP`` clear.
* **Enable**: without ``ENABLE`` nothing moves.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from drivers.plc.messages import PlcCommands


class PlcSafetyLogic:
    """Watchdog, e-stop latch and enable, as the PLC program applies them.

    Args:
        watchdog_timeout_ms: the heartbeat must change within this time.
        clock: monotonic ns clock.
    """

    def __init__(self, watchdog_timeout_ms: int, clock: Callable[[], int]) -> None:
        self.watchdog_timeout_ns = watchdog_timeout_ms * 1_000_000
        self.clock = clock
        self.watchdog_tripped = True
        self.estop_latched = False
        self._last_heartbeat: int | None = None
        self._heartbeat_ns = 0

    def gate(self, cmds: PlcCommands) -> PlcCommands:
        """What the motors actually get after the PLC's own safety logic."""
        now = self.clock()
        if cmds.heartbeat != self._last_heartbeat:
            if self._last_heartbeat is not None and _at_rest(cmds):
                self.watchdog_tripped = False  # re-arm: live heartbeat and nothing commanded to move
            self._last_heartbeat = cmds.heartbeat
            self._heartbeat_ns = now
        elif now - self._heartbeat_ns > self.watchdog_timeout_ns:
            self.watchdog_tripped = True
        if cmds.estop:
            self.estop_latched = True
        elif not cmds.enabled:
            self.estop_latched = False
        stopped = PlcCommands(camera=cmds.camera, heartbeat=cmds.heartbeat, enabled=cmds.enabled)
        if self.estop_latched or not cmds.enabled:
            return replace(stopped, estop=cmds.estop)
        if self.watchdog_tripped:
            return replace(stopped, estop=cmds.estop)
        return cmds


def _at_rest(cmds: PlcCommands) -> bool:
    return (
        cmds.left_speed_mps == 0
        and cmds.right_speed_mps == 0
        and cmds.front_arm_jog == 0
        and cmds.rear_arm_jog == 0
    )
