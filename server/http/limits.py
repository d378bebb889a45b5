"""Request limits applied before any handler runs: body size and the session check.

:class:`BodyLimitMiddleware` is a pure ASGI middleware in front of the whole app. For every
HTTP request it

1. answers 413 at once when ``Content-Length`` exceeds the route's limit (nothing is read);
2. answers 401 at once for a state-changing request (POST, PUT, PATCH, DELETE) without a
   valid session, except ``/api/login`` and ``/api/logout`` (nothing is read);
3. counts the body while the handler reads it (chunked uploads carry no length) and answers
   413 as soon as it passes the limit; the handler then sees the client as gone.

Limits (``BodyLimits``): small for JSON (``json_bytes``), larger for map revisions (a long
brush stroke) and the documented maximum for a map upload (``server.http.map``).
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, MutableMapping
from dataclasses import dataclass
from typing import Any

from starlette.requests import HTTPConnection

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

_BODY_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_NO_SESSION_NEEDED = frozenset({"/api/login", "/api/logout"})


@dataclass(frozen=True)
class BodyLimits:
    """Largest request body (bytes) per kind of route."""

    json_bytes: int = 64 * 1024
    revisions_bytes: int = 2 * 1024 * 1024
    map_upload_bytes: int = 32 * 1024 * 1024 + 64 * 1024  # the zip plus multipart framing

    def for_path(self, method: str, path: str) -> int:
        if method == "POST" and path == "/api/map":
            return self.map_upload_bytes
        if path.startswith("/api/revisions"):
            return self.revisions_bytes
        return self.json_bytes


async def _reply(send: Send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class BodyLimitMiddleware:
    """See the module docstring. ``session_ok(connection)`` is the session check."""

    def __init__(
        self,
        app: ASGIApp,
        limits: BodyLimits | None = None,
        session_ok: Callable[[HTTPConnection], bool] | None = None,
    ) -> None:
        self.app = app
        self.limits = limits or BodyLimits()
        self.session_ok = session_ok
        self.refused = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        method, path = scope["method"], scope["path"]
        limit = self.limits.for_path(method, path)
        length: int | None = None
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    length = int(value)
                except ValueError:
                    length = -1
        if length is not None and (length < 0 or length > limit):
            self.refused += 1
            what = "invalid Content-Length" if length < 0 else f"request body exceeds {limit} bytes"
            await _reply(send, 413 if length >= 0 else 400, what)
            return
        if (
            self.session_ok is not None
            and method in _BODY_METHODS
            and path not in _NO_SESSION_NEEDED
            and not self.session_ok(HTTPConnection(scope))
        ):
            self.refused += 1
            await _reply(send, 401, "not logged in")
            return
        await self._limited(scope, receive, send, limit)

    async def _limited(self, scope: Scope, receive: Receive, send: Send, limit: int) -> None:
        seen = 0
        started = False
        replied = False

        async def counting_receive() -> Message:
            nonlocal seen, replied
            if replied:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    self.refused += 1
                    if not started:
                        replied = True
                        await _reply(send, 413, f"request body exceeds {limit} bytes")
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if replied:
                return  # we answered 413 already; drop the handler's reply
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        await self.app(scope, counting_receive, guarded_send)
