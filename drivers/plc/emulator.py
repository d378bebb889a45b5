"""PLC bus emulator: a real pymodbus RTU server with the documented register map.

The pymodbus server (RTU framing) listens on loopback TCP; a relay
(:mod:`drivers.io.nullmodem`) exposes it on a pty or on a public ``socket://`` port. A step
task at ``step_hz`` reads the holding registers, applies the PLC-side safety logic, calls
``model.step(commands, dt_s)`` and writes the telemetry into the input registers.

Safety logic of the emulated PLCs (what the real PLC program must do too; see
docs/plc-registers.md) is :class:`drivers.plc.safety_logic.PlcSafetyLogic`: the heartbeat
watchdog (tracks stop, arm jogs 0 and arms hold on heartbeat loss), the e-stop latch and
the enable bit.

Fault hooks for the simulator and tests: ``stall()``/``resume()`` (stop answering
entirely, requests are lost) and ``set_absent(unit)`` (one PLC stops answering).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from types import TracebackType
from typing import Any, Protocol

from drivers.io.nullmodem import PtyRelay, TcpRelay
from drivers.link_health import stop_task
from drivers.plc.gps import GpsFix
from drivers.plc.infrared import AdcConfig, distance_to_volts
from drivers.plc.messages import (
    PlcCommands,
    PlcStatus,
    PlcTelemetry,
    RegisterImage,
    decode_commands,
    encode_telemetry,
)
from drivers.plc.registers import COMMAND_FIELDS, PlcRegisterMap
from drivers.plc.safety_logic import PlcSafetyLogic

FC_HOLDING = 3
FC_INPUT = 4


class PlcModel(Protocol):
    """The machine behind the PLCs (motors, encoders, arms, sensors)."""

    def step(self, commands: PlcCommands, dt_s: float) -> PlcTelemetry:
        """Advance by ``dt_s`` under ``commands`` (already gated by watchdog/e-stop)."""
        ...


@dataclass
class IntegratingModel:
    """Default model: tracks follow setpoints instantly, encoders integrate distance.

    Attributes:
        counts_per_m: encoder counts per metre of track travel.
        left_count, right_count: current counts (uint32, wrap).
        arm_rate_rad_s: arm speed toward a target or while jogging.
        ir_distances_m: distance each infrared sensor sees (default: nothing within 1 m).
        adc: A/D converter of the infrared ring.
        gps: the fix PLC4 reports, or None.
        clock: stamps the telemetry.
    """

    counts_per_m: float = 2000.0
    left_count: int = 0
    right_count: int = 0
    arm_rate_rad_s: float = math.radians(30.0)
    front_arm_rad: float = 0.0
    rear_arm_rad: float = 0.0
    ir_distances_m: tuple[float, ...] = (1.0,) * 8
    adc: AdcConfig = field(default_factory=AdcConfig)
    gps: GpsFix | None = None
    faults: int = 0
    clock: Callable[[], int] = time.monotonic_ns

    def __post_init__(self) -> None:
        self._frac_left = 0.0
        self._frac_right = 0.0

    def _arm(self, angle: float, target: float | None, jog: int, dt_s: float) -> float:
        step = self.arm_rate_rad_s * dt_s
        if target is not None:
            return angle + max(-step, min(step, target - angle))
        return angle + jog * step

    def step(self, commands: PlcCommands, dt_s: float) -> PlcTelemetry:
        """Integrate ``dt_s`` seconds."""
        self._frac_left += commands.left_speed_mps * dt_s * self.counts_per_m
        self._frac_right += commands.right_speed_mps * dt_s * self.counts_per_m
        whole_l, whole_r = math.trunc(self._frac_left), math.trunc(self._frac_right)
        self._frac_left -= whole_l
        self._frac_right -= whole_r
        self.left_count = (self.left_count + whole_l) & 0xFFFFFFFF
        self.right_count = (self.right_count + whole_r) & 0xFFFFFFFF
        self.front_arm_rad = self._arm(
            self.front_arm_rad, commands.front_arm_target_rad, commands.front_arm_jog, dt_s
        )
        self.rear_arm_rad = self._arm(
            self.rear_arm_rad, commands.rear_arm_target_rad, commands.rear_arm_jog, dt_s
        )
        ir = tuple(self.adc.volts_to_counts(distance_to_volts(d)) for d in self.ir_distances_m)
        status = 0
        if commands.left_speed_mps or commands.right_speed_mps:
            status |= PlcStatus.TRACKS_MOVING
        if self.gps is not None and self.gps.valid:
            status |= PlcStatus.GPS_FIX
        return PlcTelemetry(
            host_stamp_ns=self.clock(),
            left_count=self.left_count,
            right_count=self.right_count,
            left_speed_mps=commands.left_speed_mps,
            right_speed_mps=commands.right_speed_mps,
            front_arm_rad=self.front_arm_rad,
            rear_arm_rad=self.rear_arm_rad,
            ir_counts=ir,
            camera=commands.camera,
            status=int(status),
            faults=self.faults,
            gps=self.gps,
        )


class PlcEmulator:
    """PLC1..PLC4 on one emulated line.

    Args:
        register_map: the map to serve.
        model: the machine; default :class:`IntegratingModel` sized to the map.
        clock: ns clock for the watchdog and ``dt_s``.
        step_hz: how often the model is stepped.
        nmea_text: callable giving the sentence PLC4 forwards (``gps = "nmea"`` maps).
    """

    def __init__(
        self,
        register_map: PlcRegisterMap,
        model: PlcModel | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        step_hz: float = 50.0,
        nmea_text: Callable[[], str] | None = None,
    ) -> None:
        self.map = register_map
        self.model: PlcModel = model or IntegratingModel(
            ir_distances_m=(1.0,) * register_map.ir_count, adc=register_map.adc, clock=clock
        )
        self.clock = clock
        self.step_period_s = 1.0 / step_hz
        self.nmea_text = nmea_text
        self.absent_units: set[int] = set()
        self.steps = 0
        #: why the last model output could not be written, or None
        self.last_error: str | None = None
        self._commands = PlcCommands()
        self._telemetry: PlcTelemetry | None = None
        self._server: Any = None
        self._relay: PtyRelay | TcpRelay | None = None
        self._task: asyncio.Task[None] | None = None
        self.logic = PlcSafetyLogic(register_map.watchdog_timeout_ms, clock)
        self.url = ""

    @property
    def watchdog_tripped(self) -> bool:
        """The PLC's heartbeat watchdog has stopped tracks and arms."""
        return self.logic.watchdog_tripped

    @property
    def estop_latched(self) -> bool:
        """The e-stop bit was seen and not yet cleared by a disable."""
        return self.logic.estop_latched

    # --- hooks --------------------------------------------------------------------------

    def commands(self) -> PlcCommands:
        """The latest commands as written by the PC (before watchdog/e-stop gating)."""
        return self._commands

    def telemetry(self) -> PlcTelemetry | None:
        """The latest telemetry written to the input registers."""
        return self._telemetry

    def stall(self) -> None:
        """Stop answering (requests and replies are lost) until :meth:`resume`."""
        assert self._relay is not None, "start() the emulator first"
        self._relay.stalled = True

    def resume(self) -> None:
        """Answer again."""
        assert self._relay is not None, "start() the emulator first"
        self._relay.stalled = False

    def set_tap(self, tap: Callable[[str, bytes], bytes | None] | None) -> None:
        """See (and optionally replace) every byte on the line: ``tap(direction, data)``.

        ``direction`` is ``to_device`` or ``from_device``; returning bytes relays those
        instead, which is how tests inject line noise.
        """
        assert self._relay is not None, "start() the emulator first"
        self._relay.tap = tap

    def set_absent(self, unit: int, absent: bool = True) -> None:
        """Make one unit (e.g. 4, the optional GPS PLC) stop answering."""
        if absent:
            self.absent_units.add(unit)
        else:
            self.absent_units.discard(unit)

    # --- lifecycle ----------------------------------------------------------------------

    def _devices(self) -> list[object]:
        from pymodbus.simulator import DataType, SimData, SimDevice

        sizes: dict[int, list[int]] = {}
        for table, refs in ((0, self.map.commands), (1, self.map.telemetry)):
            for name, ref in refs.items():
                end = ref.address + self.map.words(name)
                sizes.setdefault(ref.unit, [0, 0])
                sizes[ref.unit][table] = max(sizes[ref.unit][table], end)
        devices: list[object] = []
        for unit, (hr, ir) in sorted(sizes.items()):
            bits = [SimData(0, count=16, datatype=DataType.BITS)]
            blocks = (
                bits,
                [SimData(0, count=16, datatype=DataType.BITS)],
                [SimData(0, count=max(hr, 1), values=0, datatype=DataType.REGISTERS)],
                [SimData(0, count=max(ir, 1), values=0, datatype=DataType.REGISTERS)],
            )
            devices.append(SimDevice(unit, simdata=blocks))
        return devices

    def _trace(self, sending: bool, data: bytes) -> bytes:
        if sending and data and data[0] in self.absent_units:
            return b""  # an absent PLC behind PLC1 simply never answers
        return data

    async def start(self, pty: bool = True, listen: str | None = None) -> str:
        """Start the server, the relay and the step task; returns where clients connect.

        Args:
            pty: expose on a new pty (default) ...
            listen: ... or on ``tcp://HOST:PORT`` / ``socket://HOST:PORT`` (port 0 = any).
        """
        from pymodbus import FramerType
        from pymodbus.server import ModbusTcpServer

        # pymodbus logs every client disconnect and unknown unit at ERROR; that is our
        # fault injection working, not a problem worth a traceback on the console.
        logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
        server = ModbusTcpServer(
            self._devices(),  # type: ignore[arg-type]
            framer=FramerType.RTU,
            address=("127.0.0.1", 0),
            trace_packet=self._trace,
        )
        await server.serve_forever(background=True)
        self._server = server
        sockets: Any = getattr(server.transport, "sockets", None)  # an asyncio.Server
        port = int(sockets[0].getsockname()[1])
        await self._write_telemetry(self.model.step(self.logic.gate(PlcCommands()), 0.0))
        if listen is not None:
            from drivers.io.emulator_host import parse_listen

            host, public = parse_listen(listen)
            tcp = TcpRelay("127.0.0.1", port, host, public)
            await tcp.start()
            self._relay, self.url = tcp, tcp.url
        else:
            relay = PtyRelay("127.0.0.1", port)
            await relay.start()
            self._relay, self.url = relay, relay.path
        self._task = asyncio.create_task(self._run(), name="plc emulator")
        return self.url

    async def close(self) -> None:
        """Stop everything."""
        if self._task is not None:
            await stop_task(self._task)
            self._task = None
        if self._relay is not None:
            await self._relay.close()
            self._relay = None
        if self._server is not None:
            await self._server.shutdown()
            self._server = None

    async def __aenter__(self) -> PlcEmulator:
        if not self.url:
            await self.start()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    # --- the PLC scan cycle -------------------------------------------------------------

    async def read_holding_commands(self) -> PlcCommands:
        """Decode the holding registers as they are right now (what the PC has written)."""
        server = self._server
        image: RegisterImage = {}
        for unit, start, count in self.map.read_spans(COMMAND_FIELDS, table="commands"):
            values = await server.async_getValues(unit, FC_HOLDING, start, count)
            image.update({(unit, start + i): int(v) for i, v in enumerate(values)})
        return decode_commands(self.map, image)

    async def _write_telemetry(self, t: PlcTelemetry) -> None:
        server = self._server
        status = t.status & ~int(PlcStatus.ENABLED | PlcStatus.ESTOP | PlcStatus.WATCHDOG_TRIPPED)
        if self._commands.enabled and not self.estop_latched:
            status |= PlcStatus.ENABLED
        if self.estop_latched:
            status |= PlcStatus.ESTOP
        if self.watchdog_tripped:
            status |= PlcStatus.WATCHDOG_TRIPPED
        t = replace(t, status=int(status))
        self._telemetry = t
        text = self.nmea_text() if self.nmea_text is not None else ""
        image = encode_telemetry(self.map, t, text)
        by_unit: dict[int, dict[int, int]] = {}
        for (unit, address), value in image.items():
            by_unit.setdefault(unit, {})[address] = value
        for unit, regs in by_unit.items():
            start = min(regs)
            values = [regs.get(a, 0) for a in range(start, max(regs) + 1)]
            await server.async_setValues(unit, FC_INPUT, start, values)

    async def _run(self) -> None:
        last = self.clock()
        while True:
            await asyncio.sleep(self.step_period_s)
            now = self.clock()
            dt_s = max(0.0, (now - last) / 1e9)
            last = now
            try:
                self._commands = await self.read_holding_commands()
            except ValueError:
                continue  # a junk register value: keep the previous commands
            telemetry = self.model.step(self.logic.gate(self._commands), dt_s)
            try:
                await self._write_telemetry(telemetry)
            except ValueError as exc:
                # The model produced something the registers cannot carry (e.g. a speed
                # beyond 32.767 m/s): keep serving the last good values and say why.
                self.last_error = f"telemetry not written: {exc}"
                continue
            self.steps += 1
