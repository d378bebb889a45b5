"""Login throttling: per address with exponential back-off, per user only for failing addresses.

The rules (``LoginThrottle``):

* An address that fails more than ``free_failures`` times within ``window_s`` must wait
  before its next attempt: 1 s after the next failure, then 2, 4, ... up to ``max_backoff_s``,
  measured from its last failure.
* A user name that failed ``user_limit`` times within ``window_s`` is refused, but only to
  addresses that have failed themselves in that window. An address that is not failing is
  always let in with the right password, so nobody can lock an operator out by spraying
  wrong passwords at their name from elsewhere.

The clock is injected (integer ns); nothing here does I/O. Memory is bounded: the tables are
pruned when they pass ``max_keys``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable


class _Window:
    """Failure stamps per key in a sliding window."""

    def __init__(self, window_ns: int, max_keys: int) -> None:
        self._window_ns = window_ns
        self._max_keys = max_keys
        self._fails: dict[str, deque[int]] = {}

    def recent(self, key: str, now: int) -> deque[int]:
        q = self._fails.get(key)
        if q is None:
            return deque()
        while q and now - q[0] > self._window_ns:
            q.popleft()
        if not q:
            del self._fails[key]
        return q

    def add(self, key: str, now: int) -> None:
        self.recent(key, now)
        self._fails.setdefault(key, deque()).append(now)
        if len(self._fails) > self._max_keys:
            for k in list(self._fails):
                self.recent(k, now)
            while len(self._fails) > self._max_keys:  # still too many: forget the oldest keys
                del self._fails[next(iter(self._fails))]

    def clear(self, key: str) -> None:
        self._fails.pop(key, None)

    def __len__(self) -> int:
        return len(self._fails)


class LoginThrottle:
    """Decides whether a login attempt may be checked now (see the module docstring)."""

    def __init__(
        self,
        user_limit: int,
        clock: Callable[[], int],
        *,
        window_s: float = 60.0,
        free_failures: int | None = None,
        max_backoff_s: float = 60.0,
        max_keys: int = 10_000,
    ) -> None:
        if user_limit < 1:
            raise ValueError("user_limit must be >= 1")
        self.user_limit = user_limit
        self.free_failures = 2 * user_limit if free_failures is None else free_failures
        self.max_backoff_s = max_backoff_s
        self._window_ns = int(window_s * 1e9)
        self._clock = clock
        self._addr = _Window(self._window_ns, max_keys)
        self._user = _Window(self._window_ns, max_keys)

    def retry_after_s(self, username: str, address: str) -> float | None:
        """Seconds until this address may try this user again, or None to try now."""
        now = self._clock()
        addr_fails = self._addr.recent(address, now)
        waits: list[float] = []
        excess = len(addr_fails) - self.free_failures
        if excess > 0:
            backoff_ns = int(min(self.max_backoff_s, 2.0 ** (excess - 1)) * 1e9)
            left = addr_fails[-1] + backoff_ns - now
            if left > 0:
                waits.append(left / 1e9)
        if addr_fails:  # a failing address: the per-user limit applies to it
            user_fails = self._user.recent(username, now)
            if len(user_fails) >= self.user_limit:
                waits.append((user_fails[0] + self._window_ns - now) / 1e9)
        return max(waits) if waits else None

    def failed(self, username: str, address: str) -> None:
        now = self._clock()
        self._addr.add(address, now)
        self._user.add(username, now)

    def succeeded(self, username: str, address: str) -> None:
        """A right password: the address starts afresh (the user's failures stay counted)."""
        del username
        self._addr.clear(address)

    @property
    def tracked_keys(self) -> int:
        return len(self._addr) + len(self._user)
