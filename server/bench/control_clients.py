"""The ``control`` bench's clients, each in a process of its own (see ``server.bench.control``).

An operator's browser and an attacker do not share the robot's interpreter, so neither do
the bench's clients: the E-STOP probe (an operator and a viewer on websockets, with the PLC
emulator it watches, ``sim.plc_hardware.PlcProcess``, as its grandchild) and each load run
in child processes started with ``multiprocessing``'s ``spawn`` context. What the bench
process measures is then the server alone: its main loop, its control thread and its pools.

Every stamp is ``time.monotonic_ns`` (``CLOCK_MONOTONIC``, one clock for every process on
Linux), so the bench process can match the probe's send stamps with the moments its own
server handed each EStop to the control thread.

* :func:`probe_main`: the probe's process; talks to the bench over one ``Pipe``:
  sends the PLC's url, receives ``(target, seconds)``, sends :class:`ProbeResult`, then
  waits for ``None`` (the server has stopped) before it stops the PLC.
* :func:`load_main`: one load's process; sets ``ready`` once the load is under way and runs
  until ``stop`` is set.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import io
import json
import sys
import time
from collections.abc import Callable, Coroutine
from multiprocessing.connection import Connection
from typing import Any, Protocol

import httpx
import numpy as np

from server.bench.server import PASSWORD, USER
from server.stream import protocol_binary as pb
from sim.plc_hardware import PlcProcess

VIEWER, VIEWER_PASSWORD = "bench-viewer", "bench-viewer-pw"
#: How often a load's process looks at its ``stop`` event (s).
STOP_POLL_S = 0.05


class _Flag(Protocol):
    def is_set(self) -> bool: ...
    def set(self) -> None: ...


@dataclasses.dataclass(frozen=True)
class Target:
    """Where the server listens (what a child process needs to reach it)."""

    base: str
    port: int


@dataclasses.dataclass(frozen=True)
class ProbeResult:
    """One probe run: per press, the send stamp and when the ``SafetyState`` with ``estop``
    arrived and when the PLC's registers showed the drive disabled (0 when not seen within
    the timeout); the viewer's ``Pose`` arrival stamps. All ``time.monotonic_ns``."""

    sent_ns: list[int]
    state_ns: list[int]
    register_ns: list[int]
    pose_ns: list[int]


def login(base: str, user: str = USER, password: str = PASSWORD) -> str:
    """A session cookie for ``user``."""
    creds = {"username": user, "password": password}
    r = httpx.post(f"{base}/api/login", json=creds, headers={"Origin": base})
    r.raise_for_status()
    return str(r.cookies["amr_session"])


async def _ws(target: Target, cookie: str) -> Any:
    from websockets.asyncio.client import connect
    from websockets.typing import Origin

    return await connect(
        f"ws://127.0.0.1:{target.port}/ws",
        origin=Origin(target.base),
        additional_headers={"Cookie": f"amr_session={cookie}"},
        max_size=2**24,
    )


# ----------------------------------------------------------------------------- the probe


