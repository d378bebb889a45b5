"""``server/control/lease.py``: one holder at a time, explicit take-over, every change
reported as a ``lease`` safety event with the injected clock's stamp."""

from __future__ import annotations

import pytest

from server.control.lease import ControlLease
from server.control.safety import SafetyEvent


class Events:
    def __init__(self) -> None:
        self.seen: list[SafetyEvent] = []

    def on_safety_event(self, event: SafetyEvent) -> None:
        self.seen.append(event)

    def messages(self) -> list[str]:
        return [e.message for e in self.seen]


@pytest.fixture
def events() -> Events:
    return Events()


@pytest.fixture
def lease(events: Events) -> ControlLease:
    now = iter(range(100, 10_000, 100))
    return ControlLease(lambda: next(now), events)


def test_free_lease_taken_by_an_operator(lease: ControlLease, events: Events) -> None:
    assert lease.holder is None and lease.holder_user is None
    assert lease.take("c1", "ada", "operator") is None
    assert lease.holder == "c1" and lease.holder_user == "ada"
    assert lease.holds("c1") and not lease.holds("c2")
    (event,) = events.seen
    assert (event.stamp_ns, event.kind, event.message, event.user) == (
        100,
        "lease",
        "ada took control",
        "ada",
    )


def test_viewers_never_hold_it(lease: ControlLease, events: Events) -> None:
    assert lease.take("c1", "eve", "viewer") == "viewers cannot take control"
    assert lease.holder is None and events.seen == []
    lease.take("c2", "ada", "operator")
    assert lease.take("c1", "eve", "viewer") == "viewers cannot take control"
    assert lease.holds("c2")


def test_take_over_is_explicit_and_names_the_previous_holder(lease: ControlLease, events: Events) -> None:
    lease.take("c1", "ada", "operator")
    assert lease.take("c2", "bob", "operator") is None
    assert lease.holds("c2") and not lease.holds("c1")
    assert events.messages()[-1] == "bob took over control from ada"


def test_taking_it_again_changes_nothing(lease: ControlLease, events: Events) -> None:
    lease.take("c1", "ada", "operator")
    assert lease.take("c1", "ada", "operator") is None
    assert events.messages() == ["ada took control"]


def test_release_only_by_the_holder(lease: ControlLease, events: Events) -> None:
    lease.take("c1", "ada", "operator")
    lease.release("c2")
    assert lease.holds("c1")
    lease.release("c1")
    assert lease.holder is None and lease.holder_user is None
    assert events.messages() == ["ada took control", "ada released control"]


def test_disconnect_frees_it_only_for_the_holder(lease: ControlLease, events: Events) -> None:
    lease.take("c1", "ada", "operator")
    assert lease.drop_client("c2") is False
    assert lease.drop_client("c1") is True
    assert lease.holder is None
    assert events.messages()[-1] == "ada disconnected: control released"
    assert lease.drop_client("c1") is False  # already free


def test_works_without_a_listener() -> None:
    lease = ControlLease(lambda: 0)
    assert lease.take("c1", "ada", "operator") is None
    assert lease.drop_client("c1")
