"""Benchmark figures of the simulator (``run(quick) -> dict``, a section of ``amr-console bench``).

* ``sim_eval_*``: one ``sim-eval`` run (the full scripted route; 60 simulated seconds when
  quick): speed against real time per wall second and per CPU second of the process (the
  machine is shared, so the CPU figure is the stable one), ATE per pose source, map
  precision/recall.
* ``sim_embedded_cpu_percent``: CPU of the ``EmbeddedSim`` (physics, the three emulators,
  their pty hosts and the pymodbus server) at real time, as a percentage of one core,
  while the real drivers read it from another process (so their cost is not counted):
  the laser in MD mode, the compass streaming, the PLC polled at 20 Hz and driven.
"""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

_REPO = Path(__file__).resolve().parents[2]


def _sim_eval(max_sim_s: float) -> dict[str, Any]:
    from sim.evaluate import run_eval
    from sim.simulation import SimConfig

    result, _ = run_eval(SimConfig(seed=0), max_sim_s=max_sim_s)
    out: dict[str, Any] = {
        "sim_eval_sim_s": round(result.sim_s, 1),
        "sim_eval_speedup_x": round(result.speedup, 1),
        "sim_eval_cpu_speedup_x": round(result.cpu_speedup, 1),
        "sim_eval_map_precision": round(result.precision, 3),
        "sim_eval_map_recall": round(result.recall, 3),
    }
    for name, value in result.ate_m.items():
        out[f"sim_eval_ate_{name.replace('+', '_')}_m"] = round(value, 3)
    return out


async def _embedded_cpu(seconds: float) -> dict[str, Any]:
    from sim.embedded import EmbeddedSim

    async with EmbeddedSim() as sim:
        env = dict(os.environ)
        child = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "server.bench.sim_readers",
            sim.laser_url,
            sim.compass_url,
            sim.plc_url,
            str(seconds),
            stdout=subprocess.PIPE,
            env=env,
            cwd=_REPO,  # this tree's ``server`` package
        )
        try:
            await asyncio.sleep(1.5)  # let the drivers connect and the child finish importing
            cpu0, wall0, steps0 = time.process_time(), time.perf_counter(), sim.simulation.steps
            await asyncio.sleep(seconds - 1.5)
            cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
            steps = sim.simulation.steps - steps0
            out, _ = await asyncio.wait_for(child.communicate(), 30.0)
        finally:
            if child.returncode is None:
                child.kill()
                await child.wait()
    scans = int(out.decode().strip() or 0)
    return {
        "sim_embedded_cpu_percent": round(100.0 * cpu / wall, 1),
        "sim_embedded_physics_hz": round(steps / wall, 1),
        "sim_embedded_driver_scans": scans,
    }


def run(quick: bool, *, max_sim_s: float | None = None, seconds: float | None = None) -> dict[str, Any]:
    """The simulator's benchmark figures (see the module docstring). ``max_sim_s`` (simulated
    seconds of sim-eval) and ``seconds`` (the EmbeddedSim run, >= 2) override ``quick``'s."""
    from server.bench.inputs import with_inputs

    max_sim_s = max_sim_s or (60.0 if quick else 600.0)
    seconds = seconds or (5.0 if quick else 30.0)
    results = _sim_eval(max_sim_s)
    results.update(asyncio.run(_embedded_cpu(seconds)))
    return with_inputs(
        "sim",
        results,
        {
            "sim_eval_*": f"sim-eval: the scripted route in the default world, SimConfig(seed=0), "
            f"at most {max_sim_s:g} simulated s",
            "sim_embedded_*": f"EmbeddedSim (default world) at real time for {seconds:g} s, read by the "
            "laser (MD), compass (hmr3000) and PLC (20 Hz) drivers in a child process",
        },
    )
