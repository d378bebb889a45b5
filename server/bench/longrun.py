"""A long ``serve --sim`` drive that samples memory and the mapper's state sizes.

``python -m server.bench.longrun --minutes 120 --csv /tmp/longrun/run.csv``

A real ``amr-console serve --sim`` child process (its own temporary state dir, a free
loopback port, ``--pose scanmatch``), logged in over HTTP like the console; one websocket
client takes the control lease and behaves like the holder's console (a ``Drive`` release
at 10 Hz, a ``Pong`` for every ``Ping``). It sends autonomy ``Goal``s to random free cells
of the live map (``/api/map.pgm``, at least ``--clearance-m`` from anything not free and
at least 1.5 m from the robot). For the first ``--explore-minutes`` (10) it runs the
frontier exploration (``Explore``, started again when a fault or a block ended it, up to 20
times); if it ends earlier (no frontier left), goals are drawn from the map
re-read before each goal. After that the pool of goal cells is frozen, so the robot stays
in a known area for the rest of the run (what the keyframe store must stay flat for). A
goal that ends (reached, failed, cancelled), is blocked for ``--blocked-s`` or is not
reached within ``--goal-timeout-s`` is replaced by the next; a pause (the link judged lost
on a loaded machine) is resumed.

Every ``--sample-s`` (60 s) one CSV row is appended and flushed, so a partial run is still
a result: wall seconds since the server started, the server process's RSS and peak RSS
(``/proc/PID/status`` VmRSS / VmHWM, KiB) and CPU seconds (``/proc/PID/stat``), and
``GET /api/mapping/stats`` (scans integrated, submaps, keyframes, graph edges, loop edges,
per-scan trajectory entries, keyframes merged, loops closed), plus goals sent/reached, the
distance driven (the streamed ``Pose``) and the 1-minute load average. The server's output
goes to ``<csv>.serve.log``.

The server runs with ``autonomy.link_timeout_s = 2`` (a TOML in the state dir): on a loaded
machine the client's 10 Hz messages can stall past the default 0.25 s, which would pause
every mission; link loss is not what this run measures.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import numpy.typing as npt

from server.bench.console import _free_port

U8Array = npt.NDArray[np.uint8]
FloatArray = npt.NDArray[np.float64]
USER = ("longrun", "longrun-password-1")
COLUMNS = [
    "elapsed_s",
    "rss_kib",
    "hwm_kib",
    "cpu_s",
    "scans_integrated",
    "submaps",
    "keyframes",
    "graph_edges",
    "loop_edges",
    "trajectory_scans",
    "keyframes_merged",
    "loops_closed",
    "goals_sent",
    "goals_reached",
    "driven_m",
    "load_1min",
]


def proc_memory_kib(pid: int) -> tuple[int, int]:
    """(VmRSS, VmHWM) of ``pid`` in KiB, from ``/proc/PID/status``."""
    rss = hwm = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss = int(line.split()[1])
        elif line.startswith("VmHWM:"):
            hwm = int(line.split()[1])
    return rss, hwm


def proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` (``/proc/PID/stat`` fields 14 and 15)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def parse_pgm(data: bytes) -> U8Array:
    """A binary PGM (P5, maxval < 256) as rows, top row first."""
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:
        while data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end : end + 1].isspace():
            end += 1
        tokens.append(data[pos:end])
        pos = end
    if tokens[0] != b"P5":
        raise ValueError(f"not a binary PGM: {tokens[0]!r}")
    width, height = int(tokens[1]), int(tokens[2])
    pixels = np.frombuffer(data, dtype=np.uint8, count=width * height, offset=pos + 1)
    return pixels.reshape(height, width)


def goal_cells(
    pgm: U8Array, resolution_m: float, origin: tuple[float, float], clearance_m: float
) -> FloatArray:
    """World (x_m, y_m) of the free cells (254) at least ``clearance_m`` from any other."""
    from scipy.ndimage import distance_transform_edt

    free = pgm == 254
    clear = distance_transform_edt(free) * resolution_m >= clearance_m
    rows, cols = np.nonzero(clear)
    height = pgm.shape[0]
    x = origin[0] + (cols + 0.5) * resolution_m
    y = origin[1] + (height - 1 - rows + 0.5) * resolution_m
    return np.stack([x, y], axis=1)


class _Holder:
    """The lease holder's console: Drive releases, Pongs, the latest state messages."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.autonomy: dict[str, Any] | None = None
        self.pose: tuple[float, float] | None = None
        self.driven_m = 0.0
        self.changes = 0
        self._tasks = [asyncio.create_task(self._send()), asyncio.create_task(self._read())]

    async def _send(self) -> None:
        seq = 0
        while True:
            seq += 1
            release = {"type": "Drive", "seq": seq, "deadman": False, "linear_mps": 0, "angular_radps": 0}
            await self.conn.send(json.dumps(release))
            await asyncio.sleep(0.1)

    async def _read(self) -> None:
        async for frame in self.conn:
            if not isinstance(frame, str):
                continue
            m = json.loads(frame)
            kind = m.get("type")
            if kind == "Ping":
                await self.conn.send(json.dumps({"type": "Pong", "n": m["n"]}))
            elif kind == "AutonomyState":
                self.autonomy = m
                self.changes += 1
            elif kind == "Pose":
                here = (float(m["x_m"]), float(m["y_m"]))
                if self.pose is not None:
                    self.driven_m += math.dist(here, self.pose)
                self.pose = here

    def check(self) -> None:
        for t in self._tasks:
            if t.done():
                t.result()  # re-raise why the connection ended
                raise RuntimeError("the websocket closed")

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t


