"""Section ``control`` of ``amr-console bench``: the control path under hostile load (issue 12).

For each load below, run on its own against the server with the simulated robot, an operator
presses E-STOP every ~150 ms and resets it:

* ``control_estop_to_register_ms``: EStop sent -> the PLC's holding registers show the drive
  disabled (``enabled`` false), p50/p99. The PLC is the real pymodbus emulator in a child
  process (``sim.plc_hardware.PlcProcess``, as hardware would be: its answers wait neither
  for the server's main loop nor for its interpreter lock), reached by the real PLC driver
  over ``socket://`` on the server's control thread; the laser and compass are the
  ``EmbeddedSim`` emulators on ptys as in ``serve --sim``;
* ``control_estop_received_to_register_ms``: from the moment the server's main loop handed
  the EStop to the control thread (``RobotRuntime.handle``) to the register, i.e. the
  control path alone, without the websocket's reception on the main loop;
* ``control_estop_to_state_ms``: EStop sent -> a ``SafetyState`` with ``estop`` received;
* ``control_pose_gap_ms``: gaps between consecutive ``Pose`` frames at a viewer, p99/max;
* ``control_tick_lateness_ms``: how late the control thread's 50 Hz ticks ran against their
  schedule during the run, p50/p99/max: what the GIL and the other threads cost it.

Loads: ``idle``; ``heavy_revision`` (the issue's 1024-point 5 m brush, refused, plus an
accepted 1024-point 1 m brush committed, undone and redone in a loop); ``big_map_download``
(the largest legal upload, then two clients looping ``map.png``/``map.zip``);
``login_loop`` (4 clients looping correct logins); ``viewer_flood`` (one viewer opening 64
sockets and reading); ``unauth_body`` (4 clients at a time sending 200 MiB JSON bodies
without a session). ``control_unauth_body_rss_growth_mib`` is the process RSS growth
during the last one. ``control_load_average`` is ``os.getloadavg()`` after each run (the
machine may be shared).

The server and the load clients share this process (the server on its own thread and
event loop, and its control thread), so the clients' own work competes for the
interpreter too.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import itertools
import json
import os
import sys
import tempfile
import threading
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from server.app_state import get_state
from server.bench.inputs import with_inputs
from server.bench.server import PASSWORD, USER, _clients, _cookie, _pct, _serve, _Server
from sim.plc_hardware import PlcProcess

VIEWER, VIEWER_PASSWORD = "bench-viewer", "bench-viewer-pw"


def _rss_mib() -> float:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


async def _estop_cycles(
    srv: _Server, plc: PlcProcess, seconds: float
) -> tuple[list[float], list[float], list[float], list[float]]:
    """E-STOP round trips (to register, received -> register, to SafetyState) and viewer pose
    gaps, all in ms."""
    runtime = get_state(srv.app).need_runtime()
    to_reg: list[float] = []
    received_to_reg: list[float] = []
    to_state: list[float] = []
    pose_t: list[int] = []
    received: list[int] = []
    state_estop = asyncio.Event()
    state_clear = asyncio.Event()
    handle = runtime.handle

    def stamped(ch: Any, msg: Any, reply: Any) -> None:
        handle(ch, msg, reply)
        if type(msg).__name__ == "EStop":
            received.append(time.monotonic_ns())  # handed to the control thread

    srv.call(lambda: setattr(runtime, "handle", stamped))
    async with _clients(srv, 2) as (operator, viewer):

        async def read_operator() -> None:
            with contextlib.suppress(Exception):
                async for frame in operator:
                    if isinstance(frame, str) and '"SafetyState"' in frame:
                        (state_estop if json.loads(frame)["estop"] else state_clear).set()

        async def read_viewer() -> None:
            with contextlib.suppress(Exception):
                async for frame in viewer:
                    if isinstance(frame, str) and frame.startswith('{"type":"Pose"'):
                        pose_t.append(time.monotonic_ns())

        readers = [asyncio.create_task(read_operator()), asyncio.create_task(read_viewer())]
        if not await asyncio.to_thread(plc.enabled.wait, 30):
            raise RuntimeError("the PLC never saw the drive enabled")
        runtime.control.tick_lateness_ns.clear()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            state_estop.clear()
            received.clear()
            t0 = time.monotonic_ns()
            await operator.send(json.dumps({"type": "EStop", "reason": "bench"}))
            try:
                await asyncio.wait_for(state_estop.wait(), 30)
                to_state.append((time.monotonic_ns() - t0) / 1e6)
                if await asyncio.to_thread(plc.disabled.wait, 30):
                    to_reg.append((plc.disabled_at_ns - t0) / 1e6)
                    if received:
                        received_to_reg.append((plc.disabled_at_ns - received[0]) / 1e6)
            except TimeoutError:
                pass
            state_clear.clear()
            await operator.send(json.dumps({"type": "EStopReset"}))
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(state_clear.wait(), 30)
            # Wait until the PLC sees the drive enabled again before the next press.
            await asyncio.to_thread(plc.enabled.wait, 30)
            await asyncio.sleep(0.1)
        for r in readers:
            r.cancel()
    srv.call(lambda: setattr(runtime, "handle", handle))
    gaps = [(b - a) / 1e6 for a, b in itertools.pairwise(pose_t)]
    return to_reg, received_to_reg, to_state, gaps


def _devices(plc: PlcProcess) -> Any:
    """The ``EmbeddedSim`` laser and compass, and the PLC in its child process."""

    async def start(settings: Any, runtime: Any, stack: contextlib.AsyncExitStack) -> None:
        from drivers.plc.registers import PlcRegisterMap
        from server.devices.wiring import _start_drivers
        from sim.embedded import EmbeddedSim
        from sim.simulation import SimConfig

        sim = await stack.enter_async_context(EmbeddedSim(SimConfig(seed=settings.sim.seed), runtime.clock))
        fmt = settings.devices.compass.format
        await _start_drivers(
            settings, runtime, stack, PlcRegisterMap(), sim.laser_url, sim.compass_url, fmt, plc.url
        )

    return start


# ----------------------------------------------------------------------------- loads


async def _heavy_revision(srv: _Server, stop: asyncio.Event) -> None:
    pts = [[i * 0.02, (i % 2) * 0.02] for i in range(1024)]
    heavy = {"shapes": [{"kind": "brush", "points_m": pts, "radius_m": 5.0, "value": "occupied"}]}
    ok = {"shapes": [{"kind": "brush", "points_m": pts, "radius_m": 1.0, "value": "occupied"}]}
    cookie = _cookie(srv)
    async with httpx.AsyncClient(base_url=srv.base, headers={"Origin": srv.base}, timeout=60) as c:
        c.cookies.set("amr_session", cookie)
        while not stop.is_set():
            await c.post("/api/revisions", json=heavy)
            await c.post("/api/revisions", json=ok)
            await c.post("/api/revisions/undo")
            await c.post("/api/revisions/redo")


async def _big_map(srv: _Server, stop: asyncio.Event) -> None:
    from mapping import mapfiles
    from mapping.grid import OccupancyGrid
    from server.http.map import MAX_MAP_CELLS

    side = int(MAX_MAP_CELLS**0.5)
    occ = np.full((side, side), -1, np.int8)
    occ[::7, :] = 100
    occ[:, ::11] = 0
    body = mapfiles.map_zip_bytes(OccupancyGrid.from_occupancy(occ, 0.05, -side * 0.025, -side * 0.025))
    cookie = _cookie(srv)

    async def loop(path: str) -> None:
        async with httpx.AsyncClient(base_url=srv.base, headers={"Origin": srv.base}, timeout=120) as c:
            c.cookies.set("amr_session", cookie)
            while not stop.is_set():
                await c.get(path)

    async with httpx.AsyncClient(base_url=srv.base, headers={"Origin": srv.base}, timeout=120) as c:
        c.cookies.set("amr_session", cookie)
        (await c.post("/api/map", files={"file": ("m.zip", io.BytesIO(body))})).raise_for_status()
    await asyncio.gather(loop("/api/map.png"), loop("/api/map.zip"))


async def _logins(srv: _Server, stop: asyncio.Event) -> None:
    async def one(i: int) -> None:
        transport = httpx.AsyncHTTPTransport(local_address=f"127.0.2.{i + 1}")
        async with httpx.AsyncClient(
            base_url=srv.base, headers={"Origin": srv.base}, timeout=60, transport=transport
        ) as c:
            while not stop.is_set():
                r = await c.post("/api/login", json={"username": USER, "password": PASSWORD})
                if r.status_code == 503:
                    await asyncio.sleep(0.05)

    await asyncio.gather(*(one(i) for i in range(4)))


async def _viewer_flood(srv: _Server, stop: asyncio.Event) -> None:
    from websockets.asyncio.client import connect
    from websockets.typing import Origin

    async with httpx.AsyncClient(base_url=srv.base, headers={"Origin": srv.base}, timeout=60) as c:
        r = await c.post("/api/login", json={"username": VIEWER, "password": VIEWER_PASSWORD})
    cookie = r.cookies["amr_session"]
    conns: list[Any] = []
    tasks = []
    for _ in range(64):
        try:
            conn = await connect(
                f"ws://127.0.0.1:{srv.port}/ws",
                origin=Origin(srv.base),
                additional_headers={"Cookie": f"amr_session={cookie}"},
                max_size=2**24,
            )
        except Exception:  # refused: the per-user cap
            continue
        conns.append(conn)
        tasks.append(asyncio.create_task(_read_all(conn)))
    await stop.wait()
    for t in tasks:
        t.cancel()
    for conn in conns:
        with contextlib.suppress(Exception):
            await conn.close()


async def _read_all(conn: Any) -> None:
    with contextlib.suppress(Exception):
        async for _ in conn:
            pass


async def _unauth_body(srv: _Server, stop: asyncio.Event) -> None:
    head = (
        f"POST /api/recording HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nOrigin: {srv.base}\r\n"
        f"Content-Type: application/json\r\nContent-Length: {200 * 1024 * 1024}\r\n\r\n"
    ).encode()
    chunk = b"[" * 65536

    async def one() -> None:
        while not stop.is_set():
            with contextlib.suppress(OSError):
                reader, writer = await asyncio.open_connection("127.0.0.1", srv.port)
                try:
                    writer.write(head)
                    for _ in range(3200):  # up to 200 MiB, until the server stops reading
                        writer.write(chunk)
                        await asyncio.wait_for(writer.drain(), 2)
                        if reader.at_eof() or stop.is_set():
                            break
                except (OSError, TimeoutError):
                    pass
                finally:
                    writer.close()

    await asyncio.gather(*(one() for _ in range(4)))


LOADS: dict[str, Callable[[_Server, asyncio.Event], Awaitable[None]] | None] = {
    "idle": None,
    "heavy_revision": _heavy_revision,
    "big_map_download": _big_map,
    "login_loop": _logins,
    "viewer_flood": _viewer_flood,
    "unauth_body": _unauth_body,
}


async def _under(
    srv: _Server, plc: PlcProcess, load: Any, seconds: float
) -> tuple[list[float], list[float], list[float], list[float], list[float], float]:
    stop = asyncio.Event()
    task = None if load is None else asyncio.create_task(load(srv, stop))
    await asyncio.sleep(1.0)  # the load under way
    rss0 = _rss_mib()
    try:
        reg, received_reg, state, gaps = await _estop_cycles(srv, plc, seconds)
        control = get_state(srv.app).need_runtime().control
        late = [ns / 1e6 for ns in list(control.tick_lateness_ns)]
    finally:
        stop.set()
        if task is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(task, 30)
    return reg, received_reg, state, gaps, late, _rss_mib() - rss0


def _ticker(done: threading.Event, late: list[float], period_s: float = 0.02) -> None:
    """Tick at ``period_s`` until ``done``, noting each tick's lateness (ms)."""
    next_t = time.monotonic()
    while not done.is_set():
        late.append((time.monotonic() - next_t) * 1e3)
        next_t += period_s
        done.wait(max(0.0, next_t - time.monotonic()))


