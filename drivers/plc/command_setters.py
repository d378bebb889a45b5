"""The PLC command setters shared by everything that takes PLC commands.

:class:`PlcCommandSetters` turns the arm, camera and enable calls into a new
:class:`~drivers.plc.messages.PlcCommands` and hands it to ``_set``; the real driver
(``drivers.plc.driver.PlcDriver``) writes it to the bus, the in-process sim feed
(``server.devices.simfeed.SimPlc``) applies it to the PLC model. Track setpoints are not
here: each side checks and records them its own way.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

from drivers.plc.messages import PlcCommands


class PlcCommandSetters:
    """Mixin: ``_commands_now()`` gives the current commands, ``_set(cmds)`` takes new ones."""

    if TYPE_CHECKING:  # defined by each class that mixes this in

        def _commands_now(self) -> PlcCommands: ...

        def _set(self, cmds: PlcCommands) -> None: ...

    def set_arms(
        self,
        front_target_rad: float | None,
        rear_target_rad: float | None,
        front_jog: int = 0,
        rear_jog: int = 0,
    ) -> None:
        """Arm commands: a target angle (None = no target) and/or a jog direction -1/0/+1."""
        self._set(
            replace(
                self._commands_now(),
                front_arm_target_rad=front_target_rad,
                rear_arm_target_rad=rear_target_rad,
                front_arm_jog=front_jog,
                rear_arm_jog=rear_jog,
            )
        )

    def set_camera(self, n: int) -> None:
        """Select camera 1..3."""
        self._set(replace(self._commands_now(), camera=n))

    def set_enabled(self, enabled: bool) -> None:
        """Drive enable; False stops tracks and arms in the PLC."""
        self._set(replace(self._commands_now(), enabled=enabled))
