"""The simulated machine behind the PLCs: ``drivers.plc.emulator.PlcModel`` over a Simulation.

The PLC emulator calls ``step(commands, dt_s)`` from its own scan cycle with commands already
gated by the PLC's watchdog and e-stop logic. This model passes them to the simulated robot
and reports the robot's state as telemetry; it does not advance physics itself (the
simulation's own fixed-rate loop does), so the PLC scan rate never changes the motion.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from drivers.plc.gps import GpsFix
from drivers.plc.infrared import AdcConfig
from drivers.plc.messages import PlcCommands, PlcStatus, PlcTelemetry
from sim.simulation import Simulation

#: Arm targets within this of the angle count as reached (status ARMS_AT_TARGET).
ARM_AT_TARGET_RAD = math.radians(0.5)


class SimPlcModel:
    """Commands in, telemetry out, for ``PlcEmulator(register_map, model=SimPlcModel(...))``.

    Arm jogging moves the arm toward its limit in the jog direction while the jog lasts;
    with neither target nor jog the arm holds where it is.

    Args:
        sim: the simulated robot.
        adc: the PLC's A/D converter for the infrared ring (the register map's).
        ir_count: A/D registers of the ring (the register map's); sensors beyond the
            simulated ones read as seeing nothing.
        clock: stamps the telemetry (the emulator's clock).
    """

    def __init__(self, sim: Simulation, adc: AdcConfig, ir_count: int, clock: Callable[[], int]) -> None:
        self.sim = sim
        self.adc = adc
        self.ir_count = ir_count
        self.clock = clock
        self.last_commands = PlcCommands()
        #: the ``faults`` word the PLCs report (a fault hook for tests: ``PlcFault`` bits)
        self.faults = 0
        self._front_target = 0.0
        self._rear_target = 0.0

    def _arm_target(self, current: float, target: float | None, jog: int) -> float:
        arms = self.sim.config.arms
        if target is not None:
            return target
        if jog > 0:
            return arms.max_rad
        if jog < 0:
            return arms.min_rad
        return current

    def step(self, commands: PlcCommands, dt_s: float) -> PlcTelemetry:
        """Apply ``commands`` to the robot and report its state (``dt_s`` is unused: the
        simulation keeps its own time)."""
        del dt_s
        self.apply(commands)
        return self.telemetry()

    def apply(self, commands: PlcCommands) -> None:
        """Pass track and arm commands to the robot (no telemetry: cheap)."""
        self.last_commands = commands
        if commands.camera in (1, 2, 3):  # PLC1's video switch follows the register
            self.sim.video_switch = commands.camera
        robot = self.sim.robot
        self.sim.command_tracks(commands.left_speed_mps, commands.right_speed_mps)
        self._front_target = self._arm_target(
            robot.front_arm_rad, commands.front_arm_target_rad, commands.front_arm_jog
        )
        self._rear_target = self._arm_target(
            robot.rear_arm_rad, commands.rear_arm_target_rad, commands.rear_arm_jog
        )
        self.sim.command_arms(self._front_target, self._rear_target)

    def telemetry(self) -> PlcTelemetry:
        """The robot's state as the PLCs report it now."""
        commands = self.last_commands
        robot = self.sim.robot
        front, rear = self._front_target, self._rear_target
        now = self.clock()
        left, right = self.sim.encoder_counts()
        volts = self.sim.infrared_volts()[: self.ir_count]
        volts += [0.0] * (self.ir_count - len(volts))
        ir = tuple(self.adc.volts_to_counts(v) for v in volts)
        fix = self.sim.gps_fix()
        gps = None if fix is None else GpsFix(now, fix[0], fix[1], True, 1, 7, source="registers")
        status = PlcStatus(0)
        if robot.left_speed_mps or robot.right_speed_mps:
            status |= PlcStatus.TRACKS_MOVING
        if gps is not None:
            status |= PlcStatus.GPS_FIX
        if (
            abs(robot.front_arm_rad - front) < ARM_AT_TARGET_RAD
            and abs(robot.rear_arm_rad - rear) < ARM_AT_TARGET_RAD
        ):
            status |= PlcStatus.ARMS_AT_TARGET
        return PlcTelemetry(
            host_stamp_ns=now,
            left_count=left % 2**32,
            right_count=right % 2**32,
            left_speed_mps=robot.left_speed_mps,
            right_speed_mps=robot.right_speed_mps,
            front_arm_rad=robot.front_arm_rad,
            rear_arm_rad=robot.rear_arm_rad,
            ir_counts=ir,
            camera=commands.camera,
            status=int(status),
            faults=self.faults,
            gps=gps,
        )
