"""schemathesis against the served OpenAPI schema: no request makes the server answer 5xx.

The server runs under uvicorn on its own thread (schemathesis calls are synchronous), with
the simulated robot, logged in as an operator from an allowed Origin so the authenticated
and state-changing routes are exercised too (logout is left out: it would end the session).
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import schemathesis
import uvicorn
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from server.app import create_app
from server.cli.serve import WS_MAX_FRAME_BYTES
from server.http.auth import COOKIE_NAME
from server.settings import ServerSettings, Settings
from tests.server.harness import OPERATOR, make_users
from tests.util import MS, free_port


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    state = Path(tmp_path_factory.mktemp("schemathesis")) / "state"
    state.mkdir()
    make_users(state)
    port = free_port()
    app = create_app(Settings(server=ServerSettings(port=port, state_dir=str(state), sim=True, viz3d=False)))
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, ws_max_size=WS_MAX_FRAME_BYTES, log_level="warning")
    )
    thread = threading.Thread(target=lambda: asyncio.run(server.serve()), daemon=True)
    thread.start()
    deadline = time.monotonic() + 20000 * MS
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "server did not start"
        time.sleep(10 * MS)
    base = f"http://127.0.0.1:{port}"
    r = httpx.post(
        f"{base}/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]}, headers={"Origin": base}
    )
    cookie = r.cookies[COOKIE_NAME]
    try:
        yield {"base": base, "headers": {"Origin": base, "Cookie": f"{COOKIE_NAME}={cookie}"}}
    finally:
        server.should_exit = True
        thread.join(20000 * MS)


@pytest.fixture(scope="module")
def api_schema(live: dict[str, Any]) -> Any:
    schema = httpx.get(f"{live['base']}/openapi.json", headers=live["headers"]).json()
    return schemathesis.openapi.from_dict(schema).exclude(path="/api/logout")


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=5, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_no_server_errors(case: Any, live: dict[str, Any]) -> None:
    response = case.call(base_url=live["base"], headers=live["headers"])
    case.validate_response(response, checks=[not_a_server_error])  # raises with the failing case
    assert response.status_code < 500, (case.method, case.path, response.status_code, response.text[:200])
