"""``server/bench/sim.py``: sim-eval speed and accuracy and the EmbeddedSim's CPU while real
drivers in another process read it, each figure naming its input."""

from __future__ import annotations

from server.bench import sim as bench


def test_short_run_measures_the_simulator_and_names_its_inputs() -> None:
    result = bench.run(quick=True, max_sim_s=10.0, seconds=2.5)
    assert result["sim_eval_sim_s"] == 10.0
    assert result["sim_eval_speedup_x"] > 0 and result["sim_eval_cpu_speedup_x"] > 0
    assert 0.0 <= result["sim_eval_map_precision"] <= 1.0 and 0.0 <= result["sim_eval_map_recall"] <= 1.0
    assert {"sim_eval_ate_encoders_m", "sim_eval_ate_scanmatch_m"} <= set(result)
    # The drivers in the child process really read the laser emulator (10 Hz, ~1 s measured).
    assert result["sim_embedded_driver_scans"] > 0
    assert result["sim_embedded_physics_hz"] > 0
    inputs = result["sim_inputs"]
    assert "SimConfig(seed=0), at most 10 simulated s" in inputs["sim_eval_*"]
    assert "for 2.5 s" in inputs["sim_embedded_*"]
