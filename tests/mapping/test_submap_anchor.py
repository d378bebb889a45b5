"""Anchoring scans on pose-graph nodes, and the mapper re-composing after a closure."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapping.config import RobotConfig
from mapping.frames import LaserMount
from mapping.grid import GridConfig
from mapping.mapper import Mapper
from mapping.scanmatch.posegraph import PoseGraph
from mapping.submap_anchor import Anchoring
from mapping.submaps import SubmapConfig
from mapping.types import Beams, Pose2D
from tests.mapping.submap_world import cast, drift, loop, wall_distance

RES = 0.05
PER_SUBMAP = 6


@dataclass
class FakeSlam:
    graph: PoseGraph = field(default_factory=PoseGraph)
    loops_closed: int = 0


class ScriptedSource:
    """A pose source with a pose graph whose poses and closures the test dictates."""

    def __init__(self) -> None:
        self.slam = FakeSlam()
        self.next_pose = Pose2D(0.0, 0.0, 0.0)
        self.pose = self.next_pose

    def on_scan(self, beams: Beams, grid: object, mount: object) -> tuple[Pose2D, None]:
        self.pose = self.next_pose
        return self.pose, None

    def set_pose(self, pose: Pose2D) -> None:
        self.slam = FakeSlam()
        self.next_pose = pose


def test_anchor_moves_to_the_newest_node_every_n_keyframes_and_reports_optimisations() -> None:
    src = ScriptedSource()
    anchoring = Anchoring(SubmapConfig(keyframes_per_submap=3))
    assert anchoring.observe(object()) is None  # no graph: no submaps
    assert anchoring.observe(src) is None  # an empty graph
    nodes = []
    for k in range(7):
        src.slam.graph.add_node(Pose2D(float(k), 0.0, 0.0))
        a = anchoring.observe(src)
        assert a is not None
        nodes.append(a.node)
        assert a.pose == src.slam.graph.pose(a.node)
        assert a.node_poses is None  # no optimisation yet
    assert nodes == [0, 0, 0, 3, 3, 3, 6]
    src.slam.loops_closed = 1
    a = anchoring.observe(src)
    assert a is not None and a.node_poses is not None and a.node_poses.shape == (7, 3)
    src.set_pose(Pose2D(1.0, 1.0, 0.0))  # a new graph: a new generation
    src.slam.graph.add_node(Pose2D(1.0, 1.0, 0.0))
    b = anchoring.observe(src)
    assert b is not None and (b.generation, b.node) == (a.generation + 1, 0)


def test_the_mapper_recomposes_its_grid_after_a_loop_closure() -> None:
    per = 6
    cfg = RobotConfig(
        laser_mount=LaserMount(0.0, 0.0, 0.0),
        grid=GridConfig(width_cells=256, height_cells=192, resolution_m=RES, p_hit=0.9),
        pose_source="odometry",
    )
    src = ScriptedSource()
    mapper = Mapper(cfg, pose_source=src, submaps=SubmapConfig(keyframes_per_submap=per))  # type: ignore[arg-type]
    truth = loop()
    for k, true_pose in enumerate(truth):
        est = drift(k // per).compose(true_pose)
        src.slam.graph.add_node(est)
        src.next_pose = est
        mapper.on_scan(cast(true_pose, k))
    assert len(mapper.submaps.submaps) == -(-len(truth) // per)
    assert not mapper.recompose_due

    def worst_wall_error() -> float:
        g = mapper.grid
        rows, cols = np.nonzero(g.occupancy() > 50)
        return float(
            wall_distance(g.origin_x_m + (cols + 0.5) * RES, g.origin_y_m + (rows + 0.5) * RES).max()
        )

    assert worst_wall_error() > 5 * RES
    # The closure: the graph's nodes go to the truth; the next scan brings the news.
    src.slam.graph.set_poses(np.array([[p.x_m, p.y_m, p.theta_rad] for p in truth]))
    src.slam.loops_closed += 1
    src.next_pose = truth[-1]
    version = mapper.grid.version
    mapper.on_scan(cast(truth[-1], 999))
    assert mapper.recompose_due
    tiles = mapper.recompose()
    assert tiles and mapper.grid.version > version and not mapper.recompose_due
    assert worst_wall_error() <= 1.5 * RES


def test_a_loaded_map_is_a_fixed_base_layer_under_the_submaps() -> None:
    """Mapping continues on a given map: the map stays where it is when the submaps move,
    and re-composed cells sum its evidence with theirs."""
    cfg = RobotConfig(
        laser_mount=LaserMount(0.0, 0.0, 0.0),
        grid=GridConfig(width_cells=256, height_cells=192, resolution_m=RES, p_hit=0.9),
        pose_source="odometry",
    )
    from mapping.grid import OccupancyGrid

    loaded = OccupancyGrid(cfg.grid)
    # A wall the loaded map knows of, outside the room (the robot never sees it).
    occ = np.full((192, 256), -1, dtype=np.int8)
    occ[2:4, 10:60] = 100
    occ[4:12, 10:60] = 0
    loaded = OccupancyGrid.from_occupancy(occ, RES, loaded.origin_x_m, loaded.origin_y_m, cfg.grid)
    base_cells = loaded.logodds[0:14, 8:62].copy()
    src = ScriptedSource()
    mapper = Mapper(cfg, loaded, pose_source=src, submaps=SubmapConfig(keyframes_per_submap=PER_SUBMAP))  # type: ignore[arg-type]
    truth = loop()
    for k, true_pose in enumerate(truth):
        est = drift(k // PER_SUBMAP).compose(true_pose)
        src.slam.graph.add_node(est)
        src.next_pose = est
        mapper.on_scan(cast(true_pose, k))
    assert (-1, -1) in mapper.submaps.submaps
    src.slam.graph.set_poses(np.array([[p.x_m, p.y_m, p.theta_rad] for p in truth]))
    src.slam.loops_closed += 1
    src.next_pose = truth[-1]
    mapper.on_scan(cast(truth[-1], 999))
    assert mapper.recompose(force=True)
    # The loaded wall is where it was, bit for bit, and the new walls are corrected.
    assert np.array_equal(mapper.grid.logodds[0:14, 8:62], base_cells)
    g = mapper.grid
    rows, cols = np.nonzero(g.occupancy()[30:, :] > 50)
    d = wall_distance(g.origin_x_m + (cols + 0.5) * RES, g.origin_y_m + (rows + 30 + 0.5) * RES)
    assert d.max() <= 1.5 * RES
    # An upload replaces everything: the new map is the base of a fresh set of submaps.
    mapper.replace_grid(OccupancyGrid(cfg.grid))
    assert mapper.submaps.submaps == {}
