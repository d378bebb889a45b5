"""The ``autonomy_link`` bench section runs end to end and reports sane figures (quick mode)."""

from __future__ import annotations

import math

from server.bench import autonomy_link


def test_quick_run_reports_the_stop_time_and_the_retreat_end() -> None:
    out = autonomy_link.run(quick=True)
    stop = out["autonomy_link_stop_ms"]
    assert len(stop["all"]) == 2
    # the link loss stopped it: never before the timeout, and it did stop
    assert all(stop["link_timeout_ms"] - 20 <= v < 5000 for v in stop["all"])
    retreat = out["autonomy_link_retreat"]
    assert retreat["reached"] == 1.0 and retreat["end_m"] < 0.3 and retreat["lost_past_m"] > 0.5
    assert math.isfinite(out["autonomy_link_load_avg_1min"])
    assert set(out["autonomy_link_inputs"]) == {k for k in out if k != "autonomy_link_inputs"}
