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

The server runs in the bench's process (its main loop on a thread of its own, and its
control thread); the probe (operator and viewer, with the PLC emulator as its child) and
each load run in processes of their own (``server.bench.control_clients``), as a browser
and an attacker would, so the figures measure the server's process only.
The server's control thread runs under ``SCHED_FIFO`` (``RT_PRIORITY``, the ``[server]
control_rt_priority`` setting; ``control_realtime`` says whether the system granted it), as
on a robot PC shared with other work (docs/deployment.md); the rest of the server, the
probe and the loads keep the normal policy.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import multiprocessing
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from server.app_state import get_state
from server.bench.control_clients import (
    LOADS,
    VIEWER,
    VIEWER_PASSWORD,
    ProbeResult,
    Target,
    load_main,
    probe_main,
)
from server.bench.inputs import with_inputs
from server.bench.server import _pct, _serve, _Server

#: The control thread's SCHED_FIFO priority in the bench's server (``[server]
#: control_rt_priority``, docs/deployment.md); ``control_realtime`` says if it was granted.
RT_PRIORITY = 10


def _rss_mib() -> float:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _devices(plc_url: str) -> Any:
    """The ``EmbeddedSim`` laser and compass, and the PLC at ``plc_url`` (the probe's child)."""

    async def start(settings: Any, runtime: Any, stack: contextlib.AsyncExitStack) -> None:
        from drivers.plc.registers import PlcRegisterMap
        from server.devices.wiring import _start_drivers
        from sim.embedded import EmbeddedSim
        from sim.simulation import SimConfig

        sim = await stack.enter_async_context(EmbeddedSim(SimConfig(seed=settings.sim.seed), runtime.clock))
        fmt = settings.devices.compass.format
        await _start_drivers(
            settings, runtime, stack, PlcRegisterMap(), sim.laser_url, sim.compass_url, fmt, plc_url
        )

    return start


@dataclasses.dataclass
class _Run:
    """One load's figures, all ms (``rss_mib``: the server process's growth)."""

    to_register: list[float]
    received_to_register: list[float]
    to_state: list[float]
    pose_gap: list[float]
    tick_lateness: list[float]
    rss_mib: float
    realtime: bool = False


def _match(probe: ProbeResult, received_ns: list[int]) -> _Run:
    """The probe's stamps, and the server's own (``received_ns``: EStops handed to the control
    thread), as latencies: each press's reception is the first one after its send."""
    to_reg, received_reg, to_state = [], [], []
    for t0, st, reg in zip(probe.sent_ns, probe.state_ns, probe.register_ns, strict=True):
        if st:
            to_state.append((st - t0) / 1e6)
        if reg:
            to_reg.append((reg - t0) / 1e6)
            got = [r for r in received_ns if t0 <= r <= reg]
            if got:
                received_reg.append((reg - got[0]) / 1e6)
    gaps = [(b - a) / 1e6 for a, b in itertools.pairwise(probe.pose_ns)]
    return _Run(to_reg, received_reg, to_state, gaps, [], float("nan"))


def _one_load(tmp: Path, name: str, seconds: float, rt_priority: int = RT_PRIORITY) -> _Run:
    """A fresh server (this process) under ``name`` (its own process), probed from a third."""
    from server.app import USERS_FILE
    from server.http.auth import UserStore

    ctx = multiprocessing.get_context("spawn")
    here, there = ctx.Pipe()
    probe = ctx.Process(target=probe_main, args=(there,), name="bench-probe", daemon=True)
    probe.start()
    try:
        if not here.poll(60):
            raise RuntimeError("the probe's PLC did not start")
        plc_url = here.recv()
        state = tmp / name
        with _serve(state, "pty", start_devices=_devices(plc_url), control_rt_priority=rt_priority) as srv:
            UserStore(state / USERS_FILE).set_user(VIEWER, VIEWER_PASSWORD, "viewer")
            run = _probe_under(srv, here, name, seconds)
            run.realtime = get_state(srv.app).need_runtime().control.realtime
        here.send(None)
        probe.join(30)
    finally:
        if probe.is_alive():
            probe.kill()
            probe.join(10)
        here.close()
    return run


