"""The app's shared objects, typed: one :class:`AppState` on ``app.state.amr``.

The lifespan (``server.app``) fills it as it builds each part; handlers reach it with
:func:`get_state` (from the app, a request or a websocket) and take what they need with the
``need_*`` accessors, which answer 503 while a part is not there (before start-up, or an
app assembled by a test with only some parts). There are no module globals.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

from fastapi import HTTPException, status
from starlette.applications import Starlette
from starlette.requests import HTTPConnection

if TYPE_CHECKING:
    from server.control.runtime import RobotRuntime
    from server.http.auth import Auth
    from server.http.pool import BoundedPool
    from server.http.tile_sources import TileSource
    from server.maps.persistence import Autosaver
    from server.maps.revisions import RevisionStore
    from server.settings import Settings
    from server.sinks.foxglove_bridge import FoxgloveBridge
    from server.sinks.viz3d import Viz3D
    from server.stream.history import EventLog
    from server.stream.hub import Hub

STATE_ATTRIBUTE = "amr"
_T = TypeVar("_T")


@dataclass
class AppState:
    """Everything the handlers share; None until the lifespan has built it (or never, for
    the optional ``revisions``, ``viz`` and ``foxglove``)."""

    settings: Settings | None = None
    auth: Auth | None = None
    hub: Hub | None = None
    runtime: RobotRuntime | None = None
    revisions: RevisionStore | None = None
    autosaver: Autosaver | None = None
    viz: Viz3D | None = None
    foxglove: FoxgloveBridge | None = None
    #: changes at every start: tells the console a restart happened
    server_id: str | None = None
    events: EventLog | None = None
    #: the bounded pool map downloads and uploads are encoded on (never the event loop)
    exports: BoundedPool | None = None
    #: the GPS map's offline tile archive (``server.gps_tiles_file``), and why it is not open
    tiles: TileSource | None = None
    tiles_error: str | None = None

    def need_settings(self) -> Settings:
        return _need(self.settings, "the settings")

    def need_auth(self) -> Auth:
        return _need(self.auth, "authentication")

    def need_hub(self) -> Hub:
        return _need(self.hub, "the websocket hub")

    def need_runtime(self) -> RobotRuntime:
        return _need(self.runtime, "the robot runtime")

    def need_exports(self) -> BoundedPool:
        return _need(self.exports, "map export")

    def need_autosaver(self) -> Autosaver:
        return _need(self.autosaver, "map saving")

    def need_revisions(self) -> RevisionStore:
        if self.revisions is None:
            raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "map revisions are not enabled")
        return self.revisions


def _need(value: _T | None, what: str) -> _T:
    if value is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, f"{what} is not ready")
    return value


def get_state(where: Starlette | HTTPConnection) -> AppState:
    """The app's :class:`AppState` (created empty on first use)."""
    app = where if isinstance(where, Starlette) else where.app
    state = getattr(app.state, STATE_ATTRIBUTE, None)
    if state is None:
        state = AppState()
        setattr(app.state, STATE_ATTRIBUTE, state)
    if not isinstance(state, AppState):
        raise TypeError(f"app.state.{STATE_ATTRIBUTE} is a {type(state).__name__}, not an AppState")
    return state
