"""The stored e-stop latch: atomic saves; a crash or a stored latch restarts latched."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from websockets.asyncio.client import connect
from websockets.typing import Origin

from server.control.estop_store import UNCLEAN_REASON, EStopStore
from server.http.auth import COOKIE_NAME
from tests.server.harness import OPERATOR, WsClient, make_users, running_server
from tests.util import MS, REPO_ROOT, free_port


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


def _serve(state: Path, port: int, log: Path) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "server", "serve", "--sim", "--port", str(port), "--state-dir", str(state)]
    with log.open("ab") as err:
        return subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=err)


async def _operator(base: str, port: int, proc: subprocess.Popen[bytes]) -> WsClient:
    """Log in as the operator on a ``serve --sim`` that is coming up; its socket."""
    deadline = time.monotonic() + 60000 * MS  # a start takes seconds; more on a busy machine
    async with httpx.AsyncClient(base_url=base, headers={"Origin": base}, timeout=5000 * MS) as c:
        while True:
            assert proc.poll() is None, "server exited"
            assert time.monotonic() < deadline, "server did not come up"
            try:
                r = await c.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
                break
            except httpx.TransportError:
                await asyncio.sleep(50 * MS)  # polling a process that is starting, not a timed wait
        assert r.status_code == 200, r.text
    conn = await connect(
        f"ws://127.0.0.1:{port}/ws",
        origin=Origin(base),
        additional_headers={"Cookie": f"{COOKIE_NAME}={r.cookies[COOKIE_NAME]}"},
        open_timeout=5000 * MS,
    )
    return WsClient(conn)


async def test_kill_9_with_the_estop_latched_restarts_latched_and_refuses_to_drive(tmp_path: Path) -> None:
    state, log = tmp_path / "state", tmp_path / "serve.log"
    state.mkdir()
    make_users(state)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = _serve(state, port, log)
    try:
        ws = await _operator(base, port, proc)
        await ws.wait_type("Hello")
        await ws.send({"type": "EStop", "reason": "person on the stairs"})
        await ws.wait_for(lambda c: [m for m in c.of("SafetyState") if m["estop"]], 5000, "estop")
        proc.send_signal(signal.SIGKILL)  # no shutdown handler runs
        await asyncio.to_thread(proc.wait, 10)
        await ws.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    doc = json.loads((state / "estop.json").read_text())
    assert doc == {"latched": True, "reason": "person on the stairs", "running": True}
    proc = _serve(state, port, log)
    try:
        ws = await _operator(base, port, proc)
        st = await ws.wait_type("SafetyState")
        assert st["estop"] and "e-stop latched" in st["reasons"]
        await ws.send({"type": "TakeLease"})
        await ws.wait_type("LeaseState")
        drive = {"type": "Drive", "seq": 1, "deadman": False, "linear_mps": 0.0, "angular_radps": 0.0}
        await ws.send(drive)
        await ws.send({**drive, "seq": 2, "deadman": True, "linear_mps": 0.3})
        err = await ws.wait_for(lambda c: [e for e in c.of("Error") if e["msg_type"] == "Drive"], 5000)
        assert "e-stop" in err[0]["reason"]
        await ws.close()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            await asyncio.to_thread(proc.wait, 20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    assert "e-stop was latched when the server stopped (person on the stairs)" in log.read_text()