class _Run:
    def __init__(self, args: argparse.Namespace, base: str, pid: int, http: httpx.AsyncClient) -> None:
        self.args = args
        self.base = base
        self.pid = pid
        self.http = http
        self.rng = random.Random(args.seed)
        self.pool: FloatArray | None = None
        self.goals_sent = 0
        self.goals_reached = 0
        self._mapped = False

    async def refresh_pool(self) -> None:
        info = (await self.http.get(f"{self.base}/api/map")).json()
        pgm = parse_pgm((await self.http.get(f"{self.base}/api/map.pgm")).content)
        origin = (float(info["origin_x_m"]), float(info["origin_y_m"]))
        cells = goal_cells(pgm, float(info["resolution_m"]), origin, self.args.clearance_m)
        print(f"goal pool: {cells.shape[0]} cells", flush=True)
        if cells.shape[0]:
            self.pool = cells

    def pick(self, here: tuple[float, float] | None) -> tuple[float, float] | None:
        if self.pool is None or self.pool.shape[0] == 0:
            return None
        for _ in range(50):
            x, y = self.pool[self.rng.randrange(self.pool.shape[0])]
            if here is None or math.dist((x, y), here) >= 1.5:
                return float(x), float(y)
        return None

    async def mapped(self, scans: int) -> bool:
        """At least ``scans`` scans integrated (before that a mission sees an empty map)."""
        if self._mapped:
            return True
        stats = (await self.http.get(f"{self.base}/api/mapping/stats")).json()
        self._mapped = int(stats["scans_integrated"]) >= scans
        return self._mapped

    async def sample(self, t0: float, holder: _Holder, writer: Any, fh: Any) -> None:
        rss, hwm = proc_memory_kib(self.pid)
        stats = (await self.http.get(f"{self.base}/api/mapping/stats")).json()
        slam = stats["slam"] or {}
        row = {
            "elapsed_s": round(time.monotonic() - t0, 1),
            "rss_kib": rss,
            "hwm_kib": hwm,
            "cpu_s": round(proc_cpu_s(self.pid), 1),
            "scans_integrated": stats["scans_integrated"],
            "submaps": stats["submaps"],
            "goals_sent": self.goals_sent,
            "goals_reached": self.goals_reached,
            "driven_m": round(holder.driven_m, 1),
            "load_1min": round(os.getloadavg()[0], 2),
        }
        for key in COLUMNS[6:12]:
            row[key] = slam.get(key, "")
        writer.writerow(row)
        fh.flush()
        st = holder.autonomy or {}
        autonomy = [st.get("state"), st.get("ready"), st.get("reason")]
        print(json.dumps({**row, "autonomy": autonomy}), flush=True)

    async def _send_goal(self, holder: _Holder, goal: tuple[float, float]) -> None:
        before = holder.changes
        await holder.conn.send(json.dumps({"type": "Goal", "x_m": goal[0], "y_m": goal[1]}))
        self.goals_sent += 1
        # Wait for the state to name this goal before judging it.
        wait_until = time.monotonic() + 10.0
        while time.monotonic() < wait_until:
            g = (holder.autonomy or {}).get("goal") or {}
            if holder.changes > before and math.isclose(g.get("x_m", math.nan), goal[0], abs_tol=1e-6):
                return
            await asyncio.sleep(0.1)

    async def _start_explore(self, holder: _Holder) -> None:
        before = holder.changes
        await holder.conn.send(json.dumps({"type": "Explore"}))
        wait_until = time.monotonic() + 10.0
        while time.monotonic() < wait_until:
            if holder.changes > before and (holder.autonomy or {}).get("mode") == "explore":
                return
            await asyncio.sleep(0.1)

    async def drive(self, holder: _Holder, t0: float, writer: Any, fh: Any) -> None:
        """Explore until ``explore_minutes`` (goals re-read from the map if the exploration
        ends first), then random goals from the pool frozen at that time."""
        end = t0 + 60.0 * self.args.minutes
        explore_until = t0 + 60.0 * self.args.explore_minutes
        next_sample = time.monotonic()
        deadline = 0.0
        active = exploring = False
        explore_left = 20  # a fault or a block ends an exploration: start it again
        blocked_since: float | None = None
        while time.monotonic() < end:
            holder.check()
            now = time.monotonic()
            if now >= next_sample:
                await self.sample(t0, holder, writer, fh)
                next_sample += self.args.sample_s
            st = holder.autonomy or {}
            state = st.get("state")
            if state == "paused" and active:
                await holder.conn.send(json.dumps({"type": "AutonomyControl", "action": "resume"}))
            ended = state in ("succeeded", "failed", "cancelled", "idle")
            blocked_since = (blocked_since or now) if state == "blocked" else None
            stuck = blocked_since is not None and now - blocked_since > self.args.blocked_s
            if active and (ended or stuck or now > deadline):
                if state == "succeeded" and not exploring:
                    self.goals_reached += 1
                if state == "succeeded" and exploring:
                    # No reachable frontier left; right after the start that means the map
                    # was still empty: explore again.
                    await self.refresh_pool()
                    if self.pool is not None:
                        explore_left = 0
                if not ended:
                    await holder.conn.send(json.dumps({"type": "AutonomyControl", "action": "cancel"}))
                    await asyncio.sleep(1.0)
                active = exploring = False
            if not active and st.get("ready") and await self.mapped(50):
                if now < explore_until and explore_left > 0:
                    explore_left -= 1
                    await self._start_explore(holder)
                    active = exploring = True
                    deadline = explore_until
                else:
                    if self.pool is None or now < explore_until:
                        await self.refresh_pool()
                    goal = self.pick(holder.pose)
                    if goal is not None:
                        await self._send_goal(holder, goal)
                        deadline = time.monotonic() + self.args.goal_timeout_s
                        active = True
            await asyncio.sleep(0.5)
        await self.sample(t0, holder, writer, fh)


