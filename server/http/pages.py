"""The console's static files from ``web/`` (no build step).

Without a session there is nothing but the login page: ``/login`` and the few files it
loads (``PUBLIC_FILES``) are served to anyone; every other file needs a session (``/``
redirects to ``/login``, anything else answers 401). Paths are resolved inside ``web/``
only; anything that escapes it is a 404.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.responses import FileResponse, RedirectResponse, Response

from server.app_state import get_state
from server.http.auth import COOKIE_NAME

router = APIRouter(include_in_schema=False)

WEB_ROOT = Path(__file__).resolve().parent.parent.parent / "web"
#: Files the login page needs before anyone is logged in (paths relative to ``web/``).
PUBLIC_FILES = frozenset({"login.html", "console.css", "js/login.js", "favicon.ico"})
_NO_CACHE = {"Cache-Control": "no-cache"}


def _logged_in(request: Request) -> bool:
    auth = get_state(request).need_auth()
    return auth.principal(request.cookies.get(COOKIE_NAME)) is not None


def _file(rel: str) -> Path:
    root = WEB_ROOT.resolve()
    try:
        path = (root / rel).resolve()
    except (OSError, ValueError) as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such file") from exc
    if not path.is_relative_to(root) or not path.is_file():
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such file")
    return path


@router.get("/")
async def index(request: Request) -> Response:
    if not _logged_in(request):
        return RedirectResponse("/login", status_code=status.HTTP_303_SEE_OTHER)
    return FileResponse(_file("index.html"), headers=_NO_CACHE)


@router.get("/login")
async def login_page() -> Response:
    return FileResponse(_file("login.html"), headers=_NO_CACHE)


@router.get("/{rel:path}")
async def static_file(rel: str, request: Request) -> Response:
    if rel.startswith("api/") or rel == "ws":
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such endpoint")
    if rel not in PUBLIC_FILES and not _logged_in(request):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "not logged in")
    return FileResponse(_file(rel), headers=_NO_CACHE)
