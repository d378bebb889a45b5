"""``server/http/limits.py``: the ASGI body limit and session check, driven directly."""

from __future__ import annotations

from typing import Any

from server.http.limits import BodyLimitMiddleware, BodyLimits


class _App:
    """Reads the whole body, then answers 200 with its length."""

    def __init__(self) -> None:
        self.called = False

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        self.called = True
        size = 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            size += len(msg.get("body", b""))
            if not msg.get("more_body"):
                break
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": str(size).encode()})


async def _call(
    mw: BodyLimitMiddleware, path: str, headers: list[tuple[bytes, bytes]], chunks: list[bytes]
) -> list[Any]:
    scope = {"type": "http", "method": "POST", "path": path, "headers": headers}
    pending = [
        {"type": "http.request", "body": c, "more_body": i < len(chunks) - 1} for i, c in enumerate(chunks)
    ]
    sent: list[Any] = []

    async def receive() -> Any:
        return pending.pop(0) if pending else {"type": "http.disconnect"}

    async def send(msg: Any) -> None:
        sent.append(msg)

    await mw(scope, receive, send)
    return sent


def _status(sent: list[Any]) -> int:
    return int(next(m["status"] for m in sent if m["type"] == "http.response.start"))


async def test_content_length_over_the_limit_is_refused_unread() -> None:
    app = _App()
    mw = BodyLimitMiddleware(app, BodyLimits(json_bytes=10), session_ok=lambda c: True)
    sent = await _call(mw, "/api/x", [(b"content-length", b"11")], [b"x" * 11])
    assert _status(sent) == 413 and not app.called


async def test_no_session_is_401_before_the_handler() -> None:
    app = _App()
    mw = BodyLimitMiddleware(app, session_ok=lambda c: False)
    assert _status(await _call(mw, "/api/revisions", [], [b"{}"])) == 401 and not app.called
    assert _status(await _call(mw, "/api/login", [], [b"{}"])) == 200  # login needs no session


async def test_a_chunked_body_is_cut_at_the_limit() -> None:
    app = _App()
    mw = BodyLimitMiddleware(app, BodyLimits(json_bytes=10), session_ok=lambda c: True)
    sent = await _call(mw, "/api/x", [], [b"x" * 6, b"x" * 6, b"x" * 6])
    assert _status(sent) == 413 and len([m for m in sent if m["type"] == "http.response.start"]) == 1
    assert _status(await _call(mw, "/api/x", [], [b"x" * 5, b"x" * 5])) == 200


def test_limits_per_route() -> None:
    lim = BodyLimits()
    assert (
        lim.for_path("POST", "/api/map")
        > lim.for_path("POST", "/api/revisions")
        > lim.for_path("POST", "/api/x")
    )
