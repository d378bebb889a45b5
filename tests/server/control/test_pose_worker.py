"""The pose worker keeps slow pose estimates (scan matching) off the event loop, in order."""

from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest

from mapping.config import robot_config_from_dict
from mapping.frames import LaserMount
from mapping.grid import OccupancyGrid
from mapping.mapper import Mapper, MapUpdate
from mapping.pose import Covariance, make_pose_source
from mapping.types import Beams, CompassSample, EncoderSample, OdometryPoseSample, Pose2D
from server.control.pose_worker import PoseWorker
from tests.util import MS


class GatedSource:
    """The real odometry source, with each scan estimate held until the test releases it."""

    def __init__(self, inner: object) -> None:
        self.inner = inner
        self.gate = threading.Event()
        self.threads: set[str] = set()
        self.inputs: list[str] = []

    @property
    def pose(self) -> Pose2D:
        return self.inner.pose  # type: ignore[attr-defined,no-any-return]

    def set_pose(self, pose: Pose2D) -> None:
        self.inner.set_pose(pose)  # type: ignore[attr-defined]

    def on_encoders(self, sample: EncoderSample) -> None:
        self.inputs.append(f"enc{sample.stamp_ns}")
        self.inner.on_encoders(sample)  # type: ignore[attr-defined]

    def on_odometry_pose(self, sample: OdometryPoseSample) -> None:
        self.inner.on_odometry_pose(sample)  # type: ignore[attr-defined]

    def on_compass(self, sample: CompassSample) -> None:
        self.inputs.append(f"cmp{sample.stamp_ns}")
        self.inner.on_compass(sample)  # type: ignore[attr-defined]

    def on_scan(
        self, beams: Beams, grid: OccupancyGrid, mount: LaserMount
    ) -> tuple[Pose2D, Covariance | None]:
        self.threads.add(threading.current_thread().name)
        self.inputs.append(f"scan{beams.stamp_ns}")
        assert self.gate.wait(timeout=5.0)
        return self.inner.on_scan(beams, grid, mount)  # type: ignore[attr-defined,no-any-return]


def beams(stamp_ns: int) -> Beams:
    angles = np.linspace(-1.0, 1.0, 50)
    return Beams(stamp_ns, angles, np.full(50, 3.0), np.ones(50, dtype=bool))


def make() -> tuple[Mapper, GatedSource]:
    config = robot_config_from_dict({"pose_source": "odometry"})
    source = GatedSource(make_pose_source(config))
    return Mapper(config, pose_source=source), source  # type: ignore[arg-type]


def test_inline_mode_integrates_before_returning() -> None:
    mapper, source = make()
    source.gate.set()
    worker = PoseWorker(mapper, threaded=False)
    done: list[MapUpdate] = []
    assert worker.scan(beams(1), done.append)
    assert len(done) == 1 and done[0].change.tiles
    assert source.threads == {threading.current_thread().name}


async def test_threaded_mode_keeps_the_loop_free_and_the_order() -> None:
    mapper, source = make()
    worker = PoseWorker(mapper, threaded=True, max_pending_scans=2)
    loop_thread = threading.current_thread().name
    done: list[tuple[int, str]] = []

    def record(update: MapUpdate) -> None:
        done.append((update.stamp_ns, threading.current_thread().name))

    worker.encoders(EncoderSample(10, 0, 0))
    assert worker.scan(beams(20), record)
    worker.compass(CompassSample(30, 0.0, 0.0, 0.0))
    assert worker.scan(beams(40), record)
    # Two estimates are pending: a third scan is dropped, never queued without bound.
    assert not worker.scan(beams(50), record)
    assert worker.dropped_scans == 1
    # The loop keeps running while the estimate is held on the worker thread.
    ticks = 0
    for _ in range(20):
        await asyncio.sleep(MS)
        ticks += 1
    assert ticks == 20 and done == []
    version_before = mapper.grid.version
    source.gate.set()
    for _ in range(2000):
        if len(done) == 2:
            break
        await asyncio.sleep(MS)
    assert [stamp for stamp, _ in done] == [20, 40]
    # Integration (the only grid writer) ran on the loop thread; estimates on the worker.
    assert {thread for _, thread in done} == {loop_thread}
    assert loop_thread not in source.threads
    assert source.inputs == ["enc10", "scan20", "cmp30", "scan40"]
    assert mapper.grid.version > version_before
    worker.close()


@pytest.mark.parametrize("threaded", [False, True])
async def test_inputs_after_close_are_dropped_not_errors(threaded: bool) -> None:
    """At shutdown the drivers may still deliver a reading after the worker closed."""
    mapper, source = make()
    source.gate.set()
    worker = PoseWorker(mapper, threaded=threaded)
    worker.close()
    done: list[MapUpdate] = []
    worker.encoders(EncoderSample(1, 10, 10))
    worker.compass(CompassSample(2, 0.1, 0.0, 0.0))
    assert worker.scan(beams(3), done.append) is False
    assert source.inputs == [] and done == [] and worker.errors == 0


async def test_run_waits_for_the_queued_inputs_then_runs_on_the_pose_thread() -> None:
    mapper, source = make()
    worker = PoseWorker(mapper, threaded=True)
    worker.scan(beams(1), lambda u: None)  # held at the gate
    seen: list[tuple[str, list[str]]] = []
    job = asyncio.ensure_future(
        worker.run(lambda: seen.append((threading.current_thread().name, [*source.inputs])))
    )
    await asyncio.sleep(0)
    assert not job.done()  # ordered after the held estimate (the gate holds it)
    source.gate.set()
    await asyncio.wait_for(job, 5000 * MS)
    name, inputs = seen[0]
    assert name.startswith("pose") and inputs and inputs[-1].startswith("scan")
    worker.close()
    # After close (the final save at shutdown): the thread is joined, then it runs here.
    assert await worker.run(lambda: threading.current_thread().name) == threading.current_thread().name
    inline = PoseWorker(make()[0], threaded=False)
    assert await inline.run(lambda: 7) == 7
