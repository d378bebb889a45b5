"""PLC bus driver: Modbus RTU master polling PLC1..PLC4 at ``poll_hz``.

Each poll tick (a fixed-rate schedule):

1. advance the heartbeat counter if the heartbeat is running (``set_heartbeat``);
2. write the always-fresh fields (heartbeat and track setpoints) plus every other command
   field whose value changed since it was last acknowledged, as few
   ``write_registers`` (function 16) as the map allows;
3. read the telemetry spans (function 4), one read per unit, PLC4 only every
   ``gps_poll_divider``-th tick;
4. deliver one :class:`PlcTelemetry` via ``listener.on_telemetry``.

A changed command is written at once between polls (the poll loop wakes up for it), and
every poll re-sends what is due. The
heartbeat is stopped at start: the tracks only move once the safety supervisor starts it,
and the PLC stops them when it stalls (watchdog, docs/plc-registers.md).

Failures: a Modbus exception response faults the link with its code and meaning but keeps
polling (the bus works, the map or a PLC is wrong); one lost or corrupt reply (line noise, a
busy PLC) is counted and retried on the next tick, ``fault_after`` failed polls in a row fault
the link, and after ``reconnect_after`` silent polls in a row (or at once on an I/O
error) the port is closed and reopened with exponential backoff; a port that cannot be
opened faults the link and is retried with backoff.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from drivers.link_health import BackgroundDriver, LinkHealth
from drivers.plc.command_setters import PlcCommandSetters
from drivers.plc.gps import GpsFix, NmeaGpsReader
from drivers.plc.link import (
    DEFAULT_BAUD,
    MODBUS_EXCEPTIONS,
    LinkError,
    ModbusExceptionError,
    register_runs,
    split_url,
)
from drivers.plc.messages import (
    PlcCommands,
    PlcTelemetry,
    RegisterImage,
    decode_gps_registers,
    decode_gps_text,
    decode_telemetry,
    encode_commands,
)
from drivers.plc.registers import GPS_NMEA_FIELDS, GPS_REGISTER_FIELDS, PlcRegisterMap
from drivers.state import DeviceState, LinkState

ALWAYS_WRITTEN = ("heartbeat", "left_speed_mm_s", "right_speed_mm_s")


__all__ = ["DEFAULT_BAUD", "LinkError", "ModbusExceptionError", "PlcDriver", "PlcListener", "split_url"]


class PlcListener:
    """Receives PLC output; override what you need (every method is a no-op)."""

    def on_telemetry(self, telemetry: PlcTelemetry) -> None:
        """One poll's telemetry."""

    def on_state(self, state: DeviceState) -> None:
        """Link health changed (and about once per second)."""


