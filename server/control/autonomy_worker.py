"""The navigator's own thread: planning (tens of ms on a large map) never runs on the loop.

The loop hands in operator verbs (``submit``: a function applied to the navigator, tagged
with the service's mission generation) and the latest inputs (``feed``: pose, a copy of the
grid's occupancy when it changed, the latest scan in world coordinates). The thread wakes
on each feed, applies the verbs in order, builds the costmap when a new grid copy came,
runs one ``Navigator.update`` and reports ``(generation, command, status)`` through
``on_result``, which the service marshals back onto the loop. Inputs are latest-only: if
an update is slow, older inputs are skipped, never queued.

The operator keep-out zones come from ``keepout`` (``RevisionStore.keepout_cells``), asked
here on the thread for each new grid copy's geometry (it may paint the keep-out layer, which
must not happen on the loop); the costmap makes them impassable. Each costmap's known-free
area is kept in ``explored_m2`` (exploration progress, ``server.control.explore_progress``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapping.grid import OccupancyGrid
from mapping.planning.costmap import Costmap, CostmapConfig, build_costmap
from mapping.planning.navigator import Goal, NavCommand, Navigator, NavStatus
from mapping.types import Pose2D

log = logging.getLogger("amr.autonomy")

_STOP = NavCommand(0.0, 0.0, False)


@dataclass(frozen=True)
class GridCopy:
    """The grid as the planner needs it, copied on the loop (the mapper mutates the grid there)."""

    occupancy: npt.NDArray[np.int8]
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    version: int


class GridFeed:
    """Copies of the live grid for the thread: one when the grid changed, at most every
    ``period_s`` (copying a large grid on the loop is not free)."""

    def __init__(self, period_s: float) -> None:
        self._period_ns = int(period_s * 1e9)
        self._version = -1
        self._next_ns = 0

    def refresh(self) -> None:
        """The next ``copy`` copies whatever the version (a new mission starts fresh)."""
        self._next_ns = 0

    def copy(self, grid: OccupancyGrid, now_ns: int) -> GridCopy | None:
        if grid.version == self._version and self._next_ns:
            return None
        if now_ns < self._next_ns:
            return None
        self._next_ns = now_ns + self._period_ns
        self._version = grid.version
        return GridCopy(grid.occupancy(), grid.resolution_m, grid.origin_x_m, grid.origin_y_m, grid.version)


@dataclass(frozen=True)
class NavInputs:
    pose: Pose2D
    grid: GridCopy | None
    scan_xy: npt.NDArray[np.float64] | None


#: (origin_x_m, origin_y_m, resolution_m, width, height) -> keep-out mask (True = keep out) or None.
KeepoutSource = Callable[[tuple[float, float, float, int, int]], npt.NDArray[np.bool_] | None]
#: (generation, command, status, milliseconds spent in the update) -> None; called on the thread.
ResultCallback = Callable[[int, NavCommand, NavStatus, float], None]
NavOp = Callable[[Navigator], object]


class NavWorker:
    """Runs one ``Navigator`` on a dedicated thread (see the module docstring)."""

    def __init__(
        self,
        navigator: Navigator,
        costmap_config: CostmapConfig,
        on_result: ResultCallback,
        keepout: KeepoutSource | None = None,
    ) -> None:
        self._nav = navigator
        self._keepout = keepout
        #: known-free area (m²) of the last costmap built, None before the first
        self.explored_m2: float | None = None
        self._cm_cfg = costmap_config
        self._on_result = on_result
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._ops: list[tuple[int, NavOp]] = []
        self._inputs: NavInputs | None = None
        self._closed = False
        self._gen = 0
        self._costmap: Costmap | None = None
        self._scan_xy: npt.NDArray[np.float64] | None = None
        self._thread = threading.Thread(target=self._run, name="autonomy-nav", daemon=True)
        self.updates = 0
        self.errors = 0
        #: set once the kernels are compiled (the thread serves requests from then on)
        self.ready = threading.Event()

    def start(self) -> None:
        self._thread.start()

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the thread (blocks up to ``timeout_s`` for the update in progress)."""
        with self._lock:
            self._closed = True
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def submit(self, generation: int, op: NavOp) -> None:
        """Apply ``op`` to the navigator before its next update."""
        with self._lock:
            self._ops.append((generation, op))
        self._wake.set()

    def feed(self, inputs: NavInputs) -> None:
        """The latest pose (and grid copy, scan); a pending grid copy is kept if this has none."""
        with self._lock:
            pending = self._inputs
            if inputs.grid is None and pending is not None and pending.grid is not None:
                inputs = NavInputs(inputs.pose, pending.grid, inputs.scan_xy)
            self._inputs = inputs
        self._wake.set()

    @property
    def costmap(self) -> Costmap | None:
        """The last costmap built (read-only use; replaced, never mutated)."""
        return self._costmap

    def _warm_up(self) -> None:
        """Compile the numba kernels (seconds, once) before the first mission needs them,
        on a small open map with a throw-away navigator."""
        occupancy = np.zeros((60, 60), dtype=np.int8)
        occupancy[:, :5] = -1  # some unknown space: the frontier search runs too
        cm = build_costmap(occupancy, 0.1, -3.0, -3.0, self._cm_cfg, version=1)
        nav = Navigator(self._nav.config, lambda: 0)
        nav.go_to(Goal(1.0, 0.5, 0.0))
        nav.update(Pose2D(0.0, 0.0, 0.0), cm, np.zeros((0, 2)))
        nav.explore()
        nav.update(Pose2D(0.0, 0.0, 0.0), cm, np.zeros((0, 2)))

    def _run(self) -> None:
        try:
            self._warm_up()
        except Exception:
            log.exception("autonomy warm-up failed (the first plan compiles instead)")
        self.ready.set()
        while True:
            self._wake.wait()
            with self._lock:
                self._wake.clear()
                if self._closed:
                    return
                ops, self._ops = self._ops, []
                inputs, self._inputs = self._inputs, None
            try:
                self._step(ops, inputs)
            except Exception:  # a bug must not kill the thread; the mission stops (zero sent)
                self.errors += 1
                log.exception("autonomy update failed")
                try:
                    self._nav.cancel("autonomy error (see the server log)")
                    self._on_result(self._gen, _STOP, self._nav.status, 0.0)
                except Exception:
                    log.exception("autonomy error report failed")

    def _step(self, ops: list[tuple[int, NavOp]], inputs: NavInputs | None) -> None:
        t0 = time.perf_counter()
        for gen, op in ops:
            self._gen = max(self._gen, gen)
            op(self._nav)
        cmd = _STOP
        if inputs is not None:
            if inputs.grid is not None:
                g = inputs.grid
                h, w = g.occupancy.shape
                geometry = (g.origin_x_m, g.origin_y_m, g.resolution_m, w, h)
                keepout = self._keepout(geometry) if self._keepout is not None else None
                self._costmap = build_costmap(
                    g.occupancy,
                    g.resolution_m,
                    g.origin_x_m,
                    g.origin_y_m,
                    self._cm_cfg,
                    keepout=keepout,
                    scan_xy=inputs.scan_xy,
                    version=g.version,
                )
                self.explored_m2 = float(np.count_nonzero(self._costmap.free)) * g.resolution_m**2
            if inputs.scan_xy is not None:
                self._scan_xy = inputs.scan_xy
            if self._costmap is not None:
                cmd = self._nav.update(inputs.pose, self._costmap, self._scan_xy)
                self.updates += 1
        self._on_result(self._gen, cmd, self._nav.status, (time.perf_counter() - t0) * 1e3)
