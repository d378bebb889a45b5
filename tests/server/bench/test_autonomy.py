"""The autonomy bench's velocity gate goes through the real safety supervisor."""

from __future__ import annotations

import pytest

from server.bench.autonomy import SupervisorGate
from server.control.safety import SafetyConfig
from sim.simulation import SimConfig, Simulation


def advance(sim: Simulation, gate: SupervisorGate, steps: int) -> tuple[float, float]:
    out = (0.0, 0.0)
    for _ in range(steps):
        out = gate.tick()
        sim.step()
    return out


def test_requests_are_clamped_and_ramped_by_the_supervisor() -> None:
    sim = Simulation(SimConfig())
    gate = SupervisorGate(sim, SafetyConfig(tread_m=0.4, max_linear_mps=0.3, max_linear_accel_mps2=1.0))
    gate.request(2.0, 0.0, True)
    first = advance(sim, gate, 2)  # 10 ms steps: the ramp allows 0.01 m/s per step ...
    # ... after a first step from standstill of one 20 ms control tick (safety.START_STEP_S)
    assert first[0] == pytest.approx(0.02 + 0.01) and first[0] == first[1]
    for _ in range(60):
        gate.request(2.0, 0.0, True)
        out = advance(sim, gate, 1)
    assert out == pytest.approx((0.3, 0.3))  # clamped to the limit, not the 2 m/s asked


def test_not_driving_releases_the_deadman_and_the_watchdog_stops_a_silent_navigator() -> None:
    sim = Simulation(SimConfig())
    gate = SupervisorGate(sim)
    for _ in range(50):
        gate.request(0.2, 0.0, True)
        advance(sim, gate, 1)
    gate.request(0.2, 0.0, False)
    slowing = advance(sim, gate, 1)  # the deadman release ramps down at the deceleration limit
    assert 0.0 < slowing[0] < 0.2
    assert advance(sim, gate, 13) == (0.0, 0.0)  # 0.2 m/s at 1.6 m/s^2: 125 ms
    gate.request(0.2, 0.0, True)
    assert advance(sim, gate, 20)[0] > 0.0
    # No request for longer than the watchdog period (0.3 s): the tracks stop.
    assert advance(sim, gate, 40) == (0.0, 0.0)
    assert gate.refusals == 0


def test_an_estop_stops_autonomy_and_refuses_its_requests() -> None:
    sim = Simulation(SimConfig())
    gate = SupervisorGate(sim)
    for _ in range(30):
        gate.request(0.3, 0.0, True)
        advance(sim, gate, 1)
    gate.supervisor.estop("operator", "Esc")
    gate.request(0.3, 0.0, True)
    assert advance(sim, gate, 1) == (0.0, 0.0)
    assert gate.refusals == 1


def test_planning_figures_for_both_map_sizes() -> None:
    from server.bench.autonomy import planning

    out = planning(True, pairs=2)
    sizes = {"480x360@0.2", "1920x1440@0.05"}
    for name in ("shipped", "fine"):
        for kind in ("ms", "cpu_ms"):
            figures = out[f"autonomy_plan_{name}_{kind}"]
            assert set(figures) == sizes and all(v > 0 for v in figures.values())
    # The coarse-to-fine path is never cheaper than the optimum, and close to it.
    assert all(1.0 - 1e-6 <= r <= 1.25 for r in out["autonomy_plan_coarse_cost_ratio"].values())
    assert out["autonomy_plan_pairs"] == 2
