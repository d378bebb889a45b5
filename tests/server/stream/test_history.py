"""The shared history: bounded, persisted, compacted, sent to every new client after Hello."""

from __future__ import annotations

import json
from pathlib import Path

from server.stream.history import EVENTS_FILE, EventLog
from tests.server.harness import OPERATOR, VIEWER, running_server


def test_bounded_and_reloaded_oldest_first(tmp_path: Path) -> None:
    now = iter(range(1_000, 10**6, 10))
    log = EventLog(tmp_path / EVENTS_FILE, max_events=5, wall_clock=lambda: next(now))
    for i in range(8):
        log.add("estop", f"e{i}", "olga" if i % 2 else None)
    assert [e.message for e in log.recent()] == ["e3", "e4", "e5", "e6", "e7"]
    again = EventLog(tmp_path / EVENTS_FILE, max_events=5)
    assert again.recent() == log.recent()
    assert again.recent()[0].user == "olga" and again.recent()[1].user is None


def test_the_file_is_compacted_and_bad_lines_skipped(tmp_path: Path) -> None:
    path = tmp_path / EVENTS_FILE
    path.write_text('{"wall_ns": 1, "kind": "lease", "message": "ok", "user": "a"}\nnot json\n{"kind": 3}\n')
    log = EventLog(path, max_events=3)
    assert [e.message for e in log.recent()] == ["ok"]
    for i in range(20):
        log.add("watchdog", f"w{i}", None)
    lines = path.read_text().splitlines()
    assert len(lines) <= 6  # never more than twice the ring
    assert json.loads(lines[-1])["message"] == "w19"
    assert [e.message for e in EventLog(path, max_events=3).recent()] == ["w17", "w18", "w19"]


async def test_a_new_client_and_a_restarted_server_see_what_happened(tmp_path: Path) -> None:
    state = tmp_path / "state"
    async with running_server(state) as srv:
        op = await srv.ws(await srv.login(OPERATOR))
        await op.wait_type("Hello")
        await op.send({"type": "EStop", "reason": "history test"})
        await op.wait_for(
            lambda c: any("history test" in m.get("message", "") for m in c.of("SafetyEvent")) or None
        )
        viewer = await srv.ws(await srv.login(VIEWER))
        hist = await viewer.wait_type("EventHistory")
        frames = [m["type"] for _, m in viewer.received]
        assert frames.index("Hello") < frames.index("EventHistory")
        kinds = [(e["kind"], e["message"]) for e in hist["events"]]
        assert kinds[0] == ("server", "robot server started")
        assert any("history test" in m for _, m in kinds)
        await op.send({"type": "EStopReset"})
        await op.close()
        await viewer.close()
    async with running_server(state, users=False) as srv:
        viewer = await srv.ws(await srv.login(VIEWER))
        hist = await viewer.wait_type("EventHistory")
        msgs = [e["message"] for e in hist["events"]]
        assert msgs.count("robot server started") == 2
        assert any("history test" in m for m in msgs)
        walls = [e["wall_ns"] for e in hist["events"]]
        assert walls == sorted(walls)
        await viewer.close()
