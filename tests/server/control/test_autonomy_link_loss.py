"""The retreat outlives the silent operator's socket: the server keeps the lease for it,
drives back to the last good-link point through the safety supervisor, then frees the
lease and waits; an operator's console coming back stops it. End to end: real uvicorn,
websocket clients, the ``serve --sim`` pty wiring."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from server.control.autonomy_config import AutonomyConfig
from server.control.autonomy_link_loss import RETREAT_HOLDER
from server.settings import Settings
from tests.server.control.test_autonomy import Console, _goal_and_move, console, state
from tests.server.control.test_teleop import left
from tests.server.harness import OPERATOR, VIEWER, Running, WsClient, running_server

RETREAT = AutonomyConfig(link_behaviour="retreat", link_timeout_s=0.6)


async def _drive(server: Running, con: Console, good_m: float, poor_m: float) -> None:
    """Under way on a goal: ``good_m`` on a good link, then ``poor_m`` on a poor one."""
    await _goal_and_move(server, con, 6.0)
    for metres, period_s in ((good_m, con.period_s), (poor_m, 0.4)):
        con.period_s = period_s  # 0.4 s gaps exceed half the timeout: a poor link
        here = server.runtime.mapper.pose
        await con.ws.wait_for(
            lambda _, h=here, m=metres: (
                math.hypot(server.runtime.mapper.pose.x_m - h.x_m, server.runtime.mapper.pose.y_m - h.y_m) > m
            ),
            30000,
            f"{metres} m under way",
        )


def _kinds(c: WsClient) -> list[str]:
    return [e["kind"] for e in c.of("SafetyEvent")]


def _auto_state(c: WsClient, states: tuple[str, ...]) -> dict[str, Any] | None:
    s = state(c)
    return s if s is not None and s["state"] in states else None


async def test_the_retreat_carries_on_after_the_socket_closes(tmp_path: Path) -> None:
    async with running_server(tmp_path / "state", Settings(autonomy=RETREAT)) as server:
        viewer = await server.ws(await server.login(VIEWER))
        auto = server.runtime.autonomy
        assert auto is not None
        async with console(server) as con:
            await _drive(server, con, 1.0, 1.0)
            con.silent = True  # the radio drops; the socket stays open for now
            await viewer.wait_for(lambda c: (s := state(c)) and s["mode"] == "retreat", 5000, "retreat")
            target = [pt for pt in auto.link.trail if pt.good][-1]
            await con.stop()
            await con.ws.close()  # then the server closes it (uvicorn's keepalive, here at once)
            await viewer.wait_for(
                lambda c: any(m["holder_user"] == "retreat (olga)" for m in c.of("LeaseState")),
                3000,
                "the server holds the lease",
            )
            assert server.runtime.lease.holder == RETREAT_HOLDER
            assert "operator_lost" not in _kinds(viewer)  # no operator-lost stop
            n0 = auto.drive_requests
            await viewer.wait_for(lambda _: auto.drive_requests > n0 + 5, 5000, "still driving")
            end = await viewer.wait_for(
                lambda c: _auto_state(c, ("succeeded", "failed", "cancelled")), 60000, "retreat end"
            )
        assert end["state"] == "succeeded", end["reason"]
        await viewer.wait_for(lambda _: left(server) == 0.0, 2000, "stopped at the last good point")
        pose = server.runtime.mapper.pose
        end_m = math.hypot(pose.x_m - target.x_m, pose.y_m - target.y_m)
        print(f"retreat after the socket closed: stopped {end_m:.3f} m from the last good-link point")
        assert end_m <= 0.2
        await viewer.wait_for(lambda _: server.runtime.lease.holder is None, 2000, "lease freed")
        assert viewer.last("LeaseState") == {
            "type": "LeaseState",
            "holder_user": None,
            "holder_session": None,
        }
        kinds = _kinds(viewer)
        assert kinds.index("link_retreat") < kinds.index("link_retreat_done")
        messages = [e["message"] for e in viewer.of("SafetyEvent") if e["kind"] == "lease"]
        assert any("disconnected during the retreat" in m for m in messages)
        await viewer.close()


async def test_a_dropped_socket_starts_the_retreat_and_a_returning_operator_stops_it(tmp_path: Path) -> None:
    async with running_server(tmp_path / "state", Settings(autonomy=RETREAT)) as server:
        viewer = await server.ws(await server.login(VIEWER))
        cookie = await server.login(OPERATOR)  # the operator's console, ready to reconnect
        async with console(server) as con:
            await _drive(server, con, 0.8, 1.6)
            await con.stop()
            await con.ws.close()  # the connection drops outright, no silence before it
            st = await viewer.wait_for(
                lambda c: (s := state(c)) and s["mode"] == "retreat" and s, 5000, "retreat"
            )
            assert st["state"] in ("active", "blocked")
            await viewer.wait_for(
                lambda _: server.runtime.lease.holder == RETREAT_HOLDER, 3000, "server lease"
            )
            retreat = [e for e in viewer.of("SafetyEvent") if e["kind"] == "link_retreat"]
            assert retreat and "operator socket closed" in retreat[0]["message"]
            await viewer.wait_for(lambda _: left(server) != 0.0, 10000, "the retreat drives")
            back = await server.ws(cookie)
            await back.wait_type("Hello")
            await back.send(
                {"type": "Drive", "seq": 1, "deadman": False, "linear_mps": 0.0, "angular_radps": 0.0}
            )
            end = await viewer.wait_for(lambda c: _auto_state(c, ("cancelled",)), 3000, "stopped")
        assert "link back during the retreat" in end["reason"]
        await viewer.wait_for(lambda _: left(server) == 0.0, 2000, "tracks zero")
        assert server.runtime.lease.holder is None  # free: the operator takes it to drive
        assert any(e["kind"] == "link_back" and "olga" in e["message"] for e in viewer.of("SafetyEvent"))
        await back.close()
        await viewer.close()
