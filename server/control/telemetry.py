"""What the runtime tells the console about the robot: the latest device values, the
infrared ring as distances for the guard and the display, and the ``Telemetry`` message."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.plc.infrared import AdcConfig, counts_to_reading
from drivers.plc.messages import PlcFault
from server.control.safety import SafetyState, TrackCommand
from server.stream import protocol as p


@dataclass(slots=True)
class LatestTelemetry:
    """The latest device values shown in the console (NaN/empty until first heard)."""

    left_mps: float = math.nan
    right_mps: float = math.nan
    front_arm_rad: float = math.nan
    rear_arm_rad: float = math.nan
    ir: tuple[p.IrDistance, ...] = ()
    pitch_rad: float = math.nan
    roll_rad: float = math.nan
    gps: p.GpsFix | None = None
    camera: int = 1
    plc_faults: tuple[str, ...] = ()


def fault_names(word: int) -> tuple[str, ...]:
    """Names of the PLC fault bits set in ``word``."""
    return tuple(f.name or str(f.value) for f in PlcFault if word & f.value)


#: PLC fault bits that do not affect safe motion (PLC4 only forwards the GPS fix).
NON_SAFETY_FAULTS = PlcFault.PLC4_LINK


def safety_fault_names(word: int) -> tuple[str, ...]:
    """Names of the PLC fault bits in ``word`` that stop the tracks and arms (all but the
    GPS PLC's link)."""
    return fault_names(word & ~int(NON_SAFETY_FAULTS))


def infrared_ring(
    ir_counts: Sequence[int], bearings_rad: Sequence[float], adc: AdcConfig
) -> tuple[tuple[p.IrDistance, ...], list[float | None]]:
    """Turn the PLC's A/D counts into display readings and guard distances.

    Returns one ``IrDistance`` per configured bearing (``unknown`` when the PLC sent no
    value) and the distances for the safety supervisor: None where nothing is in range,
    0.0 for "too near" (an obstacle closer than the sensor can measure).
    """
    shown: list[p.IrDistance] = []
    distances: list[float | None] = []
    for i, bearing in enumerate(bearings_rad):
        counts = ir_counts[i] if i < len(ir_counts) else None
        try:
            reading = counts_to_reading(int(counts), adc) if counts is not None else None
        except ValueError:
            reading = None
        if reading is None:
            shown.append(p.IrDistance(bearing, None, "unknown"))
            distances.append(None)
            continue
        shown.append(p.IrDistance(bearing, reading.distance_m, reading.status))
        distances.append(0.0 if reading.status == "too_near" else reading.distance_m)
    return tuple(shown), distances


def telemetry_message(stamp_ns: int, lat: LatestTelemetry, cmd: TrackCommand, st: SafetyState) -> p.Telemetry:
    """The ``Telemetry`` message from the latest values, the last track command and safety."""
    return p.Telemetry(
        stamp_ns=stamp_ns,
        left_cmd_mps=cmd.left_mps,
        right_cmd_mps=cmd.right_mps,
        left_mps=lat.left_mps,
        right_mps=lat.right_mps,
        front_arm_rad=lat.front_arm_rad,
        rear_arm_rad=lat.rear_arm_rad,
        ir=lat.ir,
        pitch_rad=lat.pitch_rad,
        roll_rad=lat.roll_rad,
        pitch_limit_rad=st.pitch_limit_rad,
        roll_limit_rad=st.roll_limit_rad,
        gps=lat.gps,
        camera=lat.camera,
        stair_mode=st.stair_mode,
        tracks_enabled=cmd.enabled,
        heartbeat=cmd.heartbeat,
        plc_faults=lat.plc_faults,
    )