def _gil_lateness(seconds: float) -> dict[str, dict[str, dict[str, float]]]:
    """How late a 50 Hz ticker thread (the control thread's shape) runs while this thread
    does pure-Python work or a long ``json.dumps`` (one C call that holds the GIL), per
    switch interval: the GIL's own cost, without the server, the sockets or the loads."""

    def python_work() -> None:
        sum(i * i for i in range(200_000))

    doc = [{"points_m": [[i * 0.02, 0.01] for i in range(1024)]} for _ in range(40)]

    def dumps_work() -> None:
        json.dumps(doc)

    out: dict[str, dict[str, dict[str, float]]] = {}
    before = sys.getswitchinterval()
    try:
        for interval in (0.005, 0.001):
            sys.setswitchinterval(interval)
            row: dict[str, dict[str, float]] = {}
            for name, work in (("none", None), ("python", python_work), ("json_dumps", dumps_work)):
                late: list[float] = []
                done = threading.Event()
                t = threading.Thread(target=_ticker, args=(done, late), name="gil-ticker")
                t.start()
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    if work is None:
                        done.wait(0.01)
                    else:
                        work()
                done.set()
                t.join()
                row[name] = {**_pct(late), "max": round(max(late), 2)}
            out[f"{interval * 1e3:g}ms"] = row
    finally:
        sys.setswitchinterval(before)
    return out