def _probe_under(srv: _Server, pipe: Any, name: str, seconds: float) -> _Run:
    runtime = get_state(srv.app).need_runtime()
    received: list[int] = []
    handle = runtime.handle

    def stamped(ch: Any, msg: Any, reply: Any) -> None:
        handle(ch, msg, reply)
        if type(msg).__name__ == "EStop":
            received.append(time.monotonic_ns())  # handed to the control thread

    srv.call(lambda: setattr(runtime, "handle", stamped))
    ctx = multiprocessing.get_context("spawn")
    stop, ready = ctx.Event(), ctx.Event()
    target = Target(srv.base, srv.port)
    load = ctx.Process(target=load_main, args=(name, target, stop, ready), name=f"bench-{name}", daemon=True)
    load.start()
    try:
        if not ready.wait(120):
            raise RuntimeError(f"the {name} load did not get under way")
        time.sleep(1.0)  # the load under way
        rss0 = _rss_mib()
        runtime.control.tick_lateness_ns.clear()
        pipe.send((target, seconds))
        if not pipe.poll(seconds + 120):
            raise RuntimeError("the probe did not answer")
        run = _match(pipe.recv(), received)
        run.tick_lateness = [ns / 1e6 for ns in list(runtime.control.tick_lateness_ns)]
        run.rss_mib = _rss_mib() - rss0
    finally:
        stop.set()
        load.join(60)
        if load.is_alive():
            load.kill()
            load.join(10)
        srv.call(lambda: setattr(runtime, "handle", handle))
    if load.exitcode != 0:
        raise RuntimeError(f"the {name} load failed (exit code {load.exitcode})")
    return run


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
    seconds = 3.0 if quick else 10.0
    names = ("to_register", "received_to_register", "to_state", "pose_gap", "tick_lateness")
    figures: dict[str, dict[str, Any]] = {n: {} for n in names}
    load_avg: dict[str, float] = {}
    realtime: dict[str, bool] = {}
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="amr-bench-control-") as tmp:
        for name in LOADS:
            run_ = _one_load(Path(tmp), name, seconds)
            load_avg[name] = round(os.getloadavg()[0], 2)
            realtime[name] = run_.realtime
            for key in names:
                values: list[float] = getattr(run_, key)
                figures[key][name] = {
                    **_pct(values),
                    "max": round(max(values), 2) if values else float("nan"),
                }
            if name == "unauth_body":
                out["control_unauth_body_rss_growth_mib"] = round(run_.rss_mib, 1)
    out["control_estop_to_register_ms"] = figures["to_register"]
    out["control_estop_received_to_register_ms"] = figures["received_to_register"]
    out["control_estop_to_state_ms"] = figures["to_state"]
    out["control_pose_gap_ms"] = figures["pose_gap"]
    out["control_tick_lateness_ms"] = figures["tick_lateness"]
    out["control_load_average"] = load_avg
    out["control_rt_priority"] = RT_PRIORITY
    out["control_realtime"] = realtime
    out["control_switch_interval_s"] = sys.getswitchinterval()
    out["control_gil_tick_lateness_ms"] = _gil_lateness(1.0 if quick else 3.0)
    return with_inputs(
        "control",
        out,
        {
            "control_estop_*": "serve --sim's laser and compass (EmbeddedSim over ptys) and the PLC "
            "emulator in a child process (socket://), one operator (a process of its own) pressing "
            f"E-STOP and resetting it for {seconds:g} s under each load (another process): "
            f"{', '.join(LOADS)}",
            "control_pose_gap_ms": "a viewer's Pose frames during the same runs",
            "control_tick_lateness_ms": "the control thread's ticks during the same runs",
            "control_load_average": "os.getloadavg()[0] right after each load's run (the machine "
            "may be shared with other work)",
            "control_rt_priority": "the server's [server] control_rt_priority (SCHED_FIFO for the "
            "control thread only)",
            "control_realtime": "per load: whether the control thread got SCHED_FIFO",
            "control_switch_interval_s": "sys.getswitchinterval() in the bench process (the server's)",
            "control_gil_tick_lateness_ms": "a 50 Hz ticker thread while the bench's main thread runs "
            "nothing, pure Python, or json.dumps of a 40-revision-like document, per switch interval",
            "control_unauth_body_rss_growth_mib": "the server process's RSS during the unauth_body "
            "run: 4 clients at a time (another process) sending 200 MiB JSON bodies without a session",
        },
    )
