"""``drivers/io/emulate.py``: the one ``emulate`` runner. Sans-I/O emulators are hosted on a
pty or TCP; self-hosted ones (the PLC's pymodbus server) start and close themselves; the
errors a user can cause become one line and exit code 2."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
from collections.abc import AsyncIterator, Callable

import pytest

from drivers.compass.codec import HprSentence
from drivers.compass.emulator import CompassEmulator, FixedAttitude
from drivers.compass.nmea_stream import NmeaCompassParser
from drivers.io.emulate import EXIT_CANNOT_START, Emulator, SelfHosted, host, run
from drivers.io.transport import open_transport
from drivers.plc.driver import PlcDriver, PlcListener
from drivers.plc.emulator import PlcEmulator
from drivers.plc.registers import PlcRegisterMap
from tests.util import MS


class Announced(io.StringIO):
    """Stands in for stdout: sets ``ready`` once the runner announces where it listens."""

    def __init__(self) -> None:
        super().__init__()
        self.ready = asyncio.Event()

    def write(self, text: str) -> int:
        n = super().write(text)
        if "\n" in self.getvalue():
            self.ready.set()
        return n

    def where(self) -> str:
        line = self.getvalue().splitlines()[0]
        assert line.startswith("listening on ")
        return line.removeprefix("listening on ")


def args(pty: bool = False, listen: str | None = None) -> argparse.Namespace:
    return argparse.Namespace(pty=pty, listen=listen)


@contextlib.asynccontextmanager
async def hosting(
    emulator: Emulator, monkeypatch: pytest.MonkeyPatch, pty: bool = False, listen: str | None = None
) -> AsyncIterator[str]:
    """Run ``host`` as a task; yield where it listens; cancel it on exit."""
    out = Announced()
    monkeypatch.setattr("sys.stdout", out)
    task = asyncio.create_task(host(emulator, pty, listen))
    try:
        async with asyncio.timeout(5000 * MS):
            await out.ready.wait()
        yield out.where()
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def test_the_plc_emulator_is_self_hosted_the_compass_is_not() -> None:
    assert isinstance(PlcEmulator(PlcRegisterMap()), SelfHosted)
    assert not isinstance(CompassEmulator(FixedAttitude(), "hmr3000"), SelfHosted)


async def test_a_sans_io_emulator_is_served_on_a_pty(monkeypatch: pytest.MonkeyPatch) -> None:
    emulator = CompassEmulator(FixedAttitude(0.2, 0.0, 0.0), "hmr3000", rate_hz=50.0)
    async with hosting(emulator, monkeypatch, pty=True) as path:
        transport = await open_transport(path)
        parser = NmeaCompassParser()
        messages: list[object] = []
        try:
            async with asyncio.timeout(3000 * MS):
                while not messages:
                    messages = list(parser.feed(await transport.read(4096)))
        finally:
            await transport.close()
    # the HMR3000 sentence the emulator was configured for, with the attitude it was given
    hpr = [m for m in messages if isinstance(m, HprSentence)]
    assert hpr and hpr[0].heading_deg is not None
    assert hpr[0].pitch_deg == pytest.approx(0.0, abs=0.1) and hpr[0].roll_deg == pytest.approx(0.0, abs=0.1)


async def test_a_self_hosted_emulator_serves_on_tcp_and_closes_when_cancelled(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rmap = PlcRegisterMap()
    emulator = PlcEmulator(rmap)
    async with hosting(emulator, monkeypatch, listen="tcp://127.0.0.1:0") as url:
        assert url.startswith("socket://127.0.0.1:")
        driver = PlcDriver(url, rmap, PlcListener(), timeout_s=2000 * MS, read_only=True)
        assert await driver.connect()
        try:
            telemetry = await driver.poll_once()
        finally:
            await driver.close()
        assert len(telemetry.ir_counts) == rmap.ir_count  # every unit answered over the relay
    assert emulator._server is None  # closed by the runner on cancel


def test_a_build_error_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    def bad(_: argparse.Namespace) -> Emulator:
        raise ValueError("--scene wants 'box' or 'log FILE', got 'moon'")

    assert run("laser", bad, args(pty=True)) == EXIT_CANNOT_START
    assert capsys.readouterr().err == "emulate laser: --scene wants 'box' or 'log FILE', got 'moon'\n"


def compass(_: argparse.Namespace) -> Emulator:
    return CompassEmulator(FixedAttitude(), "nmea")


def plc(_: argparse.Namespace) -> Emulator:
    return PlcEmulator(PlcRegisterMap())


@pytest.mark.parametrize("make", [compass, plc])
def test_a_malformed_listen_address_is_refused(
    make: Callable[[argparse.Namespace], Emulator], capsys: pytest.CaptureFixture[str]
) -> None:
    assert run("dev", make, args(listen="nowhere")) == EXIT_CANNOT_START
    assert capsys.readouterr().err == "emulate dev: --listen wants tcp://HOST:PORT, got 'nowhere'\n"


def test_ctrl_c_is_a_clean_exit(capsys: pytest.CaptureFixture[str]) -> None:
    def interrupted(_: argparse.Namespace) -> Emulator:
        raise KeyboardInterrupt

    assert run("compass", interrupted, args(pty=True)) == 0
    assert capsys.readouterr().err == ""
