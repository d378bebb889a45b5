"""The slam file: exact round trip of submaps and graph, and every kind of damage refused."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapping import slam_file, submap_store
from mapping.errors import MapFileError
from mapping.scanmatch import graph_store
from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.graph_slam import GraphSlam
from mapping.slam_file import SlamState, load_slam, map_crc32, save_slam
from mapping.types import Pose2D
from tests.mapping.scanmatch.world import room_world, scan_points
from tests.mapping.test_compose import drifted_run


@pytest.fixture(scope="module")
def state() -> SlamState:
    live, store, _ = drifted_run()
    slam = GraphSlam(ScanMatchConfig(keyframe_distance_m=0.15))
    world = room_world()
    # A graph with at least as many nodes as the submaps' anchors (36 keyframes).
    for i in range(40):
        pose = Pose2D(1.5 + 0.2 * i, 1.0, 0.0) if i < 30 else Pose2D(7.5, 1.0 + 0.2 * (i - 30), 1.57)
        slam.step(i * 100_000_000, pose, scan_points(world, pose))
    assert len(slam.graph) >= 36
    return SlamState(
        live.version, map_crc32(live), 0, submap_store.snapshot(store), graph_store.snapshot(slam)
    )


def test_save_then_load_gives_the_same_submaps_and_graph(tmp_path: Path, state: SlamState) -> None:
    path = tmp_path / "slam.npz"
    save_slam(path, state)
    assert load_slam(path).equals(state)
    assert [p.name for p in tmp_path.iterdir()] == ["slam.npz"]  # no temporary left
    save_slam(path, SlamState(1, 2, 3, state.submaps, None), compress=False)
    back = load_slam(path)
    assert back.graph is None and back.submaps.equals(state.submaps) and back.generation == 3


def test_the_map_digest_changes_with_any_cell() -> None:
    live, _, _ = drifted_run()
    crc = map_crc32(live)
    other = live.copy()
    other.logodds[5, 5] += 0.5
    assert map_crc32(other) != crc and map_crc32(live.copy()) == crc


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_truncated_or_flipped_files_are_refused_never_crash(
    tmp_path: Path, state: SlamState, data: st.DataObject
) -> None:
    path = tmp_path / "slam.npz"
    if not path.exists():
        save_slam(path, state)
    good = path.read_bytes()
    bad = bytearray(good)
    if data.draw(st.booleans()):
        bad = bad[: data.draw(st.integers(0, len(good) - 1))]
    else:
        for _ in range(data.draw(st.integers(1, 8))):
            bad[data.draw(st.integers(0, len(good) - 1))] ^= data.draw(st.integers(1, 255))
    broken = tmp_path / "broken.npz"
    broken.write_bytes(bytes(bad))
    try:
        back = load_slam(broken)
    except MapFileError:
        return
    # A flip inside padding or a name can leave a readable file: then it holds valid data.
    assert isinstance(back, SlamState)


@pytest.mark.parametrize("payload", [b"", b"garbage", b"PK\x03\x04truncated"])
def test_garbage_is_refused(tmp_path: Path, payload: bytes) -> None:
    (tmp_path / "slam.npz").write_bytes(payload)
    with pytest.raises(MapFileError, match="not a readable npz"):
        load_slam(tmp_path / "slam.npz")


def test_size_limits_are_checked_before_inflating(
    tmp_path: Path, state: SlamState, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "slam.npz"
    save_slam(path, state)
    monkeypatch.setattr(slam_file, "MAX_FILE_BYTES", path.stat().st_size - 1)
    with pytest.raises(MapFileError, match="exceed the limit"):
        load_slam(path)
    monkeypatch.undo()
    # A small file that inflates past the limit (a zip bomb): refused from the zip directory.
    bomb = tmp_path / "bomb.npz"
    buf = io.BytesIO()
    np.savez_compressed(buf, slam_meta=np.array("{}"), x=np.zeros(20_000_000, np.uint8))
    bomb.write_bytes(buf.getvalue())
    assert bomb.stat().st_size < 100_000
    monkeypatch.setattr(slam_file, "MAX_INFLATED_BYTES", 10_000_000)
    with pytest.raises(MapFileError, match="inflated bytes"):
        load_slam(bomb)


def test_foreign_npz_and_inconsistent_parts_are_refused(tmp_path: Path, state: SlamState) -> None:
    path = tmp_path / "x.npz"
    np.savez(path, logodds=np.zeros((2, 2), np.float32))
    with pytest.raises(MapFileError, match="no slam_meta"):
        load_slam(path)
    arrays = slam_file.to_arrays(state)
    arrays["slam_meta"] = np.array('{"format": "amr-console-slam-1", "map_version": 1}')
    np.savez(path, **arrays)  # type: ignore[arg-type]
    with pytest.raises(MapFileError, match="map_crc32"):
        load_slam(path)
    # A submap hanging on a node the graph does not have.
    assert state.graph is not None
    small = graph_store.GraphState(
        **{
            **{n: getattr(state.graph, n) for n in state.graph.__slots__},
            "poses": state.graph.poses[:3],
            "offsets": state.graph.offsets[:4],
            "radius_m": state.graph.radius_m[:3],
            "path_m": state.graph.path_m[:3],
            "points": state.graph.points[: state.graph.offsets[3]],
            "edge_ij": np.zeros((0, 2), np.int64),
            "edge_z": np.zeros((0, 3)),
            "edge_info": np.zeros((0, 3, 3)),
            "edge_robust": np.zeros(0, np.bool_),
            "scan_stamp_ns": np.zeros(0, np.int64),
            "scan_keyframe": np.zeros(0, np.int64),
            "scan_rel": np.zeros((0, 3)),
        }
    )
    save_slam(path, SlamState(1, 2, 0, state.submaps, small))
    with pytest.raises(MapFileError, match="hangs on a node"):
        load_slam(path)
    with zipfile.ZipFile(path) as z:
        assert "graph_poses.npy" in z.namelist()
