"""``server/control/control_loop.py``: the control thread keeps the robot safe while the main
loop is blocked.

The main (uvicorn) loop is blocked on purpose, the way a slow job would block it: a blocking
callback scheduled on it waits on a ``threading.Event`` that only the control thread (or the
PLC emulator's own thread) can set, with a timeout. If the control path still ran on the
main loop, nothing could set the event while it waits, and the wait would time out.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from drivers.plc.registers import PlcRegisterMap
from drivers.state import DeviceState, LinkState
from mapping.config import RobotConfig
from mapping.mapper import Mapper
from server.control.control_core import ControlCore
from server.control.runtime import RobotRuntime
from server.control.safety import SafetyConfig, SafetyEvent
from server.devices.simfeed import SimPlc
from server.settings import InfraredSettings, Settings
from server.stream.hub import Hub
from server.stream.mapstream import MapStream
from sim.plc_hardware import PlcOnThread
from sim.simulation import SimConfig, Simulation
from tests.server.control.test_teleop import drive, drive_for, holder
from tests.server.harness import OPERATOR, running_server
from tests.util import MS

#: How long the main loop is held (the watchdog is 0.3 s).
BLOCK_S = 500 * MS


class WatchedPlc(SimPlc):
    """The simulated PLC, telling the test (on any thread) when the tracks are commanded to
    stop after moving, and on which thread that write came."""

    def __init__(self) -> None:
        super().__init__(Simulation(SimConfig()), time.monotonic_ns)
        self.moving = False
        self.stopped = threading.Event()
        self.stop_thread: int | None = None

    def set_tracks(self, left_mps: float, right_mps: float) -> None:
        super().set_tracks(left_mps, right_mps)
        if left_mps != 0.0 or right_mps != 0.0:
            self.moving = True
        elif self.moving and not self.stopped.is_set():
            self.stop_thread = threading.get_ident()
            self.stopped.set()


class WatchedDevices:
    """Devices replaced by the test: laser, PLC and compass reported up; the PLC is watched."""

    def __init__(self) -> None:
        self.plc = WatchedPlc()

    async def __call__(
        self, settings: Settings, runtime: RobotRuntime, stack: contextlib.AsyncExitStack
    ) -> None:
        runtime.attach_plc(self.plc)
        for name in ("laser", "plc", "compass"):
            runtime.on_state(DeviceState(name, LinkState.CONNECTED, None, 10.0, 0, 0, 0, 0))


def block_main_loop(until: Callable[[], bool]) -> Callable[[], None]:
    """A callback that holds the loop it runs on for as long as ``until()`` takes (it waits
    on threading events with a timeout); ``result`` then says whether they came."""

    def block() -> None:
        start = time.monotonic()
        block.result = until()  # type: ignore[attr-defined]
        block.held_s = time.monotonic() - start  # type: ignore[attr-defined]

    return block


async def test_the_watchdog_stops_the_tracks_while_the_main_loop_is_blocked(tmp_path: Path) -> None:
    devices = WatchedDevices()
    async with running_server(tmp_path / "state", start_devices=devices) as server:
        ws = await holder(server)
        seq = await drive_for(ws, 0.3)
        assert devices.plc.moving and not devices.plc.stopped.is_set()
        rt = server.runtime
        # The operator's drive stream cannot get through while the main loop is held, so
        # the watchdog must trip on the control thread, with the main loop still blocked.
        block = block_main_loop(lambda: devices.plc.stopped.wait(BLOCK_S))
        asyncio.get_running_loop().call_soon(block)
        await ws.send(drive(seq))  # queued behind the block: reaches the server too late
        event = await ws.wait_for(
            lambda c: [e for e in c.of("SafetyEvent") if e["kind"] == "watchdog"], 3000, "watchdog event"
        )
        assert block.result is True  # type: ignore[attr-defined]  # stopped while held
        assert devices.plc.stop_thread == rt.control.thread_id != threading.get_ident()
        assert "no fresh command" in event[0]["message"]
        assert rt.control.ticks > 0
        await ws.close()


@pytest.fixture
def plc_hardware() -> Iterator[PlcOnThread]:
    """The real PLC emulator (pymodbus RTU over loopback TCP) on its own thread and loop, as
    hardware would be: the server's main loop has no part in answering it."""
    with PlcOnThread() as plc:
        yield plc


async def test_estop_reaches_the_plc_register_and_the_latch_file_while_the_main_loop_is_blocked(
    tmp_path: Path, plc_hardware: PlcOnThread
) -> None:
    from server.devices.wiring import _start_drivers

    async def plc_only(settings: Settings, runtime: RobotRuntime, stack: contextlib.AsyncExitStack) -> None:
        rmap = PlcRegisterMap()
        await _start_drivers(settings, runtime, stack, rmap, None, None, "hmr3000", plc_hardware.url)

    state = tmp_path / "state"
    async with running_server(state, start_devices=plc_only) as server:
        rt = server.runtime
        assert rt.plc is not None
        ws = await server.ws(await server.login(OPERATOR))
        await ws.wait_for(
            lambda c: (h := c.last("DeviceHealth")) and h["devices"]["plc"]["link"] == "connected", 5000
        )
        assert not plc_hardware.disabled.is_set()
        stored = threading.Event()

        def after_store(event: SafetyEvent) -> None:  # runs after the e-stop store's hook
            if event.kind == "estop":
                stored.set()

        await rt.control.call(lambda c: c.event_hooks.append(after_store))
        seen: dict[str, Any] = {}

        def until() -> bool:
            ok = plc_hardware.disabled.wait(BLOCK_S) and stored.wait(BLOCK_S)
            seen["file"] = json.loads((state / "estop.json").read_text())  # still blocked here
            return ok

        block = block_main_loop(until)
        handle = rt.handle

        def handle_then_block(ch: Any, msg: Any, reply: Any) -> None:
            handle(ch, msg, reply)
            if type(msg).__name__ == "EStop":  # handed over; now the main loop is busy
                asyncio.get_running_loop().call_soon(block)

        rt.handle = handle_then_block  # type: ignore[method-assign]
        mark = len(ws.received)
        await ws.send({"type": "EStop", "reason": "blocked main loop"})
        await ws.wait_for(
            lambda c: any(m["type"] == "SafetyState" and m["estop"] for _, m in c.received[mark:]), 5000
        )
        assert block.result is True  # type: ignore[attr-defined]
        assert seen["file"]["latched"] is True and seen["file"]["reason"] == "blocked main loop"
        # The PLC driver's poll task runs on the control thread's loop, not on this one.
        task = getattr(rt.plc, "_task", None)
        assert task is not None and task.get_loop() is not asyncio.get_running_loop()
        await ws.close()


