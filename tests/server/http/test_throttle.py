"""The login throttle: per-address back-off; per-user limit only for failing addresses."""

from __future__ import annotations

import pytest

from server.http.throttle import LoginThrottle


def _clock() -> tuple[list[int], LoginThrottle]:
    now = [0]
    return now, LoginThrottle(3, lambda: now[0], free_failures=4, max_backoff_s=8.0)


def test_a_failing_user_does_not_lock_out_other_addresses() -> None:
    now, t = _clock()
    for _ in range(3):
        assert t.retry_after_s("admin", "10.0.0.9") is None
        t.failed("admin", "10.0.0.9")
    assert t.retry_after_s("admin", "10.0.0.9") == pytest.approx(60.0)  # the failing address
    assert t.retry_after_s("admin", "10.0.0.1") is None  # an address that is not failing
    now[0] = 61 * 10**9
    assert t.retry_after_s("admin", "10.0.0.9") is None  # the window passed


def test_address_back_off_doubles_and_is_capped() -> None:
    now, t = _clock()
    waits = []
    for i in range(9):
        t.failed(f"user{i}", "10.0.0.9")  # different names: only the address rule applies
        waits.append(t.retry_after_s(f"other{i}", "10.0.0.9"))
    assert waits[:4] == [None] * 4
    assert waits[4:] == [pytest.approx(w) for w in (1.0, 2.0, 4.0, 8.0, 8.0)]
    now[0] += int(8.5e9)
    assert t.retry_after_s("x", "10.0.0.9") is None
    assert t.retry_after_s("x", "10.0.0.8") is None


def test_success_clears_the_address_only() -> None:
    _, t = _clock()
    for _ in range(3):
        t.failed("admin", "a")
    t.succeeded("admin", "a")
    assert t.retry_after_s("admin", "a") is None  # the address is no longer failing
    t.failed("admin", "a")
    assert t.retry_after_s("admin", "a") is not None  # but the user's failures still count


def test_memory_is_bounded() -> None:
    now = [0]
    t = LoginThrottle(3, lambda: now[0], max_keys=100)
    for i in range(1000):
        t.failed(f"name{i}", f"addr{i}")
    assert t.tracked_keys <= 200
