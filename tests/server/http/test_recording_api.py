"""Recording a run from the console: start/stop over the websocket and the HTTP API."""

from __future__ import annotations

import asyncio
from pathlib import Path

from mcap.reader import make_reader

from server.http.auth import COOKIE_NAME
from tests.server.harness import OPERATOR, VIEWER, Running
from tests.util import MS


def _topics(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    with path.open("rb") as f:
        for _schema, channel, _message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


async def test_record_start_stop_over_ws_and_http(server: Running) -> None:
    viewer = await server.ws(await server.login(VIEWER))
    await viewer.wait_type("Hello")
    await viewer.send({"type": "Recording", "action": "start"})
    err = await viewer.wait_type("Error")
    assert "viewers" in err["reason"]
    op = await server.ws(await server.login(OPERATOR))
    await op.wait_type("Hello")
    await op.send({"type": "Recording", "action": "start"})
    state = await viewer.wait_for(lambda c: [s for s in c.of("RecordingState") if s["active"]], 3000)
    path = Path(state[0]["path"])
    assert path.parent == server.state_dir / "recordings"
    await op.send({"type": "Recording", "action": "start"})
    again = await op.wait_type("Error")
    assert "already recording" in again["reason"]
    await asyncio.sleep(800 * MS)
    async with server.http(cookies={COOKIE_NAME: await server.login(OPERATOR)}) as c:
        r = await c.post("/api/recording", json={"action": "stop"})
        assert r.status_code == 200 and r.json() == {"active": False, "path": str(path)}
        assert (await c.post("/api/recording", json={"action": "stop"})).status_code == 409
        assert (await c.post("/api/recording", json={"action": "pause"})).status_code == 422
    counts = _topics(path)
    assert counts.get("/laser/raw", 0) >= 4 and counts.get("/encoders", 0) >= 10
    assert counts.get("/operator/commands", 0) >= 1  # the refused second start
    await op.close()
    await viewer.close()
