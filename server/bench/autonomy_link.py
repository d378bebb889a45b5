"""Section ``autonomy_link`` of ``amr-console bench``: what the robot does when the operator's
link drops during autonomy (``docs/autonomy.md``).

``serve --sim`` with the pty feed runs on its own thread and loop (the real PLC driver over
a pty against the PLC emulator); the client on this thread behaves like the console holding
the lease (a ``Drive`` release at 15 Hz, a ``Pong`` for every ``Ping``), sends a ``Goal``
and, once the robot is under way, goes silent with the socket left open (a radio drop).

* ``autonomy_link_stop_ms``: ``link_behaviour = "stop"`` (default ``link_timeout_s``):
  from the client's last message to the first sample of the PLC emulator's track registers
  reading zero (sampled every 5 ms by the sim handle), p50/max over the repetitions. The
  target is 300 ms plus one PLC poll (50 ms).
* ``autonomy_link_retreat_*``: ``link_behaviour = "retreat"``: the client's messages first
  thin to one every 0.4 s (a poor link) for 0.8 m, then stop. ``end_m``: the distance of
  the robot's (mapper) pose when the retreat ended from the newest trail point recorded with
  a good link; ``lost_past_m``: how far past that point the link was lost.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from server.app_state import get_state
from server.bench.server import _clients, _serve, _Server
from server.control.autonomy_config import AutonomyConfig


class _Console:
    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.seq = 0
        self.period_s = 1 / 15
        self.silent = False
        self.last_sent_ns = 0
        self.states: list[dict[str, Any]] = []
        self._tasks = [asyncio.create_task(self._send()), asyncio.create_task(self._read())]

    async def _send(self) -> None:
        while True:
            if not self.silent:
                self.seq += 1
                msg = {
                    "type": "Drive",
                    "seq": self.seq,
                    "deadman": False,
                    "linear_mps": 0,
                    "angular_radps": 0,
                }
                await self.conn.send(json.dumps(msg))
                self.last_sent_ns = time.monotonic_ns()
            await asyncio.sleep(self.period_s)

    async def _read(self) -> None:
        async for frame in self.conn:
            if not isinstance(frame, str):
                continue
            m = json.loads(frame)
            if m["type"] == "Ping" and not self.silent:
                await self.conn.send(json.dumps({"type": "Pong", "n": m["n"]}))
            elif m["type"] == "AutonomyState":
                self.states.append(m)

    @property
    def state(self) -> dict[str, Any] | None:
        return self.states[-1] if self.states else None

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t


async def _until(pred: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        await asyncio.sleep(0.005)
    raise RuntimeError(f"autonomy_link bench: timed out waiting for {what}")


def _rt(srv: _Server) -> Any:
    return get_state(srv.app).need_runtime()


def _moving(srv: _Server) -> bool:
    c = _rt(srv).sim.plc_commands()
    return bool(c.left_speed_mps or c.right_speed_mps)


def _final_zero(srv: _Server, t_ns: int) -> int | None:
    """When the registers went to zero for good after ``t_ns`` (the history holds changes
    only, so it is its last entry; a zero in passing, between two commands, is not it)."""
    history = list(_rt(srv).sim.track_history)
    if history and history[-1][0] > t_ns and history[-1][1:] == (0.0, 0.0):
        return int(history[-1][0])
    return None


def _pose(srv: _Server) -> tuple[float, float, float]:
    p = _rt(srv).mapper.pose
    return p.x_m, p.y_m, p.theta_rad


async def _start(srv: _Server, con: _Console, x: float, y: float) -> None:
    await con.conn.send(json.dumps({"type": "Goal", "x_m": x, "y_m": y, "theta_rad": None}))
    try:
        await _until(lambda: _moving(srv), 30, "autonomous motion")
    except RuntimeError as exc:
        raise RuntimeError(f"{exc}; autonomy {con.state}; safety {_rt(srv).safety.state.reasons}") from None


async def _stop_trials(srv: _Server, n: int) -> list[float]:
    out: list[float] = []
    async with _clients(srv, 1) as (conn,):
        await conn.send(json.dumps({"type": "TakeLease"}))
        con = _Console(conn)
        try:
            await _until(lambda: _rt(srv).autonomy.ready and _rt(srv).scans_integrated > 20, 120, "ready")
            x0, y0, th = _pose(srv)
            ends = [(x0 + 2.5 * math.cos(th), y0 + 2.5 * math.sin(th)), (x0, y0)]
            for i in range(n):
                await _start(srv, con, *ends[i % 2])
                px, py, _ = _pose(srv)
                await _until(lambda px=px, py=py: math.dist(_pose(srv)[:2], (px, py)) > 0.3, 30, "under way")
                con.silent = True
                await asyncio.sleep(0)
                t_drop = con.last_sent_ns
                try:
                    await _until(lambda: con.state and con.state["state"] == "paused", 5, "paused")
                except RuntimeError as exc:
                    raise RuntimeError(f"{exc}: {con.state}") from None
                zero = await _until(lambda t=t_drop: _final_zero(srv, t), 5, "zero at the registers")
                out.append((zero - t_drop) / 1e6)
                con.silent = False
                await conn.send(json.dumps({"type": "AutonomyControl", "action": "cancel"}))
                await _until(lambda: con.state and con.state["state"] == "cancelled", 5, "cancelled")
        finally:
            await con.stop()
    return out


async def _retreat(srv: _Server) -> dict[str, float]:
    async with _clients(srv, 1) as (conn,):
        await conn.send(json.dumps({"type": "TakeLease"}))
        con = _Console(conn)
        try:
            await _until(lambda: _rt(srv).autonomy.ready and _rt(srv).scans_integrated > 20, 120, "ready")
            x0, y0, th = _pose(srv)
            await _start(srv, con, x0 + 5.0 * math.cos(th), y0 + 5.0 * math.sin(th))
            await _until(lambda: math.dist(_pose(srv)[:2], (x0, y0)) > 1.0, 30, "1 m under way")
            con.period_s = 0.4
            x1, y1, _ = _pose(srv)
            await _until(lambda: math.dist(_pose(srv)[:2], (x1, y1)) > 0.8, 30, "0.8 m on a poor link")
            con.silent = True
            await _until(lambda: con.state and con.state["mode"] == "retreat", 10, "retreat")
            good = [p for p in _rt(srv).autonomy.link.trail if p.good][-1]
            lost = _pose(srv)
            await _until(
                lambda: con.state and con.state["state"] in ("succeeded", "failed", "cancelled"), 60, "end"
            )
            await _until(lambda: not _moving(srv), 5, "standstill")
            end = _pose(srv)
            return {
                "end_m": round(math.dist(end[:2], (good.x_m, good.y_m)), 3),
                "lost_past_m": round(math.dist(lost[:2], (good.x_m, good.y_m)), 3),
                "reached": float(con.state is not None and con.state["state"] == "succeeded"),
            }
        finally:
            con.silent = False
            await con.stop()


def run(quick: bool) -> dict[str, Any]:
    """The link-loss figures (see the module docstring)."""
    from server.bench.inputs import with_inputs

    n = 2 if quick else 6
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="amr-bench-") as tmp:
        with _serve(Path(tmp) / "stop", "pty", autonomy=AutonomyConfig()) as srv:
            ms = asyncio.run(_stop_trials(srv, n))
        out["autonomy_link_stop_ms"] = {
            "p50": round(sorted(ms)[len(ms) // 2], 1),
            "max": round(max(ms), 1),
            "all": [round(v, 1) for v in ms],
            "link_timeout_ms": AutonomyConfig().link_timeout_s * 1e3,
        }
        cfg = AutonomyConfig(link_behaviour="retreat", link_timeout_s=0.6)
        with _serve(Path(tmp) / "retreat", "pty", autonomy=cfg) as srv:
            out["autonomy_link_retreat"] = asyncio.run(_retreat(srv))
    out["autonomy_link_load_avg_1min"] = round(os.getloadavg()[0], 2)
    return with_inputs(
        "autonomy_link",
        out,
        {
            "autonomy_link_stop_ms": f"{n} goals 2.5 m apart in serve --sim (pty feed, seed 1), link dropped "
            "0.3 m under way; default [autonomy]",
            "autonomy_link_retreat": "one 5 m goal in serve --sim, link poor after 1 m (0.4 s gaps), silent "
            "after 0.8 m more; link_behaviour retreat, link_timeout_s 0.6",
            "autonomy_link_load_avg_1min": "os.getloadavg() after the runs",
        },
    )
