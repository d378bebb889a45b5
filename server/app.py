"""The app factory: ``create_app(settings)`` and the lifespan that owns every resource.

The lifespan builds, in order: auth (users file, session secret, the persisted sessions),
the mapper (continuing the autosaved map when there is one), the map revisions, the map
stream and hub, the robot runtime with its safety supervisor and lease, the control thread
(``server.control.control_loop``: the supervisor's tick, the e-stop latch and the PLC
driver run there), the devices (the simulator and emulators in sim mode, or the hardware
links), the autosaver; and tears them down in reverse (the control thread stops after the
devices), saving the map last. Handlers reach them through the typed
``server.app_state.AppState`` on ``app.state`` (``get_state(request).need_runtime()`` ...);
there are no module globals.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import secrets
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import HTTPConnection

from mapping.config import RobotConfig, robot_config_from_dict
from mapping.mapper import Mapper
from mapping.pose import make_pose_source
from server.app_state import get_state
from server.control.estop_store import ESTOP_FILE, EStopStore
from server.control.runtime import RobotRuntime
from server.control.safety import SafetyEvent
from server.errors import AuthError
from server.gc_pause import frozen_heap
from server.http.auth import COOKIE_NAME, Auth, UserStore, load_or_create_secret
from server.http.limits import BodyLimitMiddleware
from server.http.pool import BoundedPool
from server.http.session_store import SESSIONS_FILE, SessionFile
from server.http.sessions import Session
from server.maps.persistence import MAP_FILE, POSE_FILE, Autosaver, load_map, load_pose
from server.maps.slam_persistence import SLAM_FILE, SlamSaver, restore_slam
from server.settings import Settings
from server.stream.history import EVENTS_FILE, EventLog
from server.stream.hub import Hub
from server.stream.mapstream import MapStream

log = logging.getLogger("amr.app")

USERS_FILE = "users.json"
SECRET_FILE = "session.key"
REVISIONS_FILE = "revisions.json"

#: Starts the devices feeding a runtime inside an exit stack (see ``server.devices.wiring``).
DeviceStarter = Callable[[Settings, RobotRuntime, contextlib.AsyncExitStack], Any]


def robot_config(settings: Settings) -> RobotConfig:
    """The mapping configuration from the ``[robot]`` table and the pose-source override.

    In sim mode without a ``[robot]`` table it is the simulated robot's calibration
    (``sim.evaluate.robot_config_for``), so odometry matches the simulated tracks.
    """
    if settings.use_sim and not settings.robot:
        from sim.evaluate import robot_config_for
        from sim.simulation import SimConfig

        cfg = robot_config_for(SimConfig(seed=settings.sim.seed), settings.server.pose_source or "scanmatch")
    else:
        cfg = robot_config_from_dict(settings.robot)
    if settings.server.pose_source is not None:
        cfg = dataclasses.replace(cfg, pose_source=settings.server.pose_source)
    return cfg


def create_app(
    settings: Settings,
    *,
    clock: Callable[[], int] = time.monotonic_ns,
    start_devices: DeviceStarter | None = None,
    names: tuple[str, ...] | None = None,
) -> FastAPI:
    """Build the FastAPI app.

    Args:
        settings: everything configurable.
        clock: monotonic ns clock for safety, sessions and rate limits.
        start_devices: overrides ``server.devices.wiring.start_devices`` (benchmarks and tests
            that feed the runtime directly).
        names: the host names and addresses the console answers to (Host and Origin checks
            unless ``auth.trusted_hosts``/``allowed_origins`` are set); default
            ``server.http.netnames.local_names`` of the bind host.
    """
    if names is None:
        from server.http.netnames import local_names

        names = local_names(settings.server.host)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        state_dir = settings.state_dir
        state_dir.mkdir(parents=True, exist_ok=True)
        shared = get_state(app)
        shared.settings = settings
        users = UserStore(state_dir / USERS_FILE)
        shared.server_id = secrets.token_hex(8)  # tells the console a restart happened
        if settings.server.gps_tiles_file:
            # A bad archive never stops the robot's server: the GPS panel says why and falls
            # back to the tile URL or the lat/lon grid.
            from server.errors import TileSourceError
            from server.http.tile_sources import open_tiles

            try:
                shared.tiles = await asyncio.to_thread(open_tiles, settings.server.gps_tiles_file)
            except TileSourceError as exc:
                shared.tiles_error = str(exc)
                log.error("GPS offline tiles off: %s", exc)
        auth = shared.auth = Auth(
            users,
            load_or_create_secret(state_dir / SECRET_FILE),
            settings.origins(names),
            secure_cookies=settings.tls,
            session_max_age_s=settings.auth.session_max_age_s,
            login_attempts_per_minute=settings.auth.login_attempts_per_minute,
            clock=clock,
            sessions=SessionFile(state_dir / SESSIONS_FILE, clock=clock),
        )
        config = robot_config(settings)
        grid = await asyncio.to_thread(load_map, state_dir / MAP_FILE, config.grid)
        if grid is not None:
            log.info("continuing the saved map (%dx%d cells)", grid.width, grid.height)
        # Live: no per-scan trajectory in the pose graph (bounded memory in long runs).
        mapper = Mapper(config, grid, pose_source=make_pose_source(config, keep_trajectory=False))
        # The submaps and pose graph saved with that map, so closures can still move them.
        await asyncio.to_thread(restore_slam, state_dir / SLAM_FILE, mapper if grid is not None else None)
        revisions = _revision_store(state_dir / REVISIONS_FILE)
        stream = MapStream(lambda: mapper.grid, revisions)
        hub = Hub(stream)
        runtime = RobotRuntime(
            mapper,
            hub,
            settings.safety,
            settings.devices.infrared,
            clock,
            control_rt_priority=settings.server.control_rt_priority,
        )
        if grid is not None:  # where the robot is on the continued map is not known yet
            runtime.localization.require(load_pose(state_dir / POSE_FILE), "continuing the saved map")
        if revisions is not None:
            loop = asyncio.get_running_loop()

            def revisions_changed(bounds: tuple[float, float, float, float]) -> None:
                # Called on the worker thread that made the change: mark tiles on the loop.
                loop.call_soon_threadsafe(lambda: hub.map_changed(stream.tiles_in_bounds(bounds)))

            revisions.on_change = revisions_changed
            # Paint the revision layer for the current map now, off the loop.
            await asyncio.to_thread(revisions.layer_cells, stream.geometry())
        autosaver = Autosaver(
            state_dir / MAP_FILE,
            lambda: mapper.grid,
            lambda: stream.version,
            settings.persistence.autosave_period_s,
            pose=lambda: runtime.pose if runtime.localization.localized else None,
            extra=SlamSaver(state_dir / SLAM_FILE, lambda: runtime.mapper, runtime.pose_worker).capture,
        )
        runtime.on_save_map = lambda: asyncio.get_running_loop().create_task(autosaver.save_now())
        runtime.recordings_dir = state_dir / "recordings"
        from server.sinks.recorder import Recorder

        runtime.recorder_factory = Recorder
        events = EventLog(state_dir / EVENTS_FILE)
        events.add("server", "robot server started", None)
        runtime.on_event = events.add
        shared.events = events
        # The control thread: started here, before the devices (the PLC driver lives on its
        # loop), stopped last of all (after the devices closed on it).
        await runtime.control.start()
        try:
            estop_hook = await _restore_estop(runtime, EStopStore(state_dir / ESTOP_FILE))
        except BaseException:
            await runtime.control.stop()
            raise

        # A revoked session (logout, password change, demotion, removal) closes its sockets.
        def close_sockets(session: Session, why: str) -> None:
            hub.close_session(session.key, why)

        auth.sessions.listeners.append(close_sockets)
        exports = shared.exports = BoundedPool("map-export", workers=1, max_pending=4)
        shared.hub, shared.runtime = hub, runtime
        shared.revisions, shared.autosaver = revisions, autosaver
        async with contextlib.AsyncExitStack() as stack:
            stack.push_async_callback(runtime.control.stop)
            if settings.server.viz3d:
                from server.sinks.viser_gate import ViserGateError
                from server.sinks.viz3d import Viz3D

                viz = Viz3D()
                try:
                    await asyncio.to_thread(viz.start)
                except ViserGateError as exc:  # never run it without its gate
                    log.error("3D view off: %s", exc)
                else:
                    stack.push_async_callback(asyncio.to_thread, viz.stop)
                    shared.viz = runtime.viz = viz
            if settings.server.foxglove_port is not None:
                from server.sinks.foxglove_bridge import FoxgloveBridge

                bridge = FoxgloveBridge(port=settings.server.foxglove_port, laser_mount=_mount_pose(config))
                await asyncio.to_thread(bridge.start)
                stack.push_async_callback(asyncio.to_thread, bridge.stop)
                shared.foxglove = runtime.foxglove = bridge
                log.info("foxglove websocket: %s", bridge.url)
            if settings.server.mdns:
                await _announce(settings, names, stack)
            if start_devices is None:
                from server.devices.wiring import start_devices as default_devices

                await default_devices(settings, runtime, stack)
            else:
                await start_devices(settings, runtime, stack)
            await runtime.start()
            from server.control.autonomy import AutonomyService
            from server.control.link_trail_store import TRAIL_FILE

            keepout = revisions.keepout_cells if revisions is not None else None
            # The link trail is in the map frame: continued with the saved map, else fresh.
            autonomy = runtime.autonomy = AutonomyService(
                runtime, settings.autonomy, keepout, state_dir / TRAIL_FILE, restore_trail=grid is not None
            )
            await autonomy.start()
            if settings.server.record:
                reason = runtime.start_recording(Path(settings.server.record))
                if reason is not None:
                    raise RuntimeError(f"--record: {reason}")
            saver = asyncio.create_task(autosaver.run(), name="autosave")
            watcher = asyncio.create_task(_watch_users(auth), name="users-watch")
            # Everything is built: later GC passes skip the start-up heap (server.gc_pause).
            stack.enter_context(frozen_heap())
            try:
                yield
            finally:
                for task in (saver, watcher):
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await task
                # The shutdown's own e-stop is not stored: the file keeps the operator's latch.
                await runtime.control.call(lambda c: c.event_hooks.remove(estop_hook))
                auth.close()
                exports.close()
                if shared.tiles is not None:
                    shared.tiles.close()
                await autonomy.stop()
                await runtime.stop()
                for ch in list(hub.clients.values()):
                    ch.close()
                await asyncio.to_thread(estop_hook.store.mark_clean_stop)
        # Devices are closed; save last so the file holds everything integrated.
        await autosaver.save_now()

    # No /docs or /redoc: they load Swagger/ReDoc from a CDN the robot cannot reach, and
    # without a login there is nothing but the login page; /openapi.json needs a session.
    app = FastAPI(
        title="amr-console",
        version="0.1.0",
        summary="Onboard server of a tracked mobile robot: live map, teleop, safety.",
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )
    _add_openapi_route(app)
    # Added first, so it runs after the Host check and before any handler reads a body.
    app.add_middleware(BodyLimitMiddleware, session_ok=_has_session)
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=list(settings.hosts(names)))

    from server.http import api, gps, link_trail, mapping_stats, pages, revisions, view3d
    from server.http import map as map_routes
    from server.stream import ws

    app.include_router(api.router)
    app.include_router(gps.router)
    app.include_router(link_trail.router)
    app.include_router(map_routes.router)
    app.include_router(mapping_stats.router)
    app.include_router(revisions.router)
    app.include_router(view3d.router)
    app.include_router(ws.router)
    app.include_router(_viser_router(app))
    app.include_router(pages.router)
    return app


class _EStopHook:
    """Stores the latch on every e-stop and reset, before the event is published. Runs on
    the control thread (``ControlCore.flush``), after the PLC was told to stop."""

    def __init__(self, runtime: RobotRuntime, store: EStopStore) -> None:
        self.runtime, self.store = runtime, store

    def __call__(self, event: SafetyEvent) -> None:
        if event.kind not in ("estop", "estop_reset"):
            return
        st = self.runtime.safety.state  # on the control thread: the supervisor itself
        try:
            self.store.save(st.estop, st.estop_reason)
        except OSError as exc:  # the latch itself holds in memory; say that it is not stored
            log.error("cannot store the e-stop latch in %s: %s", self.store.path, exc)


async def _restore_estop(runtime: RobotRuntime, store: EStopStore) -> _EStopHook:
    """Come up latched when the stored latch says so or the last run crashed."""
    latched, reason = await asyncio.to_thread(store.load)
    if latched:
        await runtime.control.call(lambda c: c.estop(None, f"restored at start: {reason}"))
    st = await runtime.control.call(lambda c: c.safety.state)
    await asyncio.to_thread(store.save, st.estop, st.estop_reason)
    await asyncio.to_thread(store.mark_running)
    hook = _EStopHook(runtime, store)
    await runtime.control.call(lambda c: c.event_hooks.append(hook))
    return hook


#: How often the users file is checked for changes (``amr-console passwd`` while running).
USERS_WATCH_PERIOD_S = 1.0


async def _announce(settings: Settings, names: tuple[str, ...], stack: contextlib.AsyncExitStack) -> None:
    """``server.mdns``: announce the console (``server.http.mdns``); a failure is only logged."""
    import socket

    from server.http.mdns import MdnsAnnouncer, service_info

    try:
        info = service_info(
            names, socket.gethostname(), settings.server.port, "https" if settings.tls else "http"
        )
        announcer = MdnsAnnouncer(info)
        await announcer.start()
    except Exception as exc:  # zeroconf has its own error types; announcing is optional
        log.error("mDNS announce off: %s", exc)
        return
    stack.push_async_callback(announcer.stop)


async def _watch_users(auth: Auth) -> None:
    """Re-check every session against the users file once a period (a stat when unchanged)."""
    while True:
        await asyncio.sleep(USERS_WATCH_PERIOD_S)
        try:
            revoked = auth.sweep()
        except AuthError as exc:  # a hand-edited file gone bad: keep the sessions, say why
            log.error("%s", exc)
            continue
        if revoked:
            log.info("revoked %d session(s) after a change of the users file", revoked)


def _has_session(conn: HTTPConnection) -> bool:
    auth = get_state(conn).auth
    return auth is not None and auth.principal(conn.cookies.get(COOKIE_NAME)) is not None


def _add_openapi_route(app: FastAPI) -> None:
    from fastapi import Depends
    from fastapi.responses import JSONResponse

    from server.http.auth import require_user

    @app.get("/openapi.json", include_in_schema=False, dependencies=[Depends(require_user)])
    async def openapi() -> JSONResponse:
        return JSONResponse(app.openapi())


def _viser_router(app: FastAPI) -> Any:
    """``/viser/``: the 3D view behind the console's session and Origin checks."""
    from fastapi import Request, WebSocket

    from server.sinks.viser_proxy import make_viser_router

    def http_ok(request: Request) -> bool:
        auth = get_state(request).need_auth()
        return auth.principal(request.cookies.get(COOKIE_NAME)) is not None

    def ws_ok(websocket: WebSocket) -> bool:
        auth = get_state(websocket).need_auth()
        return auth.origin_ok(websocket.headers.get("origin")) and (
            auth.principal(websocket.cookies.get(COOKIE_NAME)) is not None
        )

    def get_port() -> int | None:
        viz = get_state(app).viz
        return None if viz is None else int(viz.port)

    def get_secret() -> str | None:
        viz = get_state(app).viz
        return None if viz is None else viz.secret

    return make_viser_router(get_port, http_ok, ws_ok, get_secret)


def _mount_pose(config: RobotConfig) -> Any:
    from mapping.types import Pose2D

    m = config.laser_mount
    return Pose2D(m.x_m, m.y_m, m.yaw_rad)


def _revision_store(path: Path) -> Any:
    try:
        from server.maps.revisions import RevisionStore
    except ImportError:  # the revisions backend is optional
        return None
    return RevisionStore(path)
