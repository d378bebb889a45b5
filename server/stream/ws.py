"""The ``/ws`` websocket endpoint (protocol in ``docs/websocket.md``).

Before accepting: the Origin must be allowed and the session cookie valid; otherwise the
handshake is closed, which uvicorn answers with HTTP 403. (``TrustedHostMiddleware`` has
already checked Host.) After accepting, one sender task per client drains its hub channel
while this coroutine reads, validates and executes the client's messages. A bad message is
answered with an ``Error`` on this connection only. The session is re-checked on every
message, and a revoked session (logout, password change, demotion, removal) closes its
sockets with 1008 at once through ``Hub.close_session``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable

from fastapi import APIRouter, WebSocket
from starlette.websockets import WebSocketDisconnect, WebSocketState

from server.app_state import get_state
from server.http.auth import COOKIE_NAME
from server.stream import protocol as p
from server.stream.hub import ClientChannel

log = logging.getLogger("amr.ws")
router = APIRouter()

#: Before streaming the map, wait this long for a ``Resume`` from a reconnecting client.
RESUME_WINDOW_S = 0.25
#: Per-client message rate limit (token bucket): sustained rate and burst.
MAX_MESSAGES_PER_S = 100.0
MAX_BURST = 200.0
#: A refused ``Drive`` with the same reason is answered again only after this long.
DRIVE_REFUSAL_REPEAT_S = 1.0


class _Bucket:
    def __init__(self, rate: float, burst: float) -> None:
        self._rate, self._burst = rate, burst
        self._tokens = burst
        self._t = time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self._tokens = min(self._burst, self._tokens + (now - self._t) * self._rate)
        self._t = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


class _Refusals:
    """Answers a refused message with an ``Error`` on its own connection (called on the main
    loop, possibly after the control thread has run the command)."""

    def __init__(self, ch: ClientChannel) -> None:
        self._ch = ch
        # Drive commands come at 10-20 Hz: repeat a refusal of the same reason once a second only.
        self._last: tuple[str, float] = ("", 0.0)

    def reply_for(self, msg: p.ClientMessage) -> Callable[[str | None], None]:
        msg_type = type(msg).__name__
        seq = msg.seq if isinstance(msg, p.Drive) else None

        def reply(reason: str | None) -> None:
            if reason is None or self._ch.closed:
                return
            if seq is not None:
                now = time.monotonic()
                if reason == self._last[0] and now - self._last[1] < DRIVE_REFUSAL_REPEAT_S:
                    return
                self._last = (reason, now)
            self._ch.push_event(p.encode_json(p.Error(reason, msg_type, seq)))

        return reply


async def _sender(ws: WebSocket, ch: ClientChannel) -> None:
    try:
        while not ch.closed:
            batch = await ch.next_batch()
            for frame in batch:
                if ch.closed:
                    break
                if isinstance(frame, bytes):
                    await ws.send_bytes(frame)
                else:
                    await ws.send_text(frame)
                ch.note_sent(frame)
        if ch.close_code is not None:  # revoked (logout, password or role change): close now
            await ws.close(code=ch.close_code, reason=ch.close_reason[:120])
    except (WebSocketDisconnect, RuntimeError, OSError):
        ch.close()  # the reader notices the close and cleans up


@router.websocket("/ws")
async def websocket_endpoint(ws: WebSocket) -> None:
    """The console's live connection."""
    shared = get_state(ws)
    auth, hub, runtime = shared.need_auth(), shared.need_hub(), shared.need_runtime()
    if not auth.origin_ok(ws.headers.get("origin")):
        await ws.close(code=1008, reason="origin not allowed")
        return
    cookie = ws.cookies.get(COOKIE_NAME)
    principal = auth.principal(cookie)
    if principal is None:
        await ws.close(code=1008, reason="not logged in")
        return
    try:
        address = ws.client.host if ws.client else ""
        ch = hub.connect(principal.username, principal.role, principal.session_id, address)
    except OverflowError as exc:
        log.info("websocket refused: %s", exc)
        await ws.close(code=1013, reason=str(exc)[:120])
        return
    await ws.accept()
    loop = asyncio.get_running_loop()
    sender = asyncio.create_task(_sender(ws, ch), name=f"ws-send-{ch.id}")
    release = loop.call_later(RESUME_WINDOW_S, ch.release_map)
    server_id = shared.server_id or ""
    hello = p.Hello(principal.username, principal.role, ch.id, hub.stream.version, server_id=server_id)
    # Hello goes first: queue it ahead of the state topics the channel already holds.
    ch.push_event(p.encode_json(hello))
    events = shared.events
    if events is not None:  # the shared history, before anything live
        ch.push_event(p.encode_json(p.EventHistory(events.recent())))
    bucket = _Bucket(MAX_MESSAGES_PER_S, MAX_BURST)
    refusals = _Refusals(ch)
    try:
        while not ch.closed:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                break
            if auth.principal(cookie) is None:
                await ws.close(code=1008, reason="session ended")
                break
            if not bucket.take():
                ch.push_event(p.encode_json(p.Error("too many messages; slow down")))
                continue
            text = message.get("text")
            if text is None:
                ch.push_event(p.encode_json(p.Error("binary frames are not accepted from clients")))
                continue
            try:
                msg = p.parse_client(text)
            except p.ClientMessageError as exc:
                ch.push_event(p.encode_json(p.Error(exc.reason, exc.msg_type, exc.seq)))
                continue
            # Never awaited: the control thread answers through the reply when it has run.
            runtime.handle(ch, msg, refusals.reply_for(msg))
    except WebSocketDisconnect:
        pass
    finally:
        release.cancel()
        hub.disconnect(ch.id)
        runtime.client_gone(ch)
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await sender
        if ws.client_state == WebSocketState.CONNECTED:
            with contextlib.suppress(RuntimeError, OSError, WebSocketDisconnect):
                await ws.close()
