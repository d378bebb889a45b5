"""Which submap a scan goes into, decided next to the pose estimate.

:class:`Anchoring` looks at the pose source right after it estimated a scan's pose (on the
same thread, so the graph it reads is the one that pose was computed on). A pose source
with a pose graph (``scanmatch``: ``source.slam.graph``) anchors submaps on its nodes; a
source without one (``odometry``, ``fused``) gives no anchor, and the mapper then keeps its
single grid exactly as before.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from mapping.submaps import Anchor, SubmapConfig
from mapping.types import Pose2D


class _Graph(Protocol):
    def __len__(self) -> int: ...

    def pose(self, i: int) -> Pose2D: ...

    def poses_array(self) -> npt.NDArray[np.float64]: ...


class Anchoring:
    """Tracks the pose source's graph: generation, active anchor node, optimisations."""

    def __init__(self, config: SubmapConfig) -> None:
        self.config = config
        self._slam: object | None = None
        self.generation = -1
        self._anchor: int | None = None
        self._loops = -1

    @property
    def slam(self) -> object | None:
        """The graph owner (``source.slam``) the current generation's submaps hang on."""
        return self._slam

    def adopt(self, slam: object, generation: int) -> None:
        """Continue a restored graph: its submaps carry ``generation``; the next scan
        starts a new submap on its newest node."""
        self._slam = slam
        self.generation = generation
        self._anchor = None
        self._loops = int(getattr(slam, "loops_closed", 0))

    def reset(self) -> None:
        """The map was replaced: whatever graph comes next is a new generation."""
        self._slam = None
        self._anchor = None

    def observe(self, source: object) -> Anchor | None:
        """The anchor for the scan the source just estimated, or None (no pose graph)."""
        slam = getattr(source, "slam", None)
        graph: _Graph | None = getattr(slam, "graph", None)
        if slam is None or graph is None:
            return None
        if slam is not self._slam:  # a new graph (set_pose): older submaps stay where they are
            self._slam = slam
            self.generation += 1
            self._anchor = None
            self._loops = int(getattr(slam, "loops_closed", 0))
        n = len(graph)
        if n == 0:
            return None
        if self._anchor is None or n - 1 - self._anchor >= self.config.keyframes_per_submap:
            self._anchor = n - 1
        loops = int(getattr(slam, "loops_closed", 0))
        poses = None
        if loops != self._loops:  # the graph is optimised only when it closes a loop
            self._loops = loops
            poses = np.array(graph.poses_array(), dtype=np.float64, copy=True)
        return Anchor(self.generation, self._anchor, graph.pose(self._anchor), poses)
