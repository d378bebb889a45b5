"""``server/sinks/viser_gate.py``: the gate's checks, with a stand-in connection."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest

from server.sinks.viser_gate import SECRET_HEADER, ViserGateError, gated_viser, make_gate


@dataclass
class _Conn:
    local_address: tuple[str, int] = ("127.0.0.1", 4321)
    responses: list[int] = field(default_factory=list)

    def respond(self, status: Any, text: str) -> str:
        self.responses.append(int(status))
        return "refused"


@dataclass
class _Req:
    headers: dict[str, str]


@pytest.mark.parametrize(
    ("headers", "allowed"),
    [
        ({"Host": "127.0.0.1:4321", SECRET_HEADER: "s3cret"}, True),
        ({"Host": "127.0.0.1:4321"}, False),
        ({"Host": "127.0.0.1:4321", SECRET_HEADER: "wrong"}, False),
        ({"Host": "evil.example:4321", SECRET_HEADER: "s3cret"}, False),
        ({"Host": "localhost:4321", SECRET_HEADER: "s3cret"}, False),
    ],
)
def test_gate_checks_host_and_secret(headers: dict[str, str], allowed: bool) -> None:
    calls: list[Any] = []
    gate = make_gate("s3cret", lambda c, r: calls.append(r) or "viser")
    conn = _Conn()
    result = gate(conn, _Req(headers))
    assert (result == "viser") is allowed and (conn.responses == [403]) is not allowed
    assert len(calls) == int(allowed)


def test_a_factory_that_bypasses_the_seam_is_refused() -> None:
    class NotViser:
        stopped = False

        def __init__(self, **kw: Any) -> None:
            pass

        def stop(self) -> None:
            NotViser.stopped = True

    with pytest.raises(ViserGateError):
        gated_viser(NotViser)
    assert NotViser.stopped
