"""Compass value types and the one place where device angle conventions become ours.

Our convention (REP-103, as everywhere in the project): body axes x forward, y left, z up.

* ``yaw_rad``: counter-clockwise from the compass zero (magnetic or true north, whatever
  the device references), wrapped to [-pi, pi). A compass heading is clockwise from north,
  so ``yaw_rad = -radians(heading_deg)``: heading 90 deg (facing east) is yaw -pi/2.
* ``pitch_rad``: rotation about y (left); positive = nose **down**. Devices that report
  aviation pitch (nose up positive: HMR3000, Xsens NED) are negated.
* ``roll_rad``: rotation about x (forward); positive = right side down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

CompassFormat = Literal["nmea", "hmr3000", "xsens-mtdata", "xsens-mtdata2"]
COMPASS_FORMATS: tuple[CompassFormat, ...] = ("nmea", "hmr3000", "xsens-mtdata", "xsens-mtdata2")


def wrap_rad(angle_rad: float) -> float:
    """Wrap to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def heading_deg_to_yaw_rad(heading_deg: float) -> float:
    """Compass heading (degrees clockwise from north) -> yaw (radians CCW from north)."""
    return wrap_rad(-math.radians(heading_deg))


def yaw_rad_to_heading_deg(yaw_rad: float) -> float:
    """Yaw (radians CCW from north) -> compass heading in [0, 360) degrees clockwise."""
    heading = (-math.degrees(yaw_rad)) % 360.0
    return 0.0 if heading >= 360.0 else heading


@dataclass(frozen=True, slots=True)
class CompassAttitude:
    """Attitude decoded from one frame, in our convention (module docstring)."""

    yaw_rad: float
    pitch_rad: float
    roll_rad: float


@dataclass(frozen=True, slots=True)
class CompassMsg:
    """One compass/AHRS reading as the driver delivers it.

    ``host_stamp_ns`` is the driver clock when the frame's last byte arrived; the angles
    follow the module docstring's convention.
    """

    host_stamp_ns: int
    yaw_rad: float
    pitch_rad: float
    roll_rad: float


class AttitudeSource(Protocol):
    """What a compass emulator reports: the true attitude at ``now_ns`` in our convention."""

    def attitude(self, now_ns: int) -> tuple[float, float, float]:
        """Return ``(yaw_rad, pitch_rad, roll_rad)``."""
        ...
