"""``amr-console emulate laser`` and ``amr-console probe laser`` (see server/cli/devices.py)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
from typing import Any

from drivers.laser.driver import LaserDriver, LaserListener
from drivers.laser.emulator import LaserEmulator
from drivers.laser.messages import LaserScanMsg
from drivers.laser.scenes import BoxScene, LogReplay, ScanSource
from drivers.state import DeviceState, LinkState


def add_emulate_args(parser: argparse.ArgumentParser) -> None:
    """``--scene box`` (default) or ``--scene log FILE`` (a Mines .dat log); ``--scip1``."""
    parser.add_argument(
        "--scene",
        nargs="+",
        default=["box"],
        metavar="KIND",
        help="box (a 6 m x 4 m room) or: log FILE (replay a BreezySLAM/Mines .dat log)",
    )
    parser.add_argument("--scip1", action="store_true", help="power up in SCIP 1.1 like old firmware")


def _source(scene: list[str]) -> ScanSource:
    kind, rest = scene[0], scene[1:]
    if kind == "box" and not rest:
        return BoxScene()
    if kind == "log" and len(rest) == 1:
        return LogReplay(rest[0])
    raise ValueError(f"--scene wants 'box' or 'log FILE', got {' '.join(scene)!r}")


def make_emulator(args: argparse.Namespace) -> LaserEmulator:
    """An emulated URG-04LX for ``emulate`` (run by :func:`drivers.io.emulate.run`)."""
    source = _source(list(getattr(args, "scene", ["box"])))
    return LaserEmulator(source, boot_scip1=bool(getattr(args, "scip1", False)))


def add_probe_args(parser: argparse.ArgumentParser) -> None:
    """Probe options: line speed, scan mode and window, timeout."""
    parser.add_argument("--baud", type=int, default=19200, help="serial bit rate to open at (RS-232)")
    parser.add_argument("--mode", choices=("GD", "GS", "MD", "MS"), default="GD")
    parser.add_argument("--first-step", type=int, default=44)
    parser.add_argument("--last-step", type=int, default=725)
    parser.add_argument("--cluster", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the device")


class _FirstScan(LaserListener):
    def __init__(self) -> None:
        self.done: asyncio.Future[LaserScanMsg] = asyncio.get_running_loop().create_future()

    def on_scan(self, scan: LaserScanMsg) -> None:
        if not self.done.done():
            self.done.set_result(scan)

    def on_state(self, state: DeviceState) -> None:
        if state.link == LinkState.FAULTED and not self.done.done():
            self.done.set_exception(RuntimeError(state.last_error or "device fault"))


async def probe_once(
    url: str,
    mode: str = "GD",
    first_step: int = 44,
    last_step: int = 725,
    cluster: int = 1,
    baud: int = 19200,
    timeout_s: float = 3.0,
) -> dict[str, Any]:
    """Connect, read identity, parameters and one scan; return the probe JSON object.

    Raises:
        RuntimeError: the device is absent, silent, or not a SCIP 2.0 laser (message says why).
    """
    listener = _FirstScan()
    driver = LaserDriver(
        url,
        listener,
        mode=mode,
        first_step=first_step,
        last_step=last_step,
        cluster=cluster,
        baud=baud,
        reply_timeout_s=min(1.0, timeout_s),
    )
    await driver.start()
    try:
        async with asyncio.timeout(timeout_s):
            scan = await listener.done
    except TimeoutError as exc:
        raise RuntimeError(f"no scan from {url} within {timeout_s} s") from exc
    finally:
        await driver.stop()
    v, p = driver.version, driver.params
    assert v is not None and p is not None  # a scan only comes after VV and PP
    return {
        "vendor": v.vendor,
        "product": v.product,
        "firmware": v.firmware,
        "protocol": v.protocol,
        "serial": v.serial,
        "dmin_mm": p.dmin_mm,
        "dmax_mm": p.dmax_mm,
        "ares": p.ares,
        "amin": p.amin,
        "amax": p.amax,
        "afrt": p.afrt,
        "scan_rpm": p.scan_rpm,
        "scan": {
            "timestamp_ms": scan.device_stamp_ms,
            "first_step": scan.first_step,
            "last_step": scan.last_step,
            "cluster": scan.cluster,
            "ranges_mm": [int(x) for x in scan.ranges_mm],
        },
    }


def probe(args: argparse.Namespace) -> int:
    """Print the laser's identity, parameters and one scan; non-zero exit when absent."""
    try:
        info = asyncio.run(
            probe_once(
                args.port,
                mode=getattr(args, "mode", "GD"),
                first_step=getattr(args, "first_step", 44),
                last_step=getattr(args, "last_step", 725),
                cluster=getattr(args, "cluster", 1),
                baud=getattr(args, "baud", 19200),
                timeout_s=getattr(args, "timeout", 3.0),
            )
        )
    except (RuntimeError, ValueError) as exc:
        message = str(exc)
        if args.port not in message:
            message = f"{args.port}: {message}"
        print(f"probe laser: {message}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(info))
        return 0
    scan = info["scan"]
    valid = [r for r in scan["ranges_mm"] if r >= 20]
    lines = [
        f"{info['vendor']} {info['product']}, firmware {info['firmware']}, {info['protocol']}, "
        f"serial {info['serial']}",
        f"range {info['dmin_mm']}..{info['dmax_mm']} mm, steps {info['amin']}..{info['amax']} "
        f"(front {info['afrt']}, {info['ares']}/turn), {info['scan_rpm']} rpm",
        f"scan at {scan['timestamp_ms']} ms: steps {scan['first_step']}..{scan['last_step']} "
        f"cluster {scan['cluster']}, {len(scan['ranges_mm'])} values, {len(valid)} valid"
        + (f", nearest {min(valid)} mm" if valid else ""),
    ]
    with contextlib.suppress(BrokenPipeError):
        print("\n".join(lines))
    return 0
