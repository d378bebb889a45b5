"""Users, password hashes, sessions, login rate limit and the Origin check.

* Users live in ``<state_dir>/users.json`` (written atomically): name -> role and an scrypt
  hash ``scrypt$<n>$<r>$<p>$<salt b64>$<hash b64>``.
* A session is a random id sent as a signed (itsdangerous), HttpOnly, SameSite=Strict cookie
  (Secure under TLS). The app keeps the ids in a ``server.http.session_store.SessionFile``
  so a restart logs nobody out; logout forgets the id. The role is looked up on every
  request, so a changed role applies at once.
* Login is rate-limited per client address and per user name.
* ``check_origin`` refuses state-changing requests whose Origin is not in the allow-list
  (a missing Origin counts as foreign): browsers always send it on such requests, and the
  websocket endpoint runs the same check before accepting.

FastAPI dependencies for routes: :func:`require_user`, :func:`require_operator`,
:func:`check_origin`. They find the :class:`Auth` at ``request.app.state.auth``.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import re
import secrets
import time
from collections import deque
from collections.abc import Callable, Iterable, MutableMapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from fastapi import HTTPException, Request, status
from itsdangerous import BadSignature, URLSafeTimedSerializer
from starlette.requests import HTTPConnection

from server.errors import AuthError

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


def _atomic_write(path: Path, text: str, mode: int = 0o600) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


class UserStore:
    """The users file. Re-read when it changes on disk (``passwd`` while the server runs)."""

    def __init__(self, path: Path) -> None:
        self._path = Path(path)
        self._users: dict[str, User] = {}
        self._mtime_ns: int | None = None
        self._reload()

    @property
    def path(self) -> Path:
        return self._path

    def _reload(self) -> None:
        try:
            st = self._path.stat()
        except FileNotFoundError:
            self._users, self._mtime_ns = {}, None
            return
        if st.st_mtime_ns == self._mtime_ns:
            return
        try:
            doc = json.loads(self._path.read_text(encoding="utf-8"))
            users = {name: User(name, entry["role"], entry["hash"]) for name, entry in doc["users"].items()}
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise AuthError(f"users file {self._path} is corrupt: {exc}") from exc
        for u in users.values():
            if u.role not in ROLES:
                raise AuthError(f"users file {self._path}: user {u.username!r} has unknown role {u.role!r}")
        self._users, self._mtime_ns = users, st.st_mtime_ns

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
        doc = {"users": {u.username: {"role": u.role, "hash": u.password_hash} for u in users.values()}}
        self._path.parent.mkdir(parents=True, exist_ok=True)
        _atomic_write(self._path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
        self._users, self._mtime_ns = users, self._path.stat().st_mtime_ns
        return user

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
    _atomic_write(path, secret.decode() + "\n")
    return secret


class RateLimiter:
    """At most ``limit`` failed attempts per key in a sliding ``window_s``."""

    def __init__(self, limit: int, window_s: float, clock: Callable[[], int]) -> None:
        self._limit = limit
        self._window_ns = int(window_s * 1e9)
        self._clock = clock
        self._fails: dict[str, deque[int]] = {}

    def _prune(self, key: str, now: int) -> deque[int]:
        q = self._fails.setdefault(key, deque())
        while q and now - q[0] > self._window_ns:
            q.popleft()
        return q

    def retry_after_s(self, keys: Iterable[str]) -> float | None:
        """Seconds until another attempt is allowed, or None if allowed now."""
        now = self._clock()
        worst: float | None = None
        for key in keys:
            q = self._prune(key, now)
            if len(q) >= self._limit:
                wait = (q[0] + self._window_ns - now) / 1e9
                worst = wait if worst is None else max(worst, wait)
        return worst

    def fail(self, keys: Iterable[str]) -> None:
        now = self._clock()
        for key in keys:
            self._prune(key, now).append(now)
        if len(self._fails) > 10_000:  # bound memory under a spray of names
            for k in [k for k, q in self._fails.items() if not q]:
                del self._fails[k]

    def succeed(self, keys: Iterable[str]) -> None:
        for key in keys:
            self._fails.pop(key, None)


class Auth:
    """Sessions and checks for one app. Owned by the lifespan (``app.state.auth``)."""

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
        sessions: MutableMapping[str, tuple[str, int]] | None = None,
    ) -> None:
        self.users = users
        self.allowed_origins = allowed_origins
        self.secure_cookies = secure_cookies
        self.session_max_age_s = session_max_age_s
        self._clock = clock
        self._signer = URLSafeTimedSerializer(secret, salt="amr-console-session")
        # sid -> (username, expiry ns); a server.http.session_store.SessionFile keeps them on disk
        self._sessions: MutableMapping[str, tuple[str, int]] = {} if sessions is None else sessions
        self.limiter = RateLimiter(login_attempts_per_minute, 60.0, clock)
        # Per address the limit is higher: several operators may share one address (NAT).
        self.ip_limiter = RateLimiter(4 * login_attempts_per_minute, 60.0, clock)

    # -- sessions
    def create_session(self, username: str) -> tuple[str, str]:
        """Start a session; returns (session id, signed cookie value)."""
        sid = secrets.token_urlsafe(18)
        self._sessions[sid] = (username, self._clock() + int(self.session_max_age_s * 1e9))
        if len(self._sessions) > 10_000:
            self._expire()
        return sid, self._signer.dumps(sid)

    def end_session(self, cookie: str | None) -> None:
        sid = self._sid(cookie)
        if sid is not None:
            self._sessions.pop(sid, None)

    def _expire(self) -> None:
        now = self._clock()
        for sid in [s for s, (_, exp) in self._sessions.items() if exp < now]:
            del self._sessions[sid]

    def _sid(self, cookie: str | None) -> str | None:
        if not cookie or len(cookie) > 512:
            return None
        try:
            sid = self._signer.loads(cookie, max_age=int(self.session_max_age_s))
        except BadSignature:
            return None
        return sid if isinstance(sid, str) else None

    def principal(self, cookie: str | None) -> Principal | None:
        """Who a session cookie belongs to (None: no, bad, expired or ended session)."""
        sid = self._sid(cookie)
        if sid is None or sid not in self._sessions:
            return None
        username, expiry = self._sessions[sid]
        if expiry < self._clock():
            del self._sessions[sid]
            return None
        user = self.users.get(username)
        if user is None:
            return None
        return Principal(user.username, user.role, sid)

    # -- checks
    def origin_ok(self, origin: str | None) -> bool:
        return origin is not None and origin.rstrip("/") in self.allowed_origins


def _auth(conn: HTTPConnection) -> Auth:
    auth = getattr(conn.app.state, "auth", None)
    if not isinstance(auth, Auth):
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "authentication is not ready")
    return auth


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
