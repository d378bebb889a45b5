"""Headless sensor links that go through the devices' bytes (in process, no ptys).

Each sample takes the path it takes on the robot, minus the serial line:

* laser: ``GD0044072503`` into the URG emulator (``drivers.laser.emulator``), its SCIP 2.0
  reply through the driver's parser (``drivers.laser.codec.ScipParser``);
* compass: the compass emulator's streamed frames (``compass_format``) through the driver's
  decoder (``drivers.compass.decoder.CompassDecoder``);
* PLC: at each poll (the ``encoders`` call, 20 Hz) the latest track command is encoded
  into holding registers and decoded as the PLC reads them, and the simulated machine's
  telemetry encoded into input registers and decoded as the driver reads them
  (``drivers.plc.messages``), with the documented register map.

All emulators run on the simulation's virtual clock, so a run is as deterministic and as
fast as with ``sim.links.direct_links``.
"""

from __future__ import annotations

from drivers.compass.decoder import CompassDecoder
from drivers.compass.emulator import CompassEmulator
from drivers.compass.types import CompassFormat
from drivers.laser.codec import ScipParser
from drivers.laser.emulator import LaserEmulator
from drivers.laser.messages import ScanReply
from drivers.plc.messages import (
    PlcCommands,
    decode_commands,
    decode_telemetry,
    encode_commands,
    encode_telemetry,
)
from drivers.plc.registers import PlcRegisterMap
from mapping.types import CompassSample, EncoderSample
from sim.errors import ByteLinkError
from sim.links import SCAN_CLUSTER, SCAN_FIRST_STEP, SCAN_LAST_STEP, SensorLinks, SimScan
from sim.plc_model import SimPlcModel
from sim.simulation import Simulation
from sim.sources import COMPASS_RATE_HZ, AttitudeFromSim, ScanFromSim

_GD = f"GD{SCAN_FIRST_STEP:04d}{SCAN_LAST_STEP:04d}{SCAN_CLUSTER:02d}\n".encode("ascii")


class _ByteLinks:
    def __init__(self, sim: Simulation, compass_format: CompassFormat, register_map: PlcRegisterMap) -> None:
        self.sim = sim
        clock = self._clock
        self.laser_emulator = LaserEmulator(ScanFromSim(sim), clock=clock)
        self.laser_parser = ScipParser()
        self.laser_parser.feed(self.laser_emulator.receive(b"BM\n"))  # laser on, as the driver does first
        self.compass_emulator = CompassEmulator(AttitudeFromSim(sim), compass_format, COMPASS_RATE_HZ, clock)
        self.compass_decoder = CompassDecoder(compass_format)
        self.map = register_map
        self.model = SimPlcModel(sim, register_map.adc, register_map.ir_count, clock)
        self._heartbeat = 0
        self._pending: tuple[float, float] | None = None
        self.bytes_in = 0

    def _clock(self) -> int:
        return self.sim.now_ns

    def tracks(self, left_mps: float, right_mps: float) -> None:
        self._heartbeat = (self._heartbeat + 1) & 0xFFFF
        cmds = PlcCommands(
            left_speed_mps=left_mps, right_speed_mps=right_mps, enabled=True, heartbeat=self._heartbeat
        )
        as_read = decode_commands(self.map, encode_commands(self.map, cmds))
        self.model.apply(as_read)

    def encoders(self, now_ns: int) -> EncoderSample:
        telemetry = self.model.telemetry()
        polled = decode_telemetry(self.map, encode_telemetry(self.map, telemetry), now_ns, None)
        return EncoderSample(now_ns, polled.left_count, polled.right_count)

    def compass(self, now_ns: int) -> list[CompassSample]:
        data = self.compass_emulator.poll(now_ns)
        self.bytes_in += len(data)
        return [
            CompassSample(now_ns, a.yaw_rad, a.pitch_rad, a.roll_rad) for a in self.compass_decoder.feed(data)
        ]

    def scan(self, now_ns: int) -> SimScan | None:
        data = self.laser_emulator.receive(_GD)
        self.bytes_in += len(data)
        replies = [r for r in self.laser_parser.feed(data) if isinstance(r, ScanReply)]
        if len(replies) != 1:
            raise ByteLinkError(f"GD gave {len(replies)} scan replies: {self.laser_parser.last_error}")
        r = replies[0]
        return SimScan(now_ns, r.timestamp_ms, r.first_step, r.last_step, r.cluster, r.ranges_mm)


def byte_links(
    sim: Simulation, compass_format: CompassFormat = "hmr3000", register_map: PlcRegisterMap | None = None
) -> SensorLinks:
    """Links through the emulators' bytes and the drivers' parsers (see the module doc)."""
    return _ByteLinks(sim, compass_format, register_map if register_map is not None else PlcRegisterMap())
