"""The arm rules of the safety supervisor: target validation and the tip-margin rule.

Pure functions over angles; :class:`server.control.safety.SafetySupervisor` applies them.

Tip-margin rule: an arm lying flat (0 rad, in line with the tracks) gives the robot its
longest footprint and its lowest centre of mass; every degree away from flat, up or down,
shortens the support base on that end and lifts mass. So while pitch or roll is past the
*warning* limit (within ``tip_warning_margin_rad`` of the tip limit), an arm may only move
toward flat: a jog must point toward 0 from the current angle, and a target must lie
between the current angle and 0 (inclusive). A motion that would move an arm away from flat,
or whose effect cannot be judged (the arm's angle was never reported), is refused. Past
the tip limit itself (the tip alarm) no arm moves at all, like the tracks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from server.control.safety_types import ArmCommand


def check_target(name: str, value: float | None, lo: float, hi: float) -> str | None:
    """None when ``value`` is an acceptable target (or None), else the refusal reason."""
    if value is None:
        return None
    if not math.isfinite(value):
        return f"{name}: must be finite"
    if not lo <= value <= hi:
        return (
            f"{name}: {math.degrees(value):.1f} deg is outside the arm limits "
            f"[{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg"
        )
    return None


def toward_flat(angle_rad: float, target_rad: float | None, jog: int) -> bool:
    """True if this arm motion (target and/or jog) only moves the arm toward flat.

    A motion that does nothing (no target, jog 0) counts as toward flat. ``angle_rad`` NaN
    (never reported) makes every real motion count as away from flat.
    """
    if target_rad is None and jog == 0:
        return True
    if not math.isfinite(angle_rad):
        return False
    if target_rad is not None:  # a target takes precedence over a jog in the PLC
        return abs(target_rad) <= abs(angle_rad) and target_rad * angle_rad >= 0
    return jog * angle_rad < 0


@dataclass(slots=True)
class ArmIntent:
    """What the operator's held arm button asks for (see ``ArmCommand`` for the fields)."""

    front_target_rad: float | None = None
    rear_target_rad: float | None = None
    front_jog: int = 0
    rear_jog: int = 0

    @property
    def moving(self) -> bool:
        return (
            self.front_jog != 0
            or self.rear_jog != 0
            or self.front_target_rad is not None
            or self.rear_target_rad is not None
        )


class ArmState:
    """The arms' side of the supervisor: the operator's intent, the reported angles and the
    hold latched when motion stops (targets at the angles the arms had then)."""

    def __init__(self) -> None:
        self.intent = ArmIntent()
        self.angles = (math.nan, math.nan)
        self._hold = ArmCommand()

    @property
    def moving(self) -> bool:
        return self.intent.moving

    def hold(self) -> None:
        """Stop the arms: jogs 0, targets at the last reported angles (latched once)."""
        if self.intent.moving:
            front, rear = self.angles
            self._hold = ArmCommand(
                front if math.isfinite(front) else None,
                rear if math.isfinite(rear) else None,
                0,
                0,
                moving=False,
            )
        self.intent = ArmIntent()

    def toward_flat(self, intent: ArmIntent) -> bool:
        """Both arms' parts of ``intent`` only move toward flat (the tip-margin rule)."""
        front, rear = self.angles
        return toward_flat(front, intent.front_target_rad, intent.front_jog) and toward_flat(
            rear, intent.rear_target_rad, intent.rear_jog
        )

    def command(self) -> ArmCommand:
        """The arm command now: the intent while moving, else the hold."""
        a = self.intent
        if not a.moving:
            return self._hold
        return ArmCommand(a.front_target_rad, a.rear_target_rad, a.front_jog, a.rear_jog, moving=True)