class PlcDriver(BackgroundDriver, PlcCommandSetters):
    """Polls the PLC bus and forwards commands.

    Args:
        url: serial device (``?baud=N``), pty path or ``socket://host:port``.
        register_map: the bus layout.
        listener: receives ``on_telemetry`` and ``on_state``.
        poll_hz: poll rate (>= 20 recommended).
        clock: ns clock for stamps and health.
        timeout_s: per-request answer timeout.
        backoff_min_s, backoff_max_s: reconnect delay range (doubling).
        read_only: never write commands (the probe uses this on a live bus).
        reconnect_after: consecutive polls without an answer before the port is reopened.
        fault_after: consecutive failed polls before the link is reported faulted (a port
            failure faults at once).
    """

    task_name = "plc"

    def __init__(
        self,
        url: str,
        register_map: PlcRegisterMap,
        listener: PlcListener,
        poll_hz: float = 20.0,
        clock: Callable[[], int] = time.monotonic_ns,
        *,
        timeout_s: float = 0.2,
        backoff_min_s: float = 0.05,
        backoff_max_s: float = 2.0,
        read_only: bool = False,
        reconnect_after: int = 3,
        fault_after: int = 2,
    ) -> None:
        if not (math.isfinite(poll_hz) and 0 < poll_hz <= 200):
            raise ValueError(f"poll_hz must be in (0, 200], got {poll_hz}")
        self.port, self.baud = split_url(url)
        self.url = url
        self.map = register_map
        self.listener = listener
        self.period_s = 1.0 / poll_hz
        self.clock = clock
        self.timeout_s = timeout_s
        self.backoff_min_s = backoff_min_s
        self.backoff_max_s = backoff_max_s
        self.read_only = read_only
        self.reconnect_after = reconnect_after
        self.fault_after = max(1, fault_after)
        self._failed_polls = 0
        self._rx = b""
        #: replies that arrived but failed the CRC or framing check
        self.crc_errors = 0
        self.health = LinkHealth("plc", listener, clock)
        self.gps_reader = NmeaGpsReader()
        self.polls = 0
        self.last_telemetry: PlcTelemetry | None = None
        self._commands = PlcCommands()
        self._heartbeat_running = False
        self._written: RegisterImage = {}
        self._gps: GpsFix | None = None
        self._gps_text = ""
        self._client: Any = None
        self._task: asyncio.Task[None] | None = None
        self._delay_s = backoff_min_s
        # Set when a command changes: the poll loop writes it at once instead of waiting
        # for the next poll tick (drive command -> register within a bus transaction).
        self._urgent = asyncio.Event()
        #: write-only transactions sent between polls because a command changed
        self.immediate_writes = 0
        #: single failed polls that were retried without faulting the link
        self.lost_replies = 0

    # --- commands (written at once between polls, and re-sent by every poll) -------------

    @property
    def commands(self) -> PlcCommands:
        """What the driver is commanding now."""
        return self._commands

    def _commands_now(self) -> PlcCommands:
        return self._commands

    def _set(self, cmds: PlcCommands) -> None:
        cmds.check()
        if cmds != self._commands:
            self._urgent.set()
        self._commands = cmds

    def set_tracks(self, left_mps: float, right_mps: float) -> None:
        """Track speed setpoints, forward positive.

        Raises:
            ValueError: non-finite, or beyond ``max_track_speed_mm_s`` (never clamped here;
                limits belong to the safety supervisor).
        """
        limit = self.map.max_track_speed_mm_s / 1000.0
        for name, v in (("left_mps", left_mps), ("right_mps", right_mps)):
            if not (math.isfinite(v) and abs(v) <= limit):
                raise ValueError(f"{name}={v} outside +-{limit} m/s")
        self._set(replace(self._commands, left_speed_mps=left_mps, right_speed_mps=right_mps))

    def set_estop(self, estop: bool) -> None:
        """Assert or release the e-stop bit (the PLC latches it until enable is cleared)."""
        self._set(replace(self._commands, estop=estop))

    def set_heartbeat(self, running: bool) -> None:
        """Run or stop the heartbeat counter (stopped: the PLC watchdog stops the tracks)."""
        self._heartbeat_running = running

    # --- lifecycle ----------------------------------------------------------------------

    @property
    def state(self) -> DeviceState:
        """Current health snapshot."""
        return self.health.snapshot()

    async def _release(self) -> None:
        self._close_client()

    def _close_client(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            client.close()
        self._written.clear()  # after a reconnect every command field is re-sent

    async def connect(self) -> bool:
        """Open the port (``run`` does this itself); False and a fault state when it fails."""
        from pymodbus import FramerType
        from pymodbus.client import AsyncModbusSerialClient

        client = AsyncModbusSerialClient(
            self.port,
            framer=FramerType.RTU,
            baudrate=self.baud,
            timeout=self.timeout_s,
            retries=0,
            reconnect_delay=0,  # we own reconnection (backoff, health reporting)
            trace_packet=self._trace,
        )
        if not await client.connect():
            client.close()
            self.health.set_link(LinkState.FAULTED, f"cannot open {self.url}: port absent or busy")
            return False
        self._client = client
        return True

    async def run(self) -> None:
        """Connect, poll, reconnect; returns only when cancelled."""
        loop = asyncio.get_running_loop()
        while True:
            if self._client is None and not await self.connect():
                await self._backoff()
                continue
            # Let a late reply still in the port's buffer (from before a reopen) arrive now:
            # pymodbus drops received bytes when it sends a request, but an RTU reply carries
            # no transaction id, so one read after the request could be taken for its answer.
            await asyncio.sleep(min(self.period_s, 0.05))
            next_tick = loop.time()
            while self._client is not None:
                try:
                    await self.poll_once()
                except ModbusExceptionError as exc:
                    self.health.set_link(LinkState.FAULTED, str(exc))
                except LinkError as exc:
                    self.health.set_counters(
                        self.crc_errors + self.gps_reader.checksum_errors, self.gps_reader.bad_lines
                    )
                    self._failed_polls += 1
                    if exc.port_failed or self._failed_polls >= self.fault_after:
                        self.health.set_link(LinkState.FAULTED, str(exc))
                    else:
                        self.lost_replies += 1
                    # One lost or corrupted reply (line noise) is retried on the next tick;
                    # a dead port, or several silent polls in a row, reopen the port.
                    if exc.port_failed or self._failed_polls >= self.reconnect_after:
                        self._close_client()
                        break
                else:
                    self._failed_polls = 0
                self.health.tick()
                next_tick += self.period_s
                delay = next_tick - loop.time()
                if delay < -self.period_s:  # fell behind (slow bus): restart the schedule
                    next_tick = loop.time()
                    delay = 0.0
                await self._wait_writing_changes(loop.time() + max(0.0, delay))
            await self._backoff()

    async def _wait_writing_changes(self, deadline: float) -> None:
        """Sleep until ``deadline`` (loop time), writing changed commands as they come."""
        loop = asyncio.get_running_loop()
        while self._client is not None:
            delay = deadline - loop.time()
            if delay <= 0:
                return
            if not self._urgent.is_set():
                try:
                    async with asyncio.timeout(delay):
                        await self._urgent.wait()
                except TimeoutError:
                    return
            self._urgent.clear()
            if self.read_only:
                continue
            try:
                await self._write_due(self._client)
            except (LinkError, ModbusExceptionError) as exc:
                # The next poll retries (and reopens the port if it keeps failing).
                self.health.set_link(LinkState.FAULTED, str(exc))
                return
            self.immediate_writes += 1

    async def _backoff(self) -> None:
        await asyncio.sleep(self._delay_s)
        self._delay_s = min(self.backoff_max_s, self._delay_s * 2)

    # --- one poll -----------------------------------------------------------------------

    def _trace(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            self._rx = data  # pymodbus hands over its whole receive buffer each time
        return data

    async def _call(self, what: str, coro: Any) -> Any:
        from pymodbus.exceptions import ConnectionException, ModbusException

        self._rx = b""
        try:
            result = await coro
        except ConnectionException as exc:
            raise LinkError(f"{what}: connection lost ({exc})", port_failed=True) from exc
        except ModbusException as exc:
            if self._rx:
                # bytes came back but pymodbus found no valid frame in them: bad CRC/framing
                self.crc_errors += 1
                raise LinkError(f"{what}: corrupt reply ({len(self._rx)} bytes, bad CRC or framing)") from exc
            raise LinkError(f"{what}: no answer within {self.timeout_s * 1000:.0f} ms ({exc})") from exc
        except OSError as exc:
            raise LinkError(f"{what}: port failed: {exc}", port_failed=True) from exc
        if result.isError():
            code = getattr(result, "exception_code", None)
            meaning = MODBUS_EXCEPTIONS.get(code or -1, "unknown exception")
            raise ModbusExceptionError(f"{what}: Modbus exception {code} ({meaning})")
        return result

    async def _write_due(self, client: Any, include_always: bool = False) -> list[str]:
        """Write the command registers that changed (plus, on a poll, the ones always sent).

        Returns the refusals (exception replies) so a poll can finish before reporting them;
        raises LinkError for a lost link, and ModbusExceptionError between polls.
        """
        image = encode_commands(self.map, self._commands)
        always = (
            {
                (self.map.commands[n].unit, self.map.commands[n].address + i)
                for n in ALWAYS_WRITTEN
                for i in range(self.map.words(n))
            }
            if include_always
            else set()
        )
        due: dict[int, dict[int, int]] = {}
        for key, value in image.items():
            if key in always or self._written.get(key) != value:
                due.setdefault(key[0], {})[key[1]] = value
        # A PLC that rejects one command (exception reply) must not stop the telemetry or the
        # other commands: collect the refusals, finish the poll, then report them.
        refused: list[str] = []
        for unit, regs in sorted(due.items()):
            for start, values in register_runs(regs):
                what = f"unit {unit} write registers {start}..{start + len(values) - 1}"
                try:
                    await self._call(what, client.write_registers(start, values, device_id=unit))
                except ModbusExceptionError as exc:
                    refused.append(str(exc))
                    continue
                self._written.update({(unit, start + i): v for i, v in enumerate(values)})
        if refused and not include_always:
            raise ModbusExceptionError("; ".join(refused))
        return refused

    async def poll_once(self) -> PlcTelemetry:
        """Write due commands, read telemetry, deliver it (the driver's own loop calls this).

        Raises:
            ModbusExceptionError: a PLC answered with an exception. A refused write is raised
                only after the telemetry of this poll was delivered; a refused read means no
                telemetry this poll.
            LinkError: no answer or a failed port.
        """
        client = self._client
        if client is None:
            raise LinkError(f"{self.url} is not open", port_failed=True)
        if self._heartbeat_running:
            self._commands = replace(self._commands, heartbeat=(self._commands.heartbeat + 1) & 0xFFFF)
        self._urgent.clear()  # this poll writes everything that is due
        refused = [] if self.read_only else await self._write_due(client, include_always=True)

        with_gps = self.map.gps != "none" and self.polls % self.map.gps_poll_divider == 0
        fields = self.map.telemetry_fields(include_gps=with_gps)
        telemetry_image: RegisterImage = {}
        for unit, start, count in self.map.read_spans(fields):
            if self._urgent.is_set() and not self.read_only:
                # A command changed during this poll: send it before the next read, so its
                # latency is one bus transaction, not the rest of the poll.
                self._urgent.clear()
                refused += await self._write_due(client, include_always=True)
                self.immediate_writes += 1
            what = f"unit {unit} read input registers {start}..{start + count - 1}"
            result = await self._call(what, client.read_input_registers(start, count=count, device_id=unit))
            regs = result.registers
            if len(regs) != count:
                raise ModbusExceptionError(f"{what}: got {len(regs)} registers")
            telemetry_image.update({(unit, start + i): int(r) for i, r in enumerate(regs)})
        now = self.clock()
        if with_gps:
            self._update_gps(telemetry_image, now)
        telemetry = decode_telemetry(self.map, telemetry_image, now, self._gps)
        self.polls += 1
        self._delay_s = self.backoff_min_s
        self.health.message(now)
        self.health.set_counters(self.crc_errors + self.gps_reader.checksum_errors, self.gps_reader.bad_lines)
        self.last_telemetry = telemetry
        self.listener.on_telemetry(telemetry)
        if refused:
            raise ModbusExceptionError("; ".join(refused))
        self.health.set_link(LinkState.CONNECTED)
        return telemetry

    def _update_gps(self, image: RegisterImage, now: int) -> None:
        if self.map.gps == "registers" and all(
            (self.map.telemetry[n].unit, self.map.telemetry[n].address) in image for n in GPS_REGISTER_FIELDS
        ):
            try:
                self._gps = decode_gps_registers(self.map, image, now)
            except ValueError as exc:
                self.health.last_error = str(exc)
        elif self.map.gps == "nmea" and all(
            (self.map.telemetry[n].unit, self.map.telemetry[n].address) in image for n in GPS_NMEA_FIELDS
        ):
            text = decode_gps_text(self.map, image)
            if text and text != self._gps_text:
                self._gps_text = text
                fix = self.gps_reader.parse_line(text, now)
                if fix is not None:
                    self._gps = fix
