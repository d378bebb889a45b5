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


def test_event_queue_is_bounded_and_reports_drops() -> None:
    hub, _ = make_hub()
    hub.max_events = 4
    ch = hub.connect("ada", "viewer")
    for i in range(10):
        hub.publish_event(f"e{i}")
    batch = ch.take_batch()
    assert "6 events dropped" in str(batch[0])
    assert batch[1:] == ["e6", "e7", "e8", "e9"]


def test_too_many_clients_refused() -> None:
    hub, _ = make_hub()
    hub.max_clients = 2
    hub.connect("a", "viewer")
    hub.connect("b", "viewer")
    with pytest.raises(OverflowError):
        hub.connect("c", "viewer")
