"""Section ``safety`` of ``amr-console bench``: stopping from speed, and key press -> register.

Both run ``serve --sim`` with the pty feed (the real PLC driver over a pty against the PLC
emulator, the simulated robot behind it) in this process, the server on its own thread.
The PLC emulator's holding registers are read every millisecond on the server's loop.

* ``safety_stop_from_0_5_mps``: the robot driven at 0.5 m/s (the register holds 500 mm/s
  and the simulated tracks have reached it), then one cause: ``estop`` (an ``EStop``
  message), ``watchdog`` (the operator's messages stop with the deadman held),
  ``operator_lost`` (the socket is cut), ``device_fault`` (the simulated laser is
  unplugged) and, for comparison, ``deadman_release`` (the normal, ramped stop). For each:
  ``register_zero_ms`` from the cause to the track register reading 0 (p50/max over the
  repetitions), ``commanded_m`` the distance the register still commanded after the cause
  (its speed integrated until zero), and ``travelled_m`` the distance the simulated robot
  actually moved after the cause until it stood still (this includes the simulated drive's
  own deceleration, ``sim.robot.TrackParams.max_accel_mps2``, which no command can beat).
* ``safety_key_to_register_ms``: in headless Chromium (``/usr/bin/chromium``) on the console,
  with the lease taken and W (or S, alternately) held: Space pressed -> the left track
  register non-zero;
  p50/p99. The press is stamped by the page itself (the keydown event's ``timeStamp`` on
  the wall clock, ``performance.timeOrigin + timeStamp``), the register change by the
  server's wall clock, so Playwright's own command latency is not counted.
  ``safety_key_to_register_breakdown_ms`` splits it: keydown -> the server has the Drive
  (browser, websocket, uvicorn) and -> the register (supervisor, PLC driver, bus, emulator).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import itertools
import json
import math
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.plc.emulator import PlcEmulator
from server.app_state import get_state
from server.bench.server import PASSWORD, USER, _clients, _drain, _pct, _serve, _Server

if TYPE_CHECKING:
    from server.control.ports import SimulatedRobot

CAUSES = ("estop", "watchdog", "operator_lost", "device_fault", "deadman_release")
CHROMIUM = "/usr/bin/chromium"


def _sim(srv: _Server) -> SimulatedRobot:
    sim = get_state(srv.app).need_runtime().sim
    if sim is None:
        raise RuntimeError("the safety bench needs the simulated robot")
    return sim


def _emu(srv: _Server) -> PlcEmulator:
    emu = _sim(srv).plc_emulator
    if emu is None:
        raise RuntimeError("the safety bench needs the pty feed (the PLC emulator)")
    return emu


def _on_server(srv: _Server, coro: Any) -> concurrent.futures.Future[Any]:
    return asyncio.run_coroutine_threadsafe(coro, srv.loop)


async def _watch(
    srv: _Server, seconds: float, started: threading.Event
) -> list[tuple[int, float, float, float, float]]:
    """(t_ns, left register m/s, true x, true y, true left track speed) every ~1 ms."""
    emu, sim = _emu(srv), _sim(srv).simulation
    out: list[tuple[int, float, float, float, float]] = []
    end = time.monotonic() + seconds
    started.set()
    while time.monotonic() < end:
        cmds = await emu.read_holding_commands()
        robot = sim.robot
        out.append(
            (time.monotonic_ns(), cmds.left_speed_mps, robot.pose.x_m, robot.pose.y_m, robot.left_speed_mps)
        )
        if out[-1][1] == 0.0 and robot.left_speed_mps == 0.0 and len(out) > 1:
            break
        await asyncio.sleep(0.001)
    return out


async def _registers(srv: _Server) -> Any:
    return await _emu(srv).read_holding_commands()


def _drive(seq: int, deadman: bool, lin: float) -> str:
    return json.dumps(
        {"type": "Drive", "seq": seq, "deadman": deadman, "linear_mps": lin, "angular_radps": 0.0}
    )


async def _ready(srv: _Server, conn: Any, seq: int) -> int:
    """Take the lease, wait until no device fault blocks motion, release the deadman."""
    await conn.send(json.dumps({"type": "TakeLease"}))
    deadline = time.monotonic() + 15
    while any("fault" in r for r in get_state(srv.app).need_runtime().safety_state.reasons):
        if time.monotonic() > deadline:
            raise RuntimeError(f"devices not up: {get_state(srv.app).need_runtime().safety_state.reasons}")
        await asyncio.sleep(0.02)
    await conn.send(_drive(seq, False, 0.0))
    return seq + 1


async def _one_stop(srv: _Server, cause: str) -> dict[str, float]:
    runtime = get_state(srv.app).need_runtime()
    sim = _sim(srv)
    robot = sim.simulation.robot
    start = sim.simulation.world.start_pose
    # Every run starts at the world's start pose, facing open floor (the map does not matter).
    srv.call(lambda: setattr(robot, "pose", start))
    async with _clients(srv, 1) as (conn,):
        drain = asyncio.create_task(_drain(conn))
        seq = await _ready(srv, conn, 1)
        pressing = [True]

        async def hold() -> None:
            nonlocal seq
            while pressing[0]:
                # Like the console: let go once whenever the supervisor wants a release (a
                # device link that flapped under load is a trip of its own).
                release = not runtime.safety_state.armed and not reached[0]
                await conn.send(_drive(seq, not release, 0.0 if release else 0.5))
                seq += 1
                await asyncio.sleep(0.05)

        reached = [False]

        sender = asyncio.create_task(hold())
        deadline = time.monotonic() + 10
        while True:  # full speed in the register and on the simulated tracks
            cmds = _on_server(srv, _registers(srv)).result(5)
            if cmds.left_speed_mps >= 0.5 and sim.simulation.robot.left_speed_mps >= 0.49:
                reached[0] = True
                break
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"{cause}: never reached 0.5 m/s: {runtime.safety_state.reasons} {cmds}"
                    f" {sim.simulation.robot.left_speed_mps} {_emu(srv).watchdog_tripped}"
                )
            await asyncio.sleep(0.01)
        started = threading.Event()
        watch = _on_server(srv, _watch(srv, 4.0, started))
        started.wait(5)
        t0 = time.monotonic_ns()
        if cause == "estop":
            await conn.send(json.dumps({"type": "EStop", "reason": "bench"}))
        elif cause == "watchdog":
            pressing[0] = False
        elif cause == "operator_lost":
            pressing[0] = False
            conn.transport.abort()
        elif cause == "device_fault":
            srv.call(sim.drop_laser)
        else:
            pressing[0] = False
            await sender
            await conn.send(_drive(seq, False, 0.0))
        samples = await asyncio.wrap_future(watch)
        pressing[0] = False
        with contextlib.suppress(Exception):
            await sender
        if cause == "estop":
            await conn.send(json.dumps({"type": "EStopReset"}))
        if cause == "device_fault":
            srv.call(sim.restore_laser)
        drain.cancel()
    after = [s for s in samples if s[0] >= t0]
    zero = next((s[0] for s in after if s[1] == 0.0), None)
    commanded = 0.0
    for a, b in itertools.pairwise(after):
        if zero is not None and a[0] >= zero:
            break
        commanded += a[1] * (b[0] - a[0]) / 1e9
    x0, y0 = after[0][2], after[0][3]
    travelled = math.hypot(after[-1][2] - x0, after[-1][3] - y0)
    return {
        "register_zero_ms": float("nan") if zero is None else (zero - t0) / 1e6,
        "commanded_m": commanded,
        "travelled_m": travelled,
    }


async def _stops(srv: _Server, reps: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for cause in CAUSES:
        runs = [await _one_stop(srv, cause) for _ in range(reps)]
        zero = [r["register_zero_ms"] for r in runs]
        out[cause] = {
            "register_zero_ms": {"p50": round(float(_median(zero)), 1), "max": round(max(zero), 1)},
            "commanded_m": round(max(r["commanded_m"] for r in runs), 4),
            "travelled_m": round(_median([r["travelled_m"] for r in runs]), 3),
            "n": reps,
        }
    return out


def _median(values: list[float]) -> float:
    s = sorted(values)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


async def _first_nonzero(srv: _Server, started: threading.Event, timeout_s: float) -> int:
    """Wall-clock ns when the left track register first reads non-zero."""
    emu = _emu(srv)
    end = time.monotonic() + timeout_s
    started.set()
    while time.monotonic() < end:
        if (await emu.read_holding_commands()).left_speed_mps != 0.0:
            return time.time_ns()
        await asyncio.sleep(0.0005)
    raise RuntimeError("the key press never reached the PLC register")


async def _until_zero(srv: _Server) -> None:
    emu = _emu(srv)
    while (await emu.read_holding_commands()).left_speed_mps != 0.0:  # noqa: ASYNC110 - polling registers
        await asyncio.sleep(0.001)


KEY_STAMP = """addEventListener('keydown', (ev) => {
  if (ev.code === 'Space' && !ev.repeat) window.__spaceAt = performance.timeOrigin + ev.timeStamp;
}, true);"""


def _key_to_register(srv: _Server, presses: int) -> tuple[list[float], list[float]]:
    """Key press -> register (ms) per press, and key press -> Drive received by the server."""
    from playwright.sync_api import sync_playwright

    runtime = get_state(srv.app).need_runtime()
    received: list[int] = []
    handle = runtime.handle

    def stamped(ch: Any, msg: Any, reply: Any) -> None:
        if getattr(msg, "deadman", False) is True:
            received.append(time.time_ns())
        handle(ch, msg, reply)

    srv.call(lambda: setattr(runtime, "handle", stamped))
    out: list[float] = []
    to_server: list[float] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=["--no-sandbox", "--disable-gpu"]
        )
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.add_init_script(KEY_STAMP)
            page.goto(f"{srv.base}/login")
            page.fill("#username", USER)
            page.fill("#password", PASSWORD)
            page.click("#login-button")
            page.wait_for_url(f"{srv.base}/", timeout=15_000)
            page.wait_for_function("window.amr && window.amr.state.connected", timeout=15_000)
            page.click("#take-lease")
            page.wait_for_selector("#drive-panel", state="visible", timeout=15_000)
            page.wait_for_function(
                "(() => { const s = window.amr.state.safety; return s && !s.reasons.some("
                "(r) => r.includes('fault') || r.includes('release')); })()",
                timeout=15_000,
            )
            for i in range(presses):
                key = "KeyW" if i % 2 == 0 else "KeyS"  # forward, then back: no wall gets near
                page.keyboard.down(key)
                started = threading.Event()
                fut = _on_server(srv, _first_nonzero(srv, started, 5.0))
                started.wait(5)
                page.keyboard.down("Space")
                t_register = fut.result(10)
                pressed_ms = float(page.evaluate("window.__spaceAt"))
                out.append(t_register / 1e6 - pressed_ms)
                first = next((r for r in received if r / 1e6 >= pressed_ms), None)
                if first is not None:
                    to_server.append(first / 1e6 - pressed_ms)
                page.keyboard.up("Space")
                page.keyboard.up(key)
                _on_server(srv, _until_zero(srv)).result(10)
                time.sleep(0.15)  # let the release stream run, as between two real presses
        finally:
            browser.close()
    srv.call(lambda: setattr(runtime, "handle", handle))
    return out, to_server


def run(quick: bool) -> dict[str, Any]:
    """The safety figures (see the module docstring); ``quick`` shortens every run."""
    reps = 2 if quick else 5
    presses = 10 if quick else 60
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="amr-bench-") as tmp:
        with _serve(Path(tmp) / "stops", "pty") as srv:
            out["safety_stop_from_0_5_mps"] = asyncio.run(_stops(srv, reps))
        with _serve(Path(tmp) / "keys", "pty") as srv:
            total, to_server = _key_to_register(srv, presses)
        out["safety_key_to_register_ms"] = _pct(total)
        out["safety_key_to_register_breakdown_ms"] = {
            "key_to_server": _pct(to_server),
            "server_to_register": _pct([t - s for t, s in zip(total, to_server, strict=False)]),
        }
    return out