# ---------------------------------------------------------------- the entry point itself


def _runtime() -> RobotRuntime:
    mapper = Mapper(RobotConfig())
    return RobotRuntime(mapper, Hub(MapStream(lambda: mapper.grid)), SafetyConfig(), InfraredSettings())


async def test_submit_runs_in_order_on_the_control_thread_and_replies_on_the_main_loop() -> None:
    rt = _runtime()
    control = rt.control
    await control.start()
    try:
        main = threading.get_ident()
        ran: list[tuple[int, int]] = []
        replies: list[tuple[str | None, int]] = []
        all_replied = asyncio.Event()

        def command(i: int) -> Callable[[ControlCore], str | None]:
            def fn(core: ControlCore) -> str | None:
                ran.append((i, threading.get_ident()))
                return None if i % 2 else f"refused {i}"

            return fn

        def reply(reason: str | None) -> None:
            replies.append((reason, threading.get_ident()))
            if len(replies) == 20:
                all_replied.set()

        for i in range(20):
            control.submit(command(i), reply)
        await asyncio.wait_for(all_replied.wait(), 2000 * MS)
        assert [i for i, _ in ran] == list(range(20))
        assert {t for _, t in ran} == {control.thread_id} and control.thread_id != main
        assert [r for r, _ in replies] == [None if i % 2 else f"refused {i}" for i in range(20)]
        assert {t for _, t in replies} == {main}
        # A failing command is refused with a reason, and the control path goes on.
        failed: list[str | None] = []
        got = asyncio.Event()
        control.submit(lambda c: 1 / 0, lambda r: (failed.append(r), got.set()))  # type: ignore[func-returns-value, arg-type, return-value]
        await asyncio.wait_for(got.wait(), 2000 * MS)
        assert failed == ["internal error: ZeroDivisionError"]
        assert await control.call(lambda c: threading.get_ident()) == control.thread_id
    finally:
        await control.stop()
    assert not control.running
    # Stopped: inline on the caller's thread again.
    inline: list[str | None] = []
    control.submit(lambda c: "inline", inline.append)
    assert inline == ["inline"]


async def test_estop_publishes_state_and_event_on_the_main_loop_after_the_hooks() -> None:
    rt = _runtime()
    order: list[str] = []
    published = asyncio.Event()
    main = threading.get_ident()

    def hook(event: SafetyEvent) -> None:
        order.append(f"hook {event.kind} on control={threading.get_ident() == rt.control.thread_id}")

    original = rt.hub.publish

    def publish(topic: str, data: Any) -> None:
        if topic == "SafetyState" and '"estop":true' in data:
            order.append(f"state on main={threading.get_ident() == main}")
            published.set()
        original(topic, data)

    rt.hub.publish = publish  # type: ignore[method-assign]
    rt.control_core._publish = publish
    await rt.control.start()
    try:
        await rt.control.call(lambda c: c.event_hooks.append(hook))
        rt.control.submit(lambda c: c.estop("ada", "test"))
        await asyncio.wait_for(published.wait(), 2000 * MS)
    finally:
        await rt.control.stop()
    assert order == ["hook estop on control=True", "state on main=True"]
    assert rt.safety_state.estop


def _policy(native_id: int) -> int:
    return os.sched_getscheduler(native_id) & ~os.SCHED_RESET_ON_FORK


async def test_the_control_thread_runs_realtime_when_asked_and_granted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    mapper = Mapper(RobotConfig())
    hub = Hub(MapStream(lambda: mapper.grid))
    normal = RobotRuntime(mapper, hub, SafetyConfig(), InfraredSettings()).control
    asked = RobotRuntime(mapper, hub, SafetyConfig(), InfraredSettings(), control_rt_priority=7).control
    for control in (normal, asked):
        started: list[int] = []
        with caplog.at_level("INFO", logger="amr.control"):
            await control.start()
        try:
            tid = await control.call(lambda c: threading.get_native_id())
            policy, priority = _policy(tid), os.sched_getparam(tid).sched_priority
            # A thread the control thread starts gets the normal policy back.
            await control.call(lambda c: _start_and_join(started))  # noqa: B023 - awaited here
        finally:
            await control.stop()
        if control is normal:
            assert not control.realtime and policy == os.SCHED_OTHER
        elif control.realtime:  # granted (CAP_SYS_NICE)
            assert policy == os.SCHED_FIFO and priority == 7
            assert "SCHED_FIFO at priority 7" in caplog.text
        else:  # refused: normal policy, and the log says so
            assert policy == os.SCHED_OTHER and "stays at normal priority" in caplog.text
        assert started == [os.SCHED_OTHER]


def _start_and_join(out: list[int]) -> None:
    t = threading.Thread(target=lambda: out.append(_policy(threading.get_native_id())))
    t.start()
    t.join()
