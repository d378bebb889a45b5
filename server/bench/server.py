"""Section ``server`` of ``amr-console bench``: streaming latency, bandwidth, command latency.

* ``server_scan_to_delta_ms``: a scan integrated (the runtime's scan hook, right after the
  hub was told about the changed tiles) -> the ``MapTiles`` frame carrying that map version
  received by a websocket client; p50/p99 over every (frame, client) with 1 and with 20
  viewers, 10 Hz scans from the in-process simulated robot turning in place.
  ``20_viewers_recomposing``: the same while every submap is moved once a second, so the
  map is re-composed (off the loop) and streamed about once a second
  (``server_recompositions``).
* ``server_stream_bytes_per_s`` vs ``server_full_map_bytes_per_s``: bytes one viewer
  receives per second while mapping, against a compressed full snapshot on every scan;
  ``server_stream_ratio`` is their quotient (target <= 0.05).
* ``server_drive_to_register_ms``: a drive command (deadman released) received by the
  server -> the PLC emulator's track-speed holding register reads zero, through the real
  PLC driver over a pty (``serve --sim``); p50/p99 at the default 20 Hz poll.

The server, the simulated robot and the clients share this process (the server on its own
thread and event loop), so the figures include the clients' own decoding cost.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import struct
import tempfile
import threading
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from server.app_state import get_state
from server.bench.inputs import with_inputs

_TILES_VERSION = struct.Struct("<q")
USER, PASSWORD = "bench", "bench-password"


@dataclasses.dataclass
class _Server:
    base: str
    port: int
    app: Any
    loop: asyncio.AbstractEventLoop

    def call(self, fn: Any) -> Any:
        """Run ``fn()`` on the server's loop and return its result."""
        fut: Any = asyncio.run_coroutine_threadsafe(_call(fn), self.loop)
        return fut.result(10)


async def _call(fn: Any) -> Any:
    return fn()


@contextlib.contextmanager
def _serve(
    state: Path,
    feed: str,
    poll_hz: float = 20.0,
    start_devices: Any = None,
    autonomy: Any = None,
    control_rt_priority: int = 0,
) -> Iterator[_Server]:
    import uvicorn

    from server.app import USERS_FILE, create_app
    from server.http.auth import UserStore
    from server.settings import DeviceSettings, PlcSettings, ServerSettings, Settings, SimSettings

    state.mkdir(parents=True)
    UserStore(state / USERS_FILE).set_user(USER, PASSWORD, "operator")
    with __import__("socket").socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    settings = Settings(
        server=ServerSettings(
            port=port,
            state_dir=str(state),
            sim=True,
            viz3d=False,
            control_rt_priority=control_rt_priority,
        ),
        sim=SimSettings(feed=feed),  # type: ignore[arg-type]
        devices=DeviceSettings(plc=PlcSettings(poll_hz=poll_hz)),
    )
    if autonomy is not None:  # a server.control.autonomy_config.AutonomyConfig
        settings = dataclasses.replace(settings, autonomy=autonomy)
    app = create_app(settings, start_devices=start_devices)
    config = uvicorn.Config(
        app, host="127.0.0.1", port=port, log_level="warning", ws_per_message_deflate=False
    )
    server = uvicorn.Server(config)
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_until_complete, args=(server.serve(),), daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("bench server did not start")
        time.sleep(0.01)
    try:
        yield _Server(f"http://127.0.0.1:{port}", port, app, loop)
    finally:
        server.should_exit = True
        thread.join(30)
        loop.close()


def _cookie(srv: _Server) -> str:
    r = httpx.post(
        f"{srv.base}/api/login", json={"username": USER, "password": PASSWORD}, headers={"Origin": srv.base}
    )
    r.raise_for_status()
    return str(r.cookies["amr_session"])


@contextlib.asynccontextmanager
async def _clients(srv: _Server, n: int) -> AsyncIterator[list[Any]]:
    from websockets.asyncio.client import connect
    from websockets.typing import Origin

    cookie = _cookie(srv)
    conns = [
        await connect(
            f"ws://127.0.0.1:{srv.port}/ws",
            origin=Origin(srv.base),
            additional_headers={"Cookie": f"amr_session={cookie}"},
            max_size=2**24,
        )
        for _ in range(n)
    ]
    try:
        yield conns
    finally:
        for c in conns:
            await c.close()


