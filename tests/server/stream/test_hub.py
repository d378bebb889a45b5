"""``server/stream/hub.py``: per-client latest-value buffers, events queued in full, the client cap."""

from __future__ import annotations

import pytest

from mapping.grid import GridConfig, OccupancyGrid
from server.stream.hub import Hub
from server.stream.mapstream import MapStream


def make_hub() -> tuple[Hub, OccupancyGrid]:
    grid = OccupancyGrid(GridConfig(width_cells=130, height_cells=70, resolution_m=0.1))
    return Hub(MapStream(lambda: grid)), grid


def test_state_topics_keep_only_the_latest_events_queue_in_full() -> None:
    hub, _ = make_hub()
    ch = hub.connect("ada", "viewer")
    for i in range(50):
        hub.publish("Pose", f"pose {i}")
    for i in range(3):
        hub.publish_event(f"event {i}")
    batch = ch.take_batch()
    assert batch == ["event 0", "event 1", "event 2", "pose 49"]  # map held until released
    assert not ch.pending()


def test_has_unsent_tells_whether_a_state_value_still_waits() -> None:
    hub, _ = make_hub()
    ch = hub.connect("ada", "viewer")
    assert not ch.has_unsent("VideoFrame")
    ch.put("VideoFrame", b"frame 1")
    assert ch.has_unsent("VideoFrame") and not ch.has_unsent("Pose")
    assert ch.take_batch() == [b"frame 1"]
    assert not ch.has_unsent("VideoFrame")


def test_event_queue_is_bounded_and_reports_drops() -> None:
    hub, _ = make_hub()
    hub.max_events = 4
    ch = hub.connect("ada", "viewer")
    for i in range(10):
        hub.publish_event(f"e{i}")
    batch = ch.take_batch()
    assert "6 events dropped" in str(batch[0])
    assert batch[1:] == ["e6", "e7", "e8", "e9"]


def test_too_many_clients_refused_with_slots_kept_for_operators() -> None:
    hub, _ = make_hub()
    hub.max_clients, hub.operator_slots = 4, 2
    hub.connect("a", "viewer")
    hub.connect("b", "viewer")
    with pytest.raises(OverflowError, match="viewers"):
        hub.connect("c", "viewer")
    hub.connect("o", "operator")
    hub.connect("p", "operator")
    with pytest.raises(OverflowError, match="operators"):
        hub.connect("q", "operator")


def test_connection_caps_per_user_and_address() -> None:
    hub, _ = make_hub()
    hub.max_per_user, hub.max_per_address = 2, 3
    hub.connect("a", "viewer", "s1", "10.0.0.1")
    hub.connect("a", "viewer", "s1", "10.0.0.2")
    with pytest.raises(OverflowError, match="for a"):
        hub.connect("a", "viewer", "s1", "10.0.0.3")
    hub.connect("b", "viewer", "s2", "10.0.0.1")
    hub.connect("c", "viewer", "s3", "10.0.0.1")
    with pytest.raises(OverflowError, match=r"from 10\.0\.0\.1"):
        hub.connect("d", "viewer", "s4", "10.0.0.1")
    closed = [ch for ch in hub.clients.values() if ch.session_id == "s1"]
    assert hub.close_session("s1", "logged out") == 2
    assert all(ch.closed and ch.close_code == 1008 and ch.close_reason == "logged out" for ch in closed)


def test_a_frame_written_reports_where_it_ended_in_the_socket_stream() -> None:
    hub, _ = make_hub()
    ch = hub.connect("ada", "viewer")
    ch.take_batch()  # the latest values a new client starts with
    ends: list[tuple[str, int]] = []
    ch.put("Pose", "p" * 10)
    ch.put("VideoFrame", b"old", lambda n: ends.append(("old", n)))
    ch.put("VideoFrame", b"v" * 100, lambda n: ends.append(("new", n)))  # replaces the unsent one
    for frame in ch.take_batch():
        ch.note_sent(frame)
    assert ends == [("new", 110)]  # the replaced frame never went out: no call for it
    assert ch.bytes_sent == 110 and ch.frames_sent == 2
    ch.note_sent(b"v" * 100)  # an equal but different object: not the tracked frame
    assert ends == [("new", 110)] and ch.bytes_sent == 210
