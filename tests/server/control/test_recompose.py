"""Re-composition after a loop closure runs off the loop and streams as ordinary deltas."""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import numpy as np

from mapping.config import RobotConfig
from mapping.frames import LaserMount
from mapping.grid import GridConfig
from mapping.mapper import Mapper
from mapping.submaps import SubmapConfig
from server.control.recompose import Recomposer
from server.maps.revision_layer import NO_EDIT
from server.maps.revision_shapes import CellValue, make_rect
from server.maps.revisions import RevisionStore
from server.stream.mapstream import MapStream
from tests.mapping.submap_world import cast, drift, loop
from tests.mapping.test_submap_anchor import ScriptedSource
from tests.util import MS

PER = 6


def drifted_mapper() -> tuple[Mapper, ScriptedSource]:
    cfg = RobotConfig(
        laser_mount=LaserMount(0.0, 0.0, 0.0),
        grid=GridConfig(width_cells=256, height_cells=192, resolution_m=0.05, p_hit=0.9),
        pose_source="scanmatch",
    )
    src = ScriptedSource()
    mapper = Mapper(cfg, pose_source=src, submaps=SubmapConfig(keyframes_per_submap=PER))  # type: ignore[arg-type]
    for k, true_pose in enumerate(loop()):
        est = drift(k // PER).compose(true_pose)
        src.slam.graph.add_node(est)
        src.next_pose = est
        mapper.on_scan(cast(true_pose, k))
    return mapper, src


def close_loop(mapper: Mapper, src: ScriptedSource) -> None:
    truth = loop()
    src.slam.graph.set_poses(np.array([[p.x_m, p.y_m, p.theta_rad] for p in truth]))
    src.slam.loops_closed += 1
    src.next_pose = truth[-1]
    mapper.on_scan(cast(truth[-1], 1000))


async def test_a_closure_is_composed_on_a_worker_and_streamed_with_a_new_version(tmp_path: Path) -> None:
    mapper, src = drifted_mapper()
    revisions = RevisionStore(tmp_path / "revisions.json")
    stream = MapStream(lambda: mapper.grid, overlay=revisions)
    # An operator's edit before the closure: a block marked occupied, in world coordinates.
    revisions.commit("op", [make_rect(-3.0, -1.0, -2.0, 0.5, CellValue.OCCUPIED)])
    geometry = stream.geometry()
    layer_before = revisions.layer_cells(geometry)
    assert layer_before is not None and (layer_before != NO_EDIT).sum() > 100
    occ_before = stream.occupancy(wait=True)
    edited = layer_before != NO_EDIT

    streamed: list[set[tuple[int, int]]] = []
    done = asyncio.Event()
    threads: list[str] = []

    def on_tiles(tiles: set[tuple[int, int]]) -> None:
        threads.append(threading.current_thread().name)
        streamed.append(tiles)
        stream.changed(tiles)
        done.set()

    rec = Recomposer(mapper, on_tiles)
    version = stream.version
    close_loop(mapper, src)
    assert mapper.recompose_due
    assert rec.poke() and rec.running
    assert not rec.poke()  # one at a time
    # The loop goes on mapping while the worker composes: this scan must survive the swap.
    extra = cast(loop()[3], 1001)
    src.next_pose = loop()[3]
    mapper.on_scan(extra)
    await asyncio.wait_for(done.wait(), 2000 * MS)
    assert threads == [threading.current_thread().name]  # swapped in on the loop
    assert rec.compositions == 1 and rec.last_run_s > 0
    tiles = streamed[0]
    assert stream.version == version + 1
    # Resume from before the closure: exactly the changed tiles.
    assert stream.tiles_since(version) == tiles
    occ_after = stream.occupancy(wait=True)
    changed = (occ_after != occ_before).any()
    assert changed
    # The revisions are unchanged in world coordinates: same layer, same cells on top.
    layer_after = revisions.layer_cells(stream.geometry())
    assert layer_after is not None and np.array_equal(layer_after, layer_before)
    assert np.array_equal(occ_after[edited], occ_before[edited])
    assert (occ_after[edited] == 100).all()
    rec.close()


async def test_a_composition_for_a_replaced_map_is_discarded() -> None:
    mapper, src = drifted_mapper()
    got: list[set[tuple[int, int]]] = []
    rec = Recomposer(mapper, got.append)
    close_loop(mapper, src)
    assert rec.poke()
    fresh = type(mapper.grid)(mapper.grid.config)
    mapper.replace_grid(fresh)  # an upload while composing
    await asyncio.wait_for(rec.wait_idle(), 2000 * MS)
    assert got == [] and rec.discarded == 1
    assert mapper.grid is fresh and not fresh.known_mask().any()
    rec.close()


class GridSink:
    """Records the grids handed to the Foxglove bridge and to the recorder (the MCAP
    ``/map``); neither runs in this test."""

    def __init__(self) -> None:
        self.grids: list[tuple[int, bool, bytes]] = []

    def publish_grid(self, stamp_ns: int, grid: object, *, force: bool = False) -> bool:
        self.grids.append((stamp_ns, force, grid.occupancy().tobytes()))  # type: ignore[attr-defined]
        return True

    record_grid = publish_grid


async def test_the_runtime_streams_a_recomposition_and_republishes_the_corrected_map() -> None:
    from server.control.runtime import RobotRuntime
    from server.control.safety import SafetyConfig
    from server.settings import InfraredSettings
    from server.stream.hub import Hub

    mapper, src = drifted_mapper()
    hub = Hub(MapStream(lambda: mapper.grid))
    rt = RobotRuntime(mapper, hub, SafetyConfig(), InfraredSettings())
    sink, recording = GridSink(), GridSink()
    rt.foxglove = sink  # type: ignore[assignment]
    rt.recorder = recording  # type: ignore[assignment]
    version = hub.stream.version
    before = mapper.grid.occupancy().tobytes()
    close_loop(mapper, src)
    assert rt.recomposer.poke()
    await asyncio.wait_for(rt.recomposer.wait_idle(), 2000 * MS)
    assert hub.stream.version == version + 1 and hub.stream.tiles_since(version)
    assert len(sink.grids) == 1 and sink.grids[0][1] is True
    assert sink.grids[0][2] == mapper.grid.occupancy().tobytes() != before
    assert recording.grids == sink.grids  # the MCAP /map gets the same corrected map at once
    rt.recorder = None
    rt.recomposer.close()
    rt.pose_worker.close()


async def test_the_autosave_after_a_recomposition_holds_the_corrected_map(tmp_path: Path) -> None:
    """What a restart resumes: the autosave writes the swapped-in (corrected) grid, and a
    mapper started on it keeps it, bit for bit, as its fixed base layer."""
    from server.maps.persistence import Autosaver, load_map

    mapper, src = drifted_mapper()
    stream = MapStream(lambda: mapper.grid)
    saver = Autosaver(tmp_path / "map.npz", lambda: mapper.grid, lambda: stream.version, 10.0)
    assert await saver.save_now()
    drifted = mapper.grid.logodds.copy()
    rec = Recomposer(mapper, lambda tiles: stream.changed(tiles))
    close_loop(mapper, src)
    assert rec.poke()
    await asyncio.wait_for(rec.wait_idle(), 2000 * MS)
    assert await saver.save_now()  # the map version rose: saved again
    loaded = load_map(tmp_path / "map.npz", mapper.grid.config)
    assert loaded is not None
    assert np.array_equal(loaded.logodds, mapper.grid.logodds) and not np.array_equal(loaded.logodds, drifted)
    restarted = Mapper(mapper.config, loaded, pose_source=ScriptedSource(), submaps=SubmapConfig())  # type: ignore[arg-type]
    restarted.pose_source.slam.graph.add_node(loop()[0])  # type: ignore[attr-defined]
    restarted.pose_source.next_pose = loop()[0]  # type: ignore[attr-defined]
    before_scan = loaded.logodds.copy()
    restarted.on_scan(cast(loop()[0], 5000))
    base = restarted.submaps.submaps[(-1, -1)]
    # The base is the map as loaded; the new scan went into the live grid and a submap.
    assert base.logodds is not None and np.array_equal(base.logodds, before_scan)
    assert not np.array_equal(restarted.grid.logodds, before_scan)
    rec.close()