def _pct(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50": float("nan"), "p99": float("nan"), "n": 0}
    a = np.asarray(values)
    return {
        "p50": round(float(np.percentile(a, 50)), 2),
        "p99": round(float(np.percentile(a, 99)), 2),
        "n": len(a),
    }


async def _operator_turning(conn: Any, stop: asyncio.Event) -> None:
    await conn.send(json.dumps({"type": "TakeLease"}))
    # a new holder starts disarmed: release the deadman first
    await conn.send(
        json.dumps({"type": "Drive", "seq": 1, "deadman": False, "linear_mps": 0, "angular_radps": 0})
    )
    seq = 2
    while not stop.is_set():
        msg = {"type": "Drive", "seq": seq, "deadman": True, "linear_mps": 0.0, "angular_radps": 0.4}
        await conn.send(json.dumps(msg))
        seq += 1
        await asyncio.sleep(0.05)
    await conn.send(
        json.dumps({"type": "Drive", "seq": seq, "deadman": False, "linear_mps": 0, "angular_radps": 0})
    )


def _shift_submaps(runtime: Any, sign: float) -> None:
    """A stand-in loop closure (on the server loop): every submap moves 0.3 m and 1 degree,
    so the next scan starts a re-composition of all of them."""
    from mapping.submaps import BASE_KEY
    from mapping.types import Pose2D

    store = runtime.mapper.submaps
    for sub in store.submaps.values():
        if sub.key != BASE_KEY:
            p = sub.pose
            sub.pose = Pose2D(p.x_m + 0.3 * sign, p.y_m, p.theta_rad + 0.0175 * sign)
    store.dirty = True


async def _scan_to_delta(
    srv: _Server, viewers: int, seconds: float, closure_every_s: float | None = None
) -> tuple[list[float], list[int], int]:
    """Latencies (ms) over all viewers; bytes received by viewer 0 (all, map frames only);
    scans integrated. ``closure_every_s``: also move every submap that often (a
    re-composition after each)."""
    integrated: dict[int, int] = {}
    runtime = get_state(srv.app).need_runtime()

    def hook(_stamp: int) -> None:
        integrated[runtime.hub.stream.version] = time.monotonic_ns()

    srv.call(lambda: runtime.scan_listeners.append(hook))
    latencies: list[float] = []
    received = [0, 0]
    scans0 = runtime.scans_integrated
    stop = asyncio.Event()
    async with _clients(srv, viewers + 1) as conns:
        operator, views = conns[0], conns[1:]

        async def read(i: int, conn: Any) -> None:
            with contextlib.suppress(Exception):
                async for frame in conn:
                    now = time.monotonic_ns()
                    if i == 0:
                        received[0] += len(frame)
                        if isinstance(frame, bytes) and frame[0] in (1, 2):
                            received[1] += len(frame)
                    if isinstance(frame, bytes) and frame[0] == 2:
                        (version,) = _TILES_VERSION.unpack_from(frame, 4)
                        t = integrated.get(version)
                        if t is not None and not stop.is_set():
                            latencies.append((now - t) / 1e6)

        async def drain(conn: Any) -> None:
            with contextlib.suppress(Exception):
                async for _ in conn:
                    pass

        readers = [asyncio.create_task(read(i, c)) for i, c in enumerate(views)]
        readers.append(asyncio.create_task(drain(operator)))
        driver = asyncio.create_task(_operator_turning(operator, stop))
        await asyncio.sleep(1.0)  # snapshots sent, mapping under way
        latencies.clear()
        received[0] = received[1] = 0
        scans0 = runtime.scans_integrated
        if closure_every_s is None:
            await asyncio.sleep(seconds)
        else:
            end = time.monotonic() + seconds
            sign = 1.0
            while time.monotonic() < end:
                srv.call(lambda s=sign: _shift_submaps(runtime, s))
                sign = -sign
                await asyncio.sleep(min(closure_every_s, max(0.0, end - time.monotonic())))
            # On a loaded machine the last closure may still be waiting for its scan or its
            # worker: let it land (the latencies are no longer recorded), for the count.
            settle = time.monotonic() + 10.0
            while (runtime.mapper.recompose_due or runtime.recomposer.running) and time.monotonic() < settle:
                stop.set()
                await asyncio.sleep(0.05)
        stop.set()
        scans = runtime.scans_integrated - scans0
        total = list(received)
        await driver
        for r in readers:
            r.cancel()
    srv.call(lambda: runtime.scan_listeners.remove(hook))
    return latencies, total, scans


async def _drive_to_register(srv: _Server, cycles: int) -> list[float]:
    runtime = get_state(srv.app).need_runtime()
    emulator = runtime.sim.plc_emulator if runtime.sim is not None else None
    if emulator is None:
        raise RuntimeError("drive -> register needs the pty feed (the PLC emulator)")
    received: dict[int, int] = {}
    original = runtime.handle

    def timed(ch: Any, msg: Any, reply: Any) -> None:
        if getattr(msg, "deadman", True) is False:
            received[msg.seq] = time.monotonic_ns()
        original(ch, msg, reply)

    srv.call(lambda: setattr(runtime, "handle", timed))
    out: list[float] = []

    async def register_zero_after(t0: int) -> int:
        while True:
            cmds = await emulator.read_holding_commands()
            if cmds.left_speed_mps == 0.0:
                return time.monotonic_ns()
            await asyncio.sleep(0.0005)

    async with _clients(srv, 1) as (conn,):
        drain = asyncio.create_task(_drain(conn))
        await conn.send(json.dumps({"type": "TakeLease"}))
        # A new holder starts disarmed, and a device still connecting counts as faulted:
        # wait for the devices, then release the deadman once.
        deadline = time.monotonic() + 15
        while any("fault" in r for r in srv.call(lambda: runtime.safety_state.reasons)):
            if time.monotonic() > deadline:
                raise RuntimeError("devices not up")
            await asyncio.sleep(0.02)
        await conn.send(
            json.dumps({"type": "Drive", "seq": 1, "deadman": False, "linear_mps": 0, "angular_radps": 0})
        )
        seq = 2
        for _ in range(cycles):
            for _ in range(8):  # hold the deadman 0.4 s: the tracks move
                msg = {"type": "Drive", "seq": seq, "deadman": True, "linear_mps": 0.3, "angular_radps": 0.0}
                await conn.send(json.dumps(msg))
                seq += 1
                await asyncio.sleep(0.05)
            cmds = asyncio.run_coroutine_threadsafe(emulator.read_holding_commands(), srv.loop).result(5)
            if cmds.left_speed_mps == 0.0:
                continue  # not moving (e.g. the first cycle's re-arm): nothing to time
            release = seq
            await conn.send(
                json.dumps(
                    {"type": "Drive", "seq": seq, "deadman": False, "linear_mps": 0, "angular_radps": 0}
                )
            )
            seq += 1
            # The register reads zero only after the server has handled the release.
            t_zero = asyncio.run_coroutine_threadsafe(register_zero_after(0), srv.loop).result(5)
            if release in received:
                out.append((t_zero - received[release]) / 1e6)
            await asyncio.sleep(0.1)
        drain.cancel()
    return out


async def _drain(conn: Any) -> None:
    with contextlib.suppress(Exception):
        async for _ in conn:
            pass


def run(quick: bool, *, seconds: float | None = None, cycles: int | None = None) -> dict[str, Any]:
    """The server figures (see the module docstring); ``quick`` shortens every run;
    ``seconds`` (each streaming run) and ``cycles`` (drive commands per poll rate) override it."""
    seconds = seconds or (3.0 if quick else 15.0)
    cycles = cycles or (5 if quick else 40)
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="amr-bench-") as tmp:
        with _serve(Path(tmp) / "direct", "direct") as srv:
            lat1, (all1, map1), scans = asyncio.run(_scan_to_delta(srv, 1, seconds))
            lat20, _, _ = asyncio.run(_scan_to_delta(srv, 20, seconds))
            runtime = get_state(srv.app).need_runtime()
            done0 = runtime.recomposer.compositions
            lat20r, _, _ = asyncio.run(_scan_to_delta(srv, 20, seconds, closure_every_s=1.0))
            recomposed = runtime.recomposer.compositions - done0
            last_run_ms = runtime.recomposer.last_run_s * 1e3
            snapshot = len(srv.call(lambda: get_state(srv.app).need_hub().stream.snapshot_frame()))
            grid = get_state(srv.app).need_runtime().mapper.grid
            raw = grid.width * grid.height
        out["server_scan_to_delta_ms"] = {
            "1_viewer": _pct(lat1),
            "20_viewers": _pct(lat20),
            "20_viewers_recomposing": _pct(lat20r),
        }
        out["server_recompositions"] = {"count": recomposed, "last_run_ms": round(last_run_ms, 1)}
        map_bps = map1 / seconds
        full_z_bps = snapshot * scans / seconds
        full_raw_bps = raw * scans / seconds
        out["server_stream_bytes_per_s"] = {"all_frames": round(all1 / seconds), "map_frames": round(map_bps)}
        out["server_full_map_bytes_per_s"] = {"raw_int8": round(full_raw_bps), "zlib": round(full_z_bps)}
        out["server_stream_ratio"] = {
            "map_vs_raw": round(map_bps / full_raw_bps, 4) if full_raw_bps else float("nan"),
            "map_vs_zlib": round(map_bps / full_z_bps, 4) if full_z_bps else float("nan"),
        }
        drive: dict[str, Any] = {}
        for hz in (20.0, 50.0):
            with _serve(Path(tmp) / f"pty{hz:.0f}", "pty", poll_hz=hz) as srv:
                drive[f"plc_poll_{hz:.0f}hz"] = _pct(asyncio.run(_drive_to_register(srv, cycles)))
        out["server_drive_to_register_ms"] = drive
    return with_inputs(
        "server",
        out,
        {
            "server_scan_to_delta_ms": f"serve with the in-process simulated robot (sim feed direct, "
            f"default world) turning in place, 10 Hz scans, {seconds:g} s with 1 and with 20 viewers; "
            "20_viewers_recomposing: every submap moved once a second (a re-composition each)",
            "server_recompositions": "re-compositions swapped in during the recomposing run, and the "
            "worker time of the last one",
            "server_stream_*": f"the same 1-viewer run ({scans} scans in {seconds:g} s)",
            "server_full_map_bytes_per_s": f"a full snapshot of that run's {raw}-cell map "
            f"on each of its {scans} scans",
            "server_drive_to_register_ms": f"serve --sim (EmbeddedSim, PLC emulator over a pty), "
            f"{cycles} deadman-release cycles per PLC poll rate",
        },
    )
