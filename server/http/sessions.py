"""Login sessions: what each one was granted, and revocation when that changes.

A :class:`Session` remembers the user, the role it was granted and a fingerprint of the
password hash at login. :meth:`Auth.principal <server.http.auth.Auth.principal>` checks all
three against the current user file on every use, so a password change, a demotion or a
removal ends the session at once; :meth:`SessionStore.revoke` tells the listeners (the
websocket hub closes that session's sockets with 1008).

The store keeps plain data behind a small interface (``add``, ``get``, ``remove``,
``items``) so a persistent store can replace the in-memory one later.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Session:
    """One login. ``key`` is :func:`session_key` of the session id: the id itself lives only
    in the signed cookie, so neither memory dumps of the store nor ``sessions.json`` hold a
    live cookie. ``credential`` is a digest of the password hash at login."""

    key: str
    username: str
    role: str
    credential: str
    expiry_ns: int


def session_key(sid: str) -> str:
    """The SHA-256 (hex) of a session id: what the store keys the session by. The id is 18
    random bytes (``secrets.token_urlsafe``), so an unsalted fast hash cannot be reversed."""
    return hashlib.sha256(sid.encode()).hexdigest()


def credential_of(password_hash: str) -> str:
    """A short digest of a stored password hash (a changed password changes it)."""
    return hashlib.sha256(password_hash.encode()).hexdigest()[:32]


class SessionStore:
    """Sessions by :func:`session_key`, in memory. ``listeners`` are called with each revoked
    session."""

    def __init__(self, max_sessions: int = 10_000) -> None:
        self._sessions: dict[str, Session] = {}
        self.max_sessions = max_sessions
        self.listeners: list[Callable[[Session, str], None]] = []

    def add(self, session: Session) -> None:
        self._sessions[session.key] = session

    def get(self, key: str) -> Session | None:
        return self._sessions.get(key)

    def remove(self, key: str) -> Session | None:
        return self._sessions.pop(key, None)

    def items(self) -> Iterator[Session]:
        return iter(list(self._sessions.values()))

    def __len__(self) -> int:
        return len(self._sessions)

    def revoke(self, key: str, reason: str) -> None:
        """End a session and tell the listeners (they close its sockets)."""
        session = self.remove(key)
        if session is None:
            return
        for cb in list(self.listeners):
            cb(session, reason)
