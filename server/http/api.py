"""HTTP API: login/logout, status, health, recording (docs/http-api.md).

Every state-changing route depends on ``check_origin`` (403 for a foreign or missing
Origin); reading routes need a session (401). Errors are JSON ``{"detail": reason}``.
Map downloads and upload live in ``server.http.map``.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from pydantic import BaseModel, ConfigDict, Field

from server.app_state import get_state
from server.control.runtime import RobotRuntime
from server.http.auth import (
    COOKIE_NAME,
    Auth,
    Principal,
    check_origin,
    require_operator,
    require_user,
)
from server.http.pool import PoolBusyError

router = APIRouter(prefix="/api", tags=["api"])


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LoginIn(_In):
    username: Annotated[str, Field(min_length=1, max_length=64)]
    password: Annotated[str, Field(min_length=1, max_length=1024)]


class SessionOut(BaseModel):
    username: str
    role: Literal["operator", "viewer"]


class PoseOut(BaseModel):
    x_m: float
    y_m: float
    theta_rad: float


class LeaseOut(BaseModel):
    user: str
    session: str


class DeviceOut(BaseModel):
    link: str
    last_error: str | None
    message_rate_hz: float


class StatusOut(BaseModel):
    pose: PoseOut
    map_version: int
    lease: LeaseOut | None
    estop: bool
    safety_reasons: list[str]
    devices: dict[str, DeviceOut]
    recording: bool


class HealthOut(BaseModel):
    status: Literal["ok"]


class RecordingIn(_In):
    action: Literal["start", "stop"]


class RecordingOut(BaseModel):
    active: bool
    path: str | None


def _auth(request: Request) -> Auth:
    return get_state(request).need_auth()


def _runtime(request: Request) -> RobotRuntime:
    return get_state(request).need_runtime()


UserDep = Annotated[Principal, Depends(require_user)]
OperatorDep = Annotated[Principal, Depends(require_operator)]
_changing = [Depends(check_origin)]


@router.post(
    "/login",
    response_model=SessionOut,
    dependencies=_changing,
    summary="Log in; sets the session cookie",
    responses={
        401: {"description": "wrong user name or password"},
        429: {"description": "too many failed attempts from this address"},
        503: {"description": "too many logins in progress, or the users file is unreadable"},
    },
)
async def login(body: LoginIn, request: Request, response: Response) -> SessionOut:
    auth = _auth(request)
    if auth.users.refresh() is not None:  # a bad edit of the users file (logged with the cause)
        raise HTTPException(
            status.HTTP_503_SERVICE_UNAVAILABLE,
            "logins are refused until the users file is fixed: it is unreadable (see the server log)",
            headers={"Retry-After": "5"},
        )
    client = request.client.host if request.client else "unknown"
    wait = auth.throttle.retry_after_s(body.username, client)
    if wait is not None:
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            "too many failed logins; try again later",
            headers={"Retry-After": str(max(1, math.ceil(wait)))},
        )
    try:
        user = await auth.authenticate(body.username, body.password)
    except PoolBusyError as exc:
        raise HTTPException(
            status.HTTP_503_SERVICE_UNAVAILABLE, "too many logins in progress", headers={"Retry-After": "1"}
        ) from exc
    if user is None:
        auth.throttle.failed(body.username, client)
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong user name or password")
    auth.throttle.succeeded(body.username, client)
    _, cookie = auth.create_session(user.username)
    response.set_cookie(
        COOKIE_NAME,
        cookie,
        max_age=int(auth.session_max_age_s),
        httponly=True,
        samesite="strict",
        secure=auth.secure_cookies,
        path="/",
    )
    return SessionOut(username=user.username, role=user.role)


@router.post("/logout", status_code=status.HTTP_204_NO_CONTENT, dependencies=_changing, summary="Log out")
async def logout(request: Request) -> Response:
    _auth(request).end_session(request.cookies.get(COOKIE_NAME))
    response = Response(status_code=status.HTTP_204_NO_CONTENT)
    response.delete_cookie(COOKIE_NAME, path="/", httponly=True, samesite="strict")
    return response


@router.get("/session", response_model=SessionOut, summary="Who is logged in")
async def session(user: UserDep) -> SessionOut:
    return SessionOut(username=user.username, role=user.role)


@router.get("/health", response_model=HealthOut, summary="Liveness (no login; for the container healthcheck)")
async def health() -> HealthOut:
    return HealthOut(status="ok")


@router.get("/status", response_model=StatusOut, summary="Robot status")
async def robot_status(request: Request, user: UserDep) -> StatusOut:
    del user
    rt = _runtime(request)
    pose = rt.pose
    st = rt.safety_state
    holder = rt.lease.holder
    return StatusOut(
        pose=PoseOut(x_m=pose.x_m, y_m=pose.y_m, theta_rad=pose.theta_rad),
        map_version=rt.hub.stream.version,
        lease=None if holder is None else LeaseOut(user=rt.lease.holder_user or "", session=holder),
        estop=st.estop,
        safety_reasons=list(st.reasons),
        devices={
            name: DeviceOut(link=s.link.value, last_error=s.last_error, message_rate_hz=s.message_rate_hz)
            for name, s in sorted(rt.devices.items())
        },
        recording=rt.recording.active,
    )


@router.post(
    "/recording",
    response_model=RecordingOut,
    dependencies=_changing,
    summary="Start or stop the MCAP recording (operators)",
    responses={409: {"description": "cannot start or stop now"}},
)
async def recording(body: RecordingIn, request: Request, user: OperatorDep) -> RecordingOut:
    del user
    rt = _runtime(request)
    reason = rt.recording_action(body.action)
    if reason is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, reason)
    return RecordingOut(active=rt.recording.active, path=rt.recording.path)