async def estop_cycles(target: Target, plc: PlcProcess, seconds: float) -> ProbeResult:
    """Once both sockets have their map snapshot: press E-STOP, wait for its ``SafetyState``
    and the register, reset, wait for the drive to be enabled again, ~0.1 s pause; for
    ``seconds``."""
    out = ProbeResult([], [], [], [])
    state_estop = asyncio.Event()
    state_clear = asyncio.Event()
    state_at = [0]
    cookie = await asyncio.to_thread(login, target.base)
    operator, viewer = await _ws(target, cookie), await _ws(target, cookie)

    snapshots = {"operator": asyncio.Event(), "viewer": asyncio.Event()}

    def snapshot(who: str, frame: bytes) -> None:
        if not snapshots[who].is_set() and isinstance(pb.decode(frame), pb.MapSnapshot):
            snapshots[who].set()

    async def read_operator() -> None:
        with contextlib.suppress(Exception):
            async for frame in operator:
                if isinstance(frame, bytes):
                    snapshot("operator", frame)
                elif '"SafetyState"' in frame:
                    if json.loads(frame)["estop"]:
                        if not state_estop.is_set():
                            state_at[0] = time.monotonic_ns()
                        state_estop.set()
                    else:
                        state_clear.set()

    async def read_viewer() -> None:
        with contextlib.suppress(Exception):
            async for frame in viewer:
                if isinstance(frame, bytes):
                    snapshot("viewer", frame)
                elif frame.startswith('{"type":"Pose"'):
                    out.pose_ns.append(time.monotonic_ns())

    readers = [asyncio.create_task(read_operator()), asyncio.create_task(read_viewer())]
    try:
        if not await asyncio.to_thread(plc.enabled.wait, 30):
            raise RuntimeError("the PLC never saw the drive enabled")
        # Both consoles show the map before the first press (a console that has just
        # connected first receives the whole map; its frames queue behind it).
        await asyncio.wait_for(asyncio.gather(*(e.wait() for e in snapshots.values())), 120)
        out.pose_ns.clear()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            state_estop.clear()
            t0 = time.monotonic_ns()
            await operator.send(json.dumps({"type": "EStop", "reason": "bench"}))
            out.sent_ns.append(t0)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(state_estop.wait(), 30)
            out.state_ns.append(state_at[0] if state_estop.is_set() else 0)
            seen = await asyncio.to_thread(plc.disabled.wait, 30)
            out.register_ns.append(plc.disabled_at_ns if seen else 0)
            state_clear.clear()
            await operator.send(json.dumps({"type": "EStopReset"}))
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(state_clear.wait(), 30)
            # Wait until the PLC sees the drive enabled again before the next press.
            await asyncio.to_thread(plc.enabled.wait, 30)
            await asyncio.sleep(0.1)
    finally:
        for r in readers:
            r.cancel()
        for c in (operator, viewer):
            with contextlib.suppress(Exception):
                await c.close()
    return out


def probe_main(conn: Connection) -> None:
    """The probe's process (see the module docstring)."""
    with PlcProcess() as plc:
        conn.send(plc.url)
        job = conn.recv()
        if job is not None:
            target, seconds = job
            conn.send(asyncio.run(estop_cycles(target, plc, seconds)))
            conn.recv()  # None: the server has stopped; the PLC may go


# ----------------------------------------------------------------------------- loads

Ready = Callable[[], None]


async def heavy_revision(target: Target, stop: asyncio.Event, ready: Ready) -> None:
    """The issue's 1024-point 5 m brush (refused) and a 1 m one committed, undone and redone."""
    pts = [[i * 0.02, (i % 2) * 0.02] for i in range(1024)]
    heavy = {"shapes": [{"kind": "brush", "points_m": pts, "radius_m": 5.0, "value": "occupied"}]}
    ok = {"shapes": [{"kind": "brush", "points_m": pts, "radius_m": 1.0, "value": "occupied"}]}
    cookie = await asyncio.to_thread(login, target.base)
    async with httpx.AsyncClient(base_url=target.base, headers={"Origin": target.base}, timeout=60) as c:
        c.cookies.set("amr_session", cookie)
        ready()
        while not stop.is_set():
            await c.post("/api/revisions", json=heavy)
            await c.post("/api/revisions", json=ok)
            await c.post("/api/revisions/undo")
            await c.post("/api/revisions/redo")


async def big_map(target: Target, stop: asyncio.Event, ready: Ready) -> None:
    """The largest legal map uploaded, then two clients looping ``map.png`` and ``map.zip``."""
    from mapping import mapfiles
    from mapping.grid import OccupancyGrid
    from server.http.map import MAX_MAP_CELLS

    side = int(MAX_MAP_CELLS**0.5)
    occ = np.full((side, side), -1, np.int8)
    occ[::7, :] = 100
    occ[:, ::11] = 0
    body = mapfiles.map_zip_bytes(OccupancyGrid.from_occupancy(occ, 0.05, -side * 0.025, -side * 0.025))
    cookie = await asyncio.to_thread(login, target.base)

    def client() -> httpx.AsyncClient:
        c = httpx.AsyncClient(base_url=target.base, headers={"Origin": target.base}, timeout=120)
        c.cookies.set("amr_session", cookie)
        return c

    async def loop(path: str) -> None:
        async with client() as c:
            while not stop.is_set():
                await c.get(path)

    async with client() as c:
        (await c.post("/api/map", files={"file": ("m.zip", io.BytesIO(body))})).raise_for_status()
    ready()
    await asyncio.gather(loop("/api/map.png"), loop("/api/map.zip"))


