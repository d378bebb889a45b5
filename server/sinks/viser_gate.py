"""A gate in front of viser's own server: Host check and a per-start secret.

viser serves HTTP and its websocket on one loopback port with no authentication, so a
DNS-rebinding page in a browser on the robot PC could reach it (its requests carry a
foreign ``Host``). The gate refuses, with 403, every request to that port whose ``Host``
is not ``127.0.0.1:<port>`` or that lacks the header ``SECRET_HEADER`` with this start's
random secret. Only the authenticated ``/viser/`` proxy (``server.sinks.viser_proxy``) knows
the secret, so it is the only way in.

viser builds its server with ``websockets.asyncio.server.serve(..., process_request=...)``
(``viser.infra._infra``). :func:`gated_viser` swaps that module's ``websockets`` name for a
view whose ``serve`` wraps ``process_request`` with the gate, for the duration of the
constructor only (the server is bound before the constructor returns). If viser no longer
calls ``serve`` that way the gate is not installed and :func:`gated_viser` refuses to go on
(``ViserGateError``): the 3D view then stays off rather than open.
"""

from __future__ import annotations

import hmac
import http
import secrets
import threading
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from server.errors import ViserGateError

__all__ = ["SECRET_HEADER", "ViserGateError", "gated_viser", "make_gate"]

SECRET_HEADER = "X-Amr-Viz-Secret"
_swap_lock = threading.Lock()


def make_gate(secret: str, inner: Callable[..., Any] | None) -> Callable[..., Any]:
    """A ``process_request`` that checks Host and the secret, then calls viser's own."""

    def gate(connection: Any, request: Any) -> Any:
        port = connection.local_address[1]
        host = request.headers.get("Host", "")
        given = request.headers.get(SECRET_HEADER, "")
        if host != f"127.0.0.1:{port}" or not hmac.compare_digest(given.encode(), secret.encode()):
            return connection.respond(http.HTTPStatus.FORBIDDEN, "forbidden\n")
        return None if inner is None else inner(connection, request)

    return gate


class _View(types.SimpleNamespace):
    """Delegates every attribute it does not define to ``_target``."""

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["_target"], name)


@contextmanager
def _swapped(module: Any, secret: str, installed: list[bool]) -> Iterator[None]:
    real = module.websockets
    real_serve = real.asyncio.server.serve

    def serve(*args: Any, **kwargs: Any) -> Any:
        kwargs["process_request"] = make_gate(secret, kwargs.get("process_request"))
        installed.append(True)
        return real_serve(*args, **kwargs)

    server_view = _View(_target=real.asyncio.server, serve=serve)
    asyncio_view = _View(_target=real.asyncio, server=server_view)
    module.websockets = _View(_target=real, asyncio=asyncio_view)
    try:
        yield
    finally:
        module.websockets = real


def gated_viser(factory: Callable[..., Any], **kwargs: Any) -> tuple[Any, str]:
    """Build a viser server through ``factory`` with the gate; returns (server, secret).

    Raises:
        ViserGateError: the gate could not be installed (the server is stopped again).
    """
    from viser.infra import _infra

    if not hasattr(_infra, "websockets"):
        raise ViserGateError("this viser version has no websockets seam for the gate")
    secret = secrets.token_urlsafe(32)
    installed: list[bool] = []
    with _swap_lock, _swapped(_infra, secret, installed):
        server = factory(**kwargs)
    if not installed:
        server.stop()
        raise ViserGateError("viser did not build its server through websockets.asyncio.server.serve")
    return server, secret
