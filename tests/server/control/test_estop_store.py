"""The stored e-stop latch: atomic saves; a crash or a stored latch restarts latched."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.control.estop_store import UNCLEAN_REASON, EStopStore
from tests.server.harness import OPERATOR, running_server


def test_no_file_starts_unlatched(tmp_path: Path) -> None:
    assert EStopStore(tmp_path / "estop.json").load() == (False, None)


def test_latch_survives_a_crash_and_a_clean_stop_keeps_it(tmp_path: Path) -> None:
    path = tmp_path / "estop.json"
    store = EStopStore(path)
    store.mark_running()
    store.save(True, "operator e-stop")
    # kill -9 here: nothing else is written
    assert EStopStore(path).load() == (True, "operator e-stop")
    store.mark_clean_stop()
    assert EStopStore(path).load() == (True, "operator e-stop")
    store.save(False, None)
    assert EStopStore(path).load() == (False, None)
    assert not list(tmp_path.glob(".*.tmp"))  # every write was renamed into place


def test_an_unclean_stop_comes_up_latched(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "estop.json"
    store = EStopStore(path)
    store.save(False, None)
    store.mark_running()
    with caplog.at_level("WARNING"):
        assert EStopStore(path).load() == (True, UNCLEAN_REASON)
    assert UNCLEAN_REASON in caplog.text
    store.mark_clean_stop()
    assert EStopStore(path).load() == (False, None)


@pytest.mark.parametrize("content", ["{", "[]", '{"latched": "yes", "running": false}'])
def test_an_unreadable_file_counts_as_latched(tmp_path: Path, content: str) -> None:
    path = tmp_path / "estop.json"
    path.write_text(content)
    latched, reason = EStopStore(path).load()
    assert latched and reason is not None and "unreadable" in reason


async def test_server_stores_the_latch_before_acknowledging_and_restarts_latched(tmp_path: Path) -> None:
    state = tmp_path / "state"
    async with running_server(state) as srv:
        ws = await srv.ws(await srv.login(OPERATOR))
        await ws.wait_type("Hello")
        mark = len(ws.received)
        await ws.send({"type": "EStop", "reason": "test latch"})
        await ws.wait_for(
            lambda c: any(m["type"] == "SafetyState" and m["estop"] for _, m in c.received[mark:]), 5000
        )
        # By the time the latch is shown, it is on disk.
        doc = json.loads((state / "estop.json").read_text())
        assert doc["latched"] is True and doc["reason"] == "test latch" and doc["running"] is True
        await ws.close()
    doc = json.loads((state / "estop.json").read_text())
    assert doc == {"latched": True, "reason": "test latch", "running": False}
    async with running_server(state, users=False) as srv:
        st = srv.runtime.safety_state
        assert st.estop and st.estop_reason is not None and "test latch" in st.estop_reason
