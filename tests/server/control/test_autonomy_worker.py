"""The navigator thread: verbs in order, latest-only inputs, results with the generation,
and a failing update that stops the mission instead of the thread."""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import numpy as np

from mapping.planning.costmap import CostmapConfig
from mapping.planning.navigator import Goal, NavCommand, Navigator, NavStatus
from mapping.types import Pose2D
from server.control.autonomy_worker import GridCopy, NavInputs, NavWorker
from server.maps.revision_shapes import CellValue, make_rect
from server.maps.revisions import RevisionStore
from tests.util import MS

Result = tuple[int, NavCommand, NavStatus, float]


class Clock:
    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


def room() -> GridCopy:
    occ = np.zeros((60, 100), dtype=np.int8)
    occ[0, :] = occ[-1, :] = 100
    occ[:, 0] = occ[:, -1] = 100
    return GridCopy(occ, 0.1, 0.0, 0.0, 1)


def started() -> tuple[NavWorker, queue.Queue[Result], Clock]:
    clock = Clock()
    results: queue.Queue[Result] = queue.Queue()
    worker = NavWorker(Navigator(None, clock), CostmapConfig(), lambda *r: results.put(r))
    worker.start()
    assert worker.ready.wait(60_000 * MS), "the warm-up compiles the kernels"
    return worker, results, clock


def planned(results: queue.Queue[Result], timeout_s: float) -> Result:
    """The first result of a step that had a map: a verb submitted just before the feed may be
    applied in a step of its own (the thread wakes on either), which reports no plan yet."""
    while True:
        result = results.get(timeout=timeout_s)
        if result[2].path or result[2].state not in ("active", "idle"):
            return result


def test_verbs_then_update_report_the_generation_and_a_driving_command() -> None:
    worker, results, clock = started()
    try:
        worker.submit(3, lambda nav: nav.go_to(Goal(7.0, 3.0, 0.0)))
        worker.feed(NavInputs(Pose2D(2.0, 3.0, 0.0), room(), None))
        # the first plan may compile the numba planner (cold cache): allow for it
        gen, cmd, status, ms = planned(results, 60_000 * MS)
        assert gen == 3 and status.state == "active" and status.mode == "goal"
        assert cmd.driving and ms >= 0  # the first period has no time to accelerate in
        assert len(status.path) >= 2
        assert worker.costmap is not None and worker.costmap.version == 1
        # no grid in the next feed: the last costmap is kept
        clock.ns += 100_000_000
        worker.feed(NavInputs(Pose2D(2.1, 3.0, 0.0), None, None))
        gen, cmd, status, _ = results.get(timeout=10_000 * MS)
        assert status.state == "active" and cmd.driving and cmd.linear_mps > 0
        worker.submit(4, lambda nav: nav.cancel("test"))
        gen, cmd, status, _ = results.get(timeout=10_000 * MS)
        assert gen == 4 and status.state == "cancelled" and not cmd.driving
    finally:
        worker.close()
    assert not worker._thread.is_alive()


def test_a_pending_grid_copy_survives_a_newer_pose_only_feed() -> None:
    clock = Clock()
    results: queue.Queue[Result] = queue.Queue()
    worker = NavWorker(Navigator(None, clock), CostmapConfig(), lambda *r: results.put(r))
    # not started: feeds pile up in the single slot
    worker.feed(NavInputs(Pose2D(1.0, 1.0, 0.0), room(), None))
    worker.feed(NavInputs(Pose2D(2.0, 3.0, 0.0), None, None))
    pending = worker._inputs
    assert pending is not None and pending.pose == Pose2D(2.0, 3.0, 0.0) and pending.grid is not None


def test_an_exception_in_an_update_cancels_the_mission_and_the_thread_lives_on() -> None:
    worker, results, _ = started()
    boom = threading.Event()
    try:

        def fail(nav: Navigator) -> None:
            nav.go_to(Goal(7.0, 3.0))
            boom.set()
            raise RuntimeError("a bug")

        worker.submit(1, fail)
        worker.feed(NavInputs(Pose2D(2.0, 3.0, 0.0), room(), None))
        gen, cmd, status, _ = results.get(timeout=10_000 * MS)
        assert boom.is_set() and worker.errors == 1
        assert status.state == "cancelled" and "autonomy error" in (status.reason or "") and not cmd.driving
        worker.submit(2, lambda nav: nav.go_to(Goal(7.0, 3.0)))
        worker.feed(NavInputs(Pose2D(2.0, 3.0, 0.0), None, None))
        gen, cmd, status, _ = results.get(timeout=10_000 * MS)
        assert gen == 2 and status.state == "active"
    finally:
        worker.close()


def test_the_plan_routes_around_a_keepout_from_the_revision_store(tmp_path: Path) -> None:
    """A hand-made room, a keep-out band across it drawn as a revision with a gap at the top:
    the worker asks the store for the mask on the grid's geometry and the planned path goes
    through the gap, never through the zone (nor its lethal margin)."""
    store = RevisionStore(tmp_path / "revisions.json")
    store.commit("ann", [make_rect(4.61, 0.0, 5.39, 4.39, CellValue.KEEPOUT)], note="wet floor")
    asked: list[tuple[float, float, float, int, int]] = []

    def keepout(geometry: tuple[float, float, float, int, int]) -> np.ndarray | None:
        asked.append(geometry)
        return store.keepout_cells(geometry)

    clock = Clock()
    results: queue.Queue[Result] = queue.Queue()
    worker = NavWorker(Navigator(None, clock), CostmapConfig(), lambda *r: results.put(r), keepout)
    worker.start()
    try:
        assert worker.ready.wait(60_000 * MS)
        worker.submit(1, lambda nav: nav.go_to(Goal(8.0, 2.0, None)))
        worker.feed(NavInputs(Pose2D(2.0, 2.0, 0.0), room(), None))
        _, _, status, _ = planned(results, 60_000 * MS)
        assert status.state == "active", status.reason
        assert asked == [(0.0, 0.0, 0.1, 100, 60)]
        path = np.array(status.path)
        crossing = path[(path[:, 0] > 4.3) & (path[:, 0] < 5.7)]
        assert len(crossing) > 0 and (crossing[:, 1] > 4.4 + 0.3).all()  # above the zone and its margin
        cm = worker.costmap
        assert cm is not None and (cm.layer == 6).sum() == 8 * 44  # KEEPOUT cells: 0.8 m x 4.4 m
        assert worker.explored_m2 is not None and worker.explored_m2 > 40.0
    finally:
        worker.close()