async def logins(target: Target, stop: asyncio.Event, ready: Ready) -> None:
    """Four clients, each from its own loopback address, looping correct logins."""

    async def one(i: int) -> None:
        transport = httpx.AsyncHTTPTransport(local_address=f"127.0.2.{i + 1}")
        async with httpx.AsyncClient(
            base_url=target.base, headers={"Origin": target.base}, timeout=60, transport=transport
        ) as c:
            while not stop.is_set():
                r = await c.post("/api/login", json={"username": USER, "password": PASSWORD})
                if r.status_code == 503:
                    await asyncio.sleep(0.05)

    ready()
    await asyncio.gather(*(one(i) for i in range(4)))


async def viewer_flood(target: Target, stop: asyncio.Event, ready: Ready) -> None:
    """One viewer opening 64 websockets (as many as the caps let in) and reading them all."""
    cookie = await asyncio.to_thread(login, target.base, VIEWER, VIEWER_PASSWORD)
    conns: list[Any] = []
    for _ in range(64):
        try:
            conns.append(await _ws(target, cookie))
        except Exception:  # refused: the per-user cap
            continue
    tasks = [asyncio.create_task(_read_all(conn)) for conn in conns]
    ready()
    await stop.wait()
    for t in tasks:
        t.cancel()
    await asyncio.gather(*(conn.close() for conn in conns), return_exceptions=True)


async def _read_all(conn: Any) -> None:
    with contextlib.suppress(Exception):
        async for _ in conn:
            pass


async def unauth_body(target: Target, stop: asyncio.Event, ready: Ready) -> None:
    """Four clients at a time sending 200 MiB JSON bodies without a session."""
    head = (
        f"POST /api/recording HTTP/1.1\r\nHost: 127.0.0.1:{target.port}\r\nOrigin: {target.base}\r\n"
        f"Content-Type: application/json\r\nContent-Length: {200 * 1024 * 1024}\r\n\r\n"
    ).encode()
    chunk = b"[" * 65536

    async def one() -> None:
        while not stop.is_set():
            with contextlib.suppress(OSError):
                reader, writer = await asyncio.open_connection("127.0.0.1", target.port)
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

    ready()
    await asyncio.gather(*(one() for _ in range(4)))


Load = Callable[[Target, asyncio.Event, Ready], Coroutine[Any, Any, None]]
LOADS: dict[str, Load | None] = {
    "idle": None,
    "heavy_revision": heavy_revision,
    "big_map_download": big_map,
    "login_loop": logins,
    "viewer_flood": viewer_flood,
    "unauth_body": unauth_body,
}


async def _run_load(load: Load, target: Target, stop_flag: _Flag, ready_flag: _Flag) -> None:
    stop = asyncio.Event()
    task = asyncio.create_task(load(target, stop, ready_flag.set))
    # ``stop_flag`` is the parent's multiprocessing event, which asyncio cannot await.
    while not stop_flag.is_set() and not task.done():  # noqa: ASYNC110
        await asyncio.sleep(STOP_POLL_S)
    failed_early = task.done()
    stop.set()
    done, _ = await asyncio.wait({task}, timeout=30)
    if not done:  # a slow teardown (closing sockets on a busy machine) is not a failed load
        print("bench: a control load did not stop within 30 s; cancelled", file=sys.stderr)
        task.cancel()
        return
    if failed_early or task.exception() is not None:
        task.result()  # a load that failed fails its process (exit code 1)


def load_main(name: str, target: Target, stop: _Flag, ready: _Flag) -> None:
    """One load's process (see the module docstring)."""
    load = LOADS[name]
    if load is None:
        ready.set()
        return
    asyncio.run(_run_load(load, target, stop, ready))
