"""Users, password hashes, sessions, login rate limit and the Origin check.

* Users live in ``<state_dir>/users.json`` (written atomically): name -> role and an scrypt
  hash ``scrypt$<n>$<r>$<p>$<salt b64>$<hash b64>``.
* A session is a random id kept in a session store (``server.http.sessions``; the app
  persists it with ``server.http.session_store.SessionFile`` so a restart logs nobody out)
  and sent as a signed (itsdangerous), HttpOnly, SameSite=Strict cookie (Secure under TLS).
  Logout, a password change, a changed role and a removed user revoke it (its websockets are
  closed with 1008). The user file is re-read when it changes on disk.
* Passwords are checked with scrypt on a bounded thread pool (``server.http.pool``), never on
  the event loop. Logins are throttled per address with back-off (``server.http.throttle``).
* ``check_origin`` refuses state-changing requests whose Origin is not in the allow-list
  (a missing Origin counts as foreign): browsers always send it on such requests, and the
  websocket endpoint runs the same check before accepting.

FastAPI dependencies for routes: :func:`require_user`, :func:`require_operator`,
:func:`check_origin`. They find the :class:`Auth` in ``server.app_state.get_state(request)``.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import logging
import re
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from fastapi import HTTPException, Request, status
from itsdangerous import BadSignature, URLSafeTimedSerializer
from starlette.requests import HTTPConnection

from server.atomic import atomic_write
from server.errors import AuthError
from server.http.pool import BoundedPool
from server.http.sessions import Session, SessionStore, credential_of, session_key
from server.http.throttle import LoginThrottle

log = logging.getLogger("amr.auth")

Role = Literal["operator", "viewer"]
ROLES: tuple[Role, ...] = ("operator", "viewer")
COOKIE_NAME = "amr_session"
_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]{1,32}$")
MAX_PASSWORD_BYTES = 1024

# scrypt cost: ~50 ms on the robot PC; interactive logins only.
_SCRYPT_N, _SCRYPT_R, _SCRYPT_P = 2**14, 8, 1


def hash_password(password: str, n: int = _SCRYPT_N, r: int = _SCRYPT_R, p: int = _SCRYPT_P) -> str:
    """Hash a password with scrypt and a fresh 16-byte salt."""
    salt = secrets.token_bytes(16)
    digest = hashlib.scrypt(password.encode(), salt=salt, n=n, r=r, p=p, dklen=32)
    b64 = base64.b64encode
    return f"scrypt${n}${r}${p}${b64(salt).decode()}${b64(digest).decode()}"


def verify_password(password: str, encoded: str) -> bool:
    """Check a password against an encoded scrypt hash (constant-time compare)."""
    try:
        scheme, n, r, p, salt, digest = encoded.split("$")
        if scheme != "scrypt":
            return False
        want = base64.b64decode(digest)
        got = hashlib.scrypt(
            password.encode(), salt=base64.b64decode(salt), n=int(n), r=int(r), p=int(p), dklen=len(want)
        )
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(got, want)


@dataclass(frozen=True, slots=True)
class User:
    """A stored user."""

    username: str
    role: Role
    password_hash: str


@dataclass(frozen=True, slots=True)
class Principal:
    """The authenticated user of a request or websocket."""

    username: str
    role: Role
    session_id: str


class UserStore:
    """The users file. Re-read when it changes on disk (``passwd`` while the server runs).

    A file that is corrupt when the store is made raises ``AuthError`` (the server does not
    start on it). One that turns corrupt later (a bad hand edit while the server runs) is
    logged once, and the last good user table stays in force for the sessions already open;
    ``problem`` then says why, and logins are refused with that reason (503) until the file
    is fixed, so a half-edited file can never let in someone it was meant to remove.
    """

    def __init__(self, path: Path) -> None:
        self._path = Path(path)
        self._users: dict[str, User] = {}
        self._stamp: tuple[int, int, int] | None = None  # (mtime ns, inode, size)
        self._bad_stamp: tuple[int, int, int] | None = None  # the corrupt version last seen
        self._loaded = False
        #: why the users file on disk is not in force (None: it is)
        self.problem: str | None = None
        self._reload()

    @property
    def path(self) -> Path:
        return self._path

    def _reload(self) -> None:
        try:
            st = self._path.stat()
        except FileNotFoundError:
            self._users, self._stamp, self._loaded, self.problem = {}, None, True, None
            return
        stamp = (st.st_mtime_ns, st.st_ino, st.st_size)
        if stamp in (self._stamp, self._bad_stamp):
            return
        try:
            users = self._parse()
        except AuthError as exc:
            if not self._loaded:
                raise
            self._bad_stamp, self.problem = stamp, str(exc)
            log.error(
                "%s; keeping the last good user table (%d users) and refusing logins until it is fixed",
                exc,
                len(self._users),
            )
            return
        self._users, self._stamp, self._bad_stamp = users, stamp, None
        if self.problem is not None:
            log.info("users file %s is readable again", self._path)
        self._loaded, self.problem = True, None

    def _parse(self) -> dict[str, User]:
        try:
            doc = json.loads(self._path.read_text(encoding="utf-8"))
            users = {name: User(name, entry["role"], entry["hash"]) for name, entry in doc["users"].items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise AuthError(f"users file {self._path} is corrupt: {str(exc)[:120]}") from exc
        for u in users.values():
            if u.role not in ROLES:
                raise AuthError(
                    f"users file {self._path}: user {u.username[:40]!r} has unknown role {u.role[:40]!r}"
                )
        return users

    def refresh(self) -> str | None:
        """Re-read the file if it changed; returns ``problem``."""
        self._reload()
        return self.problem

    def get(self, username: str) -> User | None:
        self._reload()
        return self._users.get(username)

    def __len__(self) -> int:
        self._reload()
        return len(self._users)

    def names(self) -> list[str]:
        self._reload()
        return sorted(self._users)

    def set_user(self, username: str, password: str, role: Role) -> User:
        """Create or update a user (hashes the password) and save the file atomically."""
        if not _NAME_RE.match(username):
            raise AuthError("user names are 1-32 characters of letters, digits, '_', '.', '-'")
        if role not in ROLES:
            raise AuthError(f"role must be one of {', '.join(ROLES)}")
        if not 8 <= len(password.encode()) <= MAX_PASSWORD_BYTES:
            raise AuthError(f"passwords are 8 to {MAX_PASSWORD_BYTES} bytes long")
        self._reload()
        user = User(username, role, hash_password(password))
        users = dict(self._users)
        users[username] = user
        self._write(users)
        return user

    def remove_user(self, username: str) -> bool:
        """Delete a user and save the file; False if there was no such user."""
        self._reload()
        if username not in self._users:
            return False
        users = {k: v for k, v in self._users.items() if k != username}
        self._write(users)
        return True

    def _write(self, users: dict[str, User]) -> None:
        doc = {"users": {u.username: {"role": u.role, "hash": u.password_hash} for u in users.values()}}
        self._path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(self._path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
        st = self._path.stat()
        self._users, self._stamp = users, (st.st_mtime_ns, st.st_ino, st.st_size)

    def authenticate(self, username: str, password: str) -> User | None:
        """The user if the password matches, else None (same work for unknown users)."""
        user = self.get(username)
        if user is None or len(password.encode()) > MAX_PASSWORD_BYTES:
            # Hash anyway so an unknown name takes as long as a wrong password.
            verify_password(password[:64], _DUMMY_HASH)
            return None
        return user if verify_password(password, user.password_hash) else None


_DUMMY_HASH = (
    "scrypt$16384$8$1$" + base64.b64encode(bytes(16)).decode() + "$" + base64.b64encode(bytes(32)).decode()
)


def load_or_create_secret(path: Path) -> bytes:
    """The session signing secret, generated on first use and kept in the state dir."""
    try:
        data = path.read_bytes().strip()
        if len(data) >= 32:
            return data
    except FileNotFoundError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    secret = secrets.token_urlsafe(48).encode()
    atomic_write(path, secret.decode() + "\n")
    return secret


class Auth:
    """Sessions and checks for one app. Owned by the lifespan (``AppState.auth``).

    Sessions live in ``sessions`` (:class:`server.http.sessions.SessionStore`); each use
    re-checks the session against the user file, so a changed password, a changed role or a
    removed user ends it (``sweep`` does the same for every session, once a second from the
    lifespan, so open websockets are closed without waiting for their next message).
    """

    def __init__(
        self,
        users: UserStore,
        secret: bytes,
        allowed_origins: frozenset[str],
        *,
        secure_cookies: bool = False,
        session_max_age_s: float = 12 * 3600.0,
        login_attempts_per_minute: int = 5,
        clock: Callable[[], int] = time.monotonic_ns,
        hash_pool: BoundedPool | None = None,
        sessions: SessionStore | None = None,
    ) -> None:
        self.users = users
        self.allowed_origins = allowed_origins
        self.secure_cookies = secure_cookies
        self.session_max_age_s = session_max_age_s
        self._clock = clock
        self._signer = URLSafeTimedSerializer(secret, salt="amr-console-session")
        self.sessions = SessionStore() if sessions is None else sessions
        self.throttle = LoginThrottle(login_attempts_per_minute, clock)
        self.hash_pool = (
            hash_pool if hash_pool is not None else BoundedPool("scrypt", workers=1, max_pending=8)
        )

    def close(self) -> None:
        self.hash_pool.close()

    # -- logins
    async def authenticate(self, username: str, password: str) -> User | None:
        """Check a password on the hash pool (never on the event loop).

        Raises:
            PoolBusyError: the pool is full; answer 503 and let the client retry.
        """
        return await self.hash_pool.run(self.users.authenticate, username, password)

    # -- sessions
    def create_session(self, username: str) -> tuple[str, str]:
        """Start a session for a stored user; returns (session id, signed cookie value)."""
        user = self.users.get(username)
        if user is None:
            raise AuthError(f"no user {username!r}")
        sid = secrets.token_urlsafe(18)
        expiry = self._clock() + int(self.session_max_age_s * 1e9)
        credential = credential_of(user.password_hash)
        self.sessions.add(Session(session_key(sid), user.username, user.role, credential, expiry))
        if len(self.sessions) > self.sessions.max_sessions:
            self._expire()
        return sid, self._signer.dumps(sid)

    def end_session(self, cookie: str | None) -> None:
        """Logout: forget the session and close its websockets."""
        sid = self._sid(cookie)
        if sid is not None:
            self.sessions.revoke(session_key(sid), "logged out")

    def _expire(self) -> None:
        now = self._clock()
        for session in self.sessions.items():
            if session.expiry_ns < now:
                self.sessions.revoke(session.key, "session expired")

    def _sid(self, cookie: str | None) -> str | None:
        if not cookie or len(cookie) > 512:
            return None
        try:
            sid = self._signer.loads(cookie, max_age=int(self.session_max_age_s))
        except BadSignature:
            return None
        return sid if isinstance(sid, str) else None

    def _still_valid(self, session: Session) -> str | None:
        """None if the session still stands, else why it ended."""
        if session.expiry_ns < self._clock():
            return "session expired"
        user = self.users.get(session.username)
        if user is None:
            return "user removed"
        if user.role != session.role:
            return f"role changed to {user.role}"
        if credential_of(user.password_hash) != session.credential:
            return "password changed"
        return None

    def principal(self, cookie: str | None) -> Principal | None:
        """Who a session cookie belongs to (None: no, bad, expired, ended or revoked session)."""
        sid = self._sid(cookie)
        session = None if sid is None else self.sessions.get(session_key(sid))
        if session is None:
            return None
        why = self._still_valid(session)
        if why is not None:
            self.sessions.revoke(session.key, why)
            return None
        return Principal(session.username, session.role, session.key)  # type: ignore[arg-type]

    def sweep(self) -> int:
        """Re-check every session against the user file; returns how many were revoked."""
        revoked = 0
        for session in self.sessions.items():
            why = self._still_valid(session)
            if why is not None:
                self.sessions.revoke(session.key, why)
                revoked += 1
        return revoked

    # -- checks
    def origin_ok(self, origin: str | None) -> bool:
        return origin is not None and origin.rstrip("/") in self.allowed_origins


def _auth(conn: HTTPConnection) -> Auth:
    from server.app_state import get_state

    return get_state(conn).need_auth()


async def require_user(request: Request) -> Principal:
    """Dependency: the logged-in user, else 401."""
    principal = _auth(request).principal(request.cookies.get(COOKIE_NAME))
    if principal is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "not logged in")
    return principal


async def require_operator(request: Request) -> Principal:
    """Dependency: a logged-in operator, else 401/403."""
    principal = await require_user(request)
    if principal.role != "operator":
        raise HTTPException(status.HTTP_403_FORBIDDEN, "operators only")
    return principal


async def check_origin(request: Request) -> None:
    """Dependency for state-changing routes: the Origin must be allowed, else 403."""
    origin = request.headers.get("origin")
    if not _auth(request).origin_ok(origin):
        shown = "missing" if origin is None else f"{origin[:100]!r} not allowed"
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"Origin {shown}")
