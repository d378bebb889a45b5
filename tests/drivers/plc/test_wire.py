"""Golden Modbus RTU bytes on the wire between our driver and the emulator's pymodbus server.

The CRC here is an independent implementation checked against protocols.md 5.1 examples;
the frames are what the register map in docs/plc-registers.md says a poll must send.
"""

from __future__ import annotations

import asyncio
import random

import pytest

from drivers.plc.driver import PlcDriver, PlcListener
from drivers.plc.emulator import PlcEmulator
from drivers.plc.messages import PlcTelemetry
from drivers.plc.registers import PlcRegisterMap
from tests.util import MS


def crc16_modbus(data: bytes) -> bytes:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return bytes([crc & 0xFF, crc >> 8])  # low byte first on the wire


def rtu(hexbody: str) -> bytes:
    body = bytes.fromhex(hexbody)
    return body + crc16_modbus(body)


@pytest.mark.parametrize(
    "frame",
    ["01 03 00 00 00 0A C5 CD", "11 03 00 6B 00 03 76 87", "01 83 02 C0 F1", "03 06 00 05 04 D2 1A B4"],
)
def test_crc_matches_published_frames(frame: str) -> None:
    raw = bytes.fromhex(frame)
    assert crc16_modbus(raw[:-2]) == raw[-2:]
    assert int.from_bytes(crc16_modbus(b"123456789"), "little") == 0x4B37


async def test_poll_bytes_on_the_wire() -> None:
    rmap = PlcRegisterMap()
    wire: dict[str, bytearray] = {"to_device": bytearray(), "from_device": bytearray()}
    async with PlcEmulator(rmap) as emu:

        def record(direction: str, data: bytes) -> None:
            wire[direction].extend(data)

        emu.set_tap(record)
        drv = PlcDriver(emu.url, rmap, PlcListener())
        assert await drv.connect()
        drv.set_enabled(True)
        drv.set_tracks(0.25, -0.5)
        drv.set_heartbeat(True)
        await drv.poll_once()
        first = bytes(wire["to_device"])
        replies = bytes(wire["from_device"])
        wire["to_device"].clear()
        await drv.poll_once()
        second = bytes(wire["to_device"])
        await drv.close()
    assert first == b"".join(
        [
            rtu("01 10 0000 0002 04 0001 0001"),  # control = ENABLE, camera 1
            rtu("02 10 0000 0003 06 0001 00FA FE0C"),  # heartbeat 1, +250 mm/s, -500 mm/s
            rtu("03 10 0000 0005 0A 0000 0000 0000 0000 0000"),  # arms: no target, no jog
            rtu("01 04 0000 0003"),  # status, faults, camera
            rtu("02 04 0000 000E"),  # encoders, speeds, 8 infrared
            rtu("03 04 0000 0002"),  # arm angles
            rtu("04 04 0000 0007"),  # GPS registers (first poll of ten)
        ]
    )
    assert replies.startswith(rtu("01 10 0000 0002") + rtu("02 10 0000 0003") + rtu("03 10 0000 0005"))
    assert second == b"".join(  # only the always-fresh fields are written again
        [
            rtu("02 10 0000 0003 06 0002 00FA FE0C"),
            rtu("01 04 0000 0003"),
            rtu("02 04 0000 000E"),
            rtu("03 04 0000 0002"),
        ]
    )


async def test_line_noise_is_survived() -> None:
    """Corrupted replies (bit flips, garbage bursts) become faults, never crashes or hangs."""
    rmap = PlcRegisterMap()
    rng = random.Random(7)
    chunks = 0

    def noise(direction: str, data: bytes) -> bytes | None:
        nonlocal chunks
        if direction != "from_device":
            return None
        chunks += 1
        if chunks % 10 == 0:
            b = bytearray(data)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            return bytes(b)
        if chunks % 13 == 0:
            return rng.randbytes(rng.randrange(1, 30)) + data
        return None

    telemetry: list[int] = []

    class Count(PlcListener):
        def on_telemetry(self, t: PlcTelemetry) -> None:
            telemetry.append(t.left_count)

    async with PlcEmulator(rmap) as emu:
        emu.set_tap(noise)
        drv = PlcDriver(emu.url, rmap, Count(), 50.0, timeout_s=0.05, backoff_min_s=0.01, backoff_max_s=0.02)
        async with drv:
            deadline = asyncio.get_running_loop().time() + 3000 * MS
            while len(telemetry) < 20 or drv.state.reconnects < 1:
                assert asyncio.get_running_loop().time() < deadline, drv.state
                await asyncio.sleep(20 * MS)
            assert drv.state.last_error
            assert drv.state.checksum_errors > 0 and drv.crc_errors > 0  # corrupt replies counted