def run(quick: bool) -> dict[str, Any]:
    """The control figures (see the module docstring); ``quick`` shortens every run."""
    from server.app import USERS_FILE
    from server.http.auth import UserStore

    seconds = 3.0 if quick else 10.0
    names = ("to_register", "received_to_register", "to_state", "pose_gap", "tick_lateness")
    figures: dict[str, dict[str, Any]] = {n: {} for n in names}
    load_avg: dict[str, float] = {}
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="amr-bench-control-") as tmp:
        for name, load in LOADS.items():
            state = Path(tmp) / name
            with PlcProcess() as plc, _serve(state, "pty", start_devices=_devices(plc)) as srv:
                UserStore(state / USERS_FILE).set_user(VIEWER, VIEWER_PASSWORD, "viewer")
                reg, received_reg, st, gaps, late, rss = asyncio.run(_under(srv, plc, load, seconds))
            load_avg[name] = round(os.getloadavg()[0], 2)
            for key, values in zip(names, (reg, received_reg, st, gaps, late), strict=True):
                figures[key][name] = {
                    **_pct(values),
                    "max": round(max(values), 2) if values else float("nan"),
                }
            if name == "unauth_body":
                out["control_unauth_body_rss_growth_mib"] = round(rss, 1)
    out["control_estop_to_register_ms"] = figures["to_register"]
    out["control_estop_received_to_register_ms"] = figures["received_to_register"]
    out["control_estop_to_state_ms"] = figures["to_state"]
    out["control_pose_gap_ms"] = figures["pose_gap"]
    out["control_tick_lateness_ms"] = figures["tick_lateness"]
    out["control_load_average"] = load_avg
    out["control_switch_interval_s"] = sys.getswitchinterval()
    out["control_gil_tick_lateness_ms"] = _gil_lateness(1.0 if quick else 3.0)
    return with_inputs(
        "control",
        out,
        {
            "control_estop_*": "serve --sim's laser and compass (EmbeddedSim over ptys) and the PLC "
            "emulator in a child process (socket://), one operator pressing E-STOP and resetting it "
            f"for {seconds:g} s under each load: {', '.join(LOADS)}",
            "control_pose_gap_ms": "a viewer's Pose frames during the same runs",
            "control_tick_lateness_ms": "the control thread's ticks during the same runs",
            "control_load_average": "os.getloadavg()[0] right after each load's run (the machine "
            "may be shared with other work)",
            "control_switch_interval_s": "sys.getswitchinterval() in the bench process (the server's)",
            "control_gil_tick_lateness_ms": "a 50 Hz ticker thread while the bench's main thread runs "
            "nothing, pure Python, or json.dumps of a 40-revision-like document, per switch interval",
            "control_unauth_body_rss_growth_mib": "process RSS (server and clients) during the "
            "unauth_body run: 4 clients at a time sending 200 MiB JSON bodies without a session",
        },
    )
