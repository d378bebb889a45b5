"""``amr-console emulate compass`` and ``amr-console probe compass`` (see server/cli/devices.py)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import struct
import sys
from typing import Any

from drivers.compass.codec import NmeaQuery
from drivers.compass.decoder import CompassDecoder
from drivers.compass.driver import DEFAULT_BAUD
from drivers.compass.emulator import CompassEmulator, FixedAttitude, TurningAttitude
from drivers.compass.types import COMPASS_FORMATS, CompassAttitude, CompassFormat, yaw_rad_to_heading_deg
from drivers.compass.xsens import Mid, XsensFrame
from drivers.errors import DeviceDisconnected
from drivers.io.transport import open_transport

_ANGLES = ("yaw_deg", "pitch_deg", "roll_deg")


def _format_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--format",
        dest="fmt",
        choices=COMPASS_FORMATS,
        default="hmr3000",
        help="wire format",
    )


def add_emulate_args(parser: argparse.ArgumentParser) -> None:
    """``--format``, ``--rate`` and the attitude to report."""
    _format_arg(parser)
    parser.add_argument("--rate", type=float, default=12.0, help="frames per second (default 12)")
    parser.add_argument("--turning", action="store_true", help="report a slowly turning robot")
    parser.add_argument("--yaw-deg", type=float, default=30.0, help="fixed yaw, CCW from north")
    parser.add_argument("--pitch-deg", type=float, default=2.0, help="fixed pitch, nose down positive")
    parser.add_argument("--roll-deg", type=float, default=-1.0, help="fixed roll, right side down positive")


def make_emulator(args: argparse.Namespace) -> CompassEmulator:
    """An emulated compass for ``emulate`` (run by :func:`drivers.io.emulate.run`)."""
    source = (
        TurningAttitude()
        if getattr(args, "turning", False)
        else FixedAttitude(*(math.radians(getattr(args, k, 0.0)) for k in _ANGLES))
    )
    return CompassEmulator(source, getattr(args, "fmt", "hmr3000"), rate_hz=getattr(args, "rate", 12.0))


def add_probe_args(parser: argparse.ArgumentParser) -> None:
    """``--format`` and ``--timeout``."""
    _format_arg(parser)
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the device")


async def probe_once(url: str, fmt: CompassFormat, timeout_s: float = 3.0) -> dict[str, Any]:
    """Open ``url``, ask for identity where the format has one, return one reading.

    Raises:
        RuntimeError: absent, silent, or speaking something else (the message says which).
    """
    try:
        transport = await open_transport(url, DEFAULT_BAUD[fmt])
    except (DeviceDisconnected, ValueError, OSError) as exc:
        raise RuntimeError(f"cannot open {url}: {exc}") from exc
    decoder = CompassDecoder(fmt)
    received = 0
    identity: dict[str, Any] = {}
    try:
        if fmt.startswith("xsens"):
            for mid in (Mid.GO_TO_CONFIG, Mid.REQ_DID, Mid.REQ_FW_REV, Mid.GO_TO_MEASUREMENT):
                await transport.write(XsensFrame(mid).encode())
        elif fmt == "hmr3000":
            await transport.write(NmeaQuery("HPR", proprietary=True).encode())
        reading: CompassAttitude | None = None
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                while reading is None or (fmt.startswith("xsens") and "device_id" not in identity):
                    data = await transport.read(4096)
                    received += len(data)
                    got = decoder.feed(data)
                    if got and reading is None:
                        reading = got[0]
                    for frame in decoder.other_frames:
                        if frame.mid == Mid.DEVICE_ID and len(frame.data) == 4:
                            identity["device_id"] = f"{struct.unpack('>I', frame.data)[0]:08X}"
                        if frame.mid == Mid.FIRMWARE_REV and len(frame.data) >= 3:
                            identity["firmware"] = ".".join(str(b) for b in frame.data[:3])
    except DeviceDisconnected as exc:
        raise RuntimeError(f"{url} went away during the probe: {exc}") from exc
    finally:
        with contextlib.suppress(DeviceDisconnected, OSError):
            await transport.close()
    if reading is None:
        if received == 0:
            raise RuntimeError(f"no answer from {url} within {timeout_s:g} s (device absent or silent)")
        raise RuntimeError(
            f"received {received} bytes from {url} but no valid {fmt} frame "
            f"({decoder.checksum_errors} checksum errors; last error: {decoder.last_error}): "
            "another device, format or baud rate?"
        )
    return {
        "port": url,
        "format": fmt,
        "identity": identity,
        "yaw_rad": reading.yaw_rad,
        "pitch_rad": reading.pitch_rad,
        "roll_rad": reading.roll_rad,
        "heading_deg": yaw_rad_to_heading_deg(reading.yaw_rad),
        "checksum_errors": decoder.checksum_errors,
    }


def probe(args: argparse.Namespace) -> int:
    """Print the compass identity and one reading; exit 1 when absent or foreign."""
    fmt: CompassFormat = getattr(args, "fmt", "hmr3000")
    try:
        result = asyncio.run(probe_once(args.port, fmt, getattr(args, "timeout", 3.0)))
    except RuntimeError as exc:
        print(f"probe compass: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result))
    else:
        ident = (
            ", ".join(f"{k} {v}" for k, v in result["identity"].items()) or "no identity query in this format"
        )
        print(f"compass at {result['port']} ({fmt}): {ident}")
        print(
            f"heading {result['heading_deg']:.1f} deg (yaw {result['yaw_rad']:+.4f} rad), "
            f"pitch {result['pitch_rad']:+.4f} rad, roll {result['roll_rad']:+.4f} rad"
        )
    return 0