def _config_toml(state: Path) -> Path:
    path = state / "longrun.toml"
    path.write_text("[autonomy]\nlink_timeout_s = 2.0\n")
    return path


async def _session(args: argparse.Namespace, base: str, pid: int, running: Any, fh: Any) -> None:
    """Wait for the server, log in, take the lease and drive (see the module docstring)."""
    from websockets.asyncio.client import connect
    from websockets.typing import Origin

    from server.http.auth import COOKIE_NAME

    t0 = time.monotonic()
    async with httpx.AsyncClient(timeout=60.0) as http:
        deadline = time.monotonic() + 180.0
        while True:
            if not running():
                raise RuntimeError("serve --sim exited; see its log")
            with contextlib.suppress(httpx.HTTPError):
                if (await http.get(f"{base}/api/health")).status_code == 200:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError("serve --sim did not come up in 180 s")
            await asyncio.sleep(0.5)
        login = {"username": USER[0], "password": USER[1]}
        r = await http.post(f"{base}/api/login", json=login, headers={"Origin": base})
        r.raise_for_status()
        cookie = r.cookies[COOKIE_NAME]
        http.cookies.set(COOKIE_NAME, cookie)
        conn = await connect(
            f"ws://{base.removeprefix('http://')}/ws",
            origin=Origin(base),
            additional_headers={"Cookie": f"{COOKIE_NAME}={cookie}"},
            max_size=2**24,
        )
        await conn.send(json.dumps({"type": "TakeLease"}))
        holder = _Holder(conn)
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        fh.flush()
        try:
            await _Run(args, base, pid, http).drive(holder, t0, writer, fh)
        finally:
            await holder.stop()
            await conn.close()


def _run(args: argparse.Namespace) -> int:
    from server.app import USERS_FILE
    from server.http.auth import UserStore

    out = Path(args.csv)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="amr-longrun-") as tmp:
        state = Path(tmp)
        UserStore(state / USERS_FILE).set_user(*USER, "operator")
        port = _free_port()
        cmd = [sys.executable, "-m", "server", "serve", "--sim", "--host", "127.0.0.1", "--port", str(port)]
        cmd += ["--state-dir", str(state), "--pose", "scanmatch", "--config", str(_config_toml(state))]
        with open(f"{out}.serve.log", "w") as log, open(out, "w", newline="") as fh:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
            # A SIGTERM to this tool still stops the server (through the finally below).
            signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
            try:
                running = lambda: proc.poll() is None  # noqa: E731
                asyncio.run(_session(args, f"http://127.0.0.1:{port}", proc.pid, running, fh))
            finally:
                proc.terminate()
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m server.bench.longrun", description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=10.0, help="how long to drive (default 10)")
    p.add_argument("--csv", default="/tmp/longrun/longrun.csv", help="where the samples go")
    p.add_argument("--sample-s", type=float, default=60.0, help="seconds between samples (default 60)")
    p.add_argument(
        "--explore-minutes", type=float, default=10.0, help="explore, then freeze goals (default 10)"
    )
    p.add_argument("--goal-timeout-s", type=float, default=120.0, help="replace a goal after this")
    p.add_argument("--blocked-s", type=float, default=30.0, help="a goal blocked this long is replaced")
    p.add_argument("--clearance-m", type=float, default=0.6, help="goal cells this far from non-free cells")
    p.add_argument("--seed", type=int, default=1)
    return _run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
