"""Localize before mapping into a known map (issue 13 item 6).

After a restart that continues the saved map, or after a map upload, the pose source starts
at its own origin, not where the robot stands on that map: integrating scans then would
write them into the wrong place. So the runtime starts *not localized*: scans are streamed
to the console but not integrated, until

* the lease holder sets the pose (``SetPose``, the console's "Set pose" tool), or
* a branch-and-bound search of the scan over the map (``mapping.scanmatch.global_search``)
  finds a pose that scores well and is *unique*: the best candidate in another basin
  (farther than ``basin_xy_m`` / ``basin_theta_rad``) scores at most
  ``max_runner_up_fraction`` of the winner. The first guess (the pose saved with the
  autosave) is tried first, in a small window around it; the whole map is searched when
  that fails.

A search runs on its own worker thread (it can take a second on a big map), at most one at a
time and at most every ``retry_s``; its result is applied on the loop. The robot may drive
meanwhile: the found pose is of the scan's instant, so the pose-source motion since then is
added to it. The pose source is re-anchored with its public ``set_pose`` through the pose
worker (so it is ordered with the encoder and compass inputs). The state is broadcast as a
``Localization`` message.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivers.laser.messages import LaserScanMsg
from mapping.frames import LaserMount, beams_to_laser_points, laser_to_robot
from mapping.grid import OccupancyGrid
from mapping.preprocess import PreprocessConfig, preprocess_urg
from mapping.scanmatch.global_search import BranchAndBoundGrid, GlobalMatch
from mapping.types import Beams, FloatArray, Pose2D
from server.control.pose_worker import PoseWorker
from server.stream import protocol as p
from server.stream.hub import Hub

log = logging.getLogger("amr.localization")


@dataclass(frozen=True, slots=True)
class LocalizationConfig:
    """Acceptance rules of the global search.

    ``min_score``: mean cell score (0..1) of the scan's hits at the found pose;
    ``max_runner_up_fraction``: the best pose in another basin must score below this
    fraction of the winner (so ``1 - fraction`` is the uniqueness required);
    ``guess_window_m`` / ``guess_window_rad``: the window searched around the first guess;
    (the runner-up is only looked for down to that fraction: a uniqueness of 1.0 reads
    "nothing else within it");
    ``hit_range_m``: echoes up to this range count as hits for the search (the mapper
    marks hits only to ``d_th``, 4 m; the farther echoes add context that tells places
    apart, and the map holds those walls from nearer views);
    ``max_points``: hits used per search (evenly thinned); ``retry_s``: the shortest time
    between two searches; ``auto_search``: search at all (else only ``SetPose`` localizes);
    ``max_search_cells``: the largest map searched at all (2000 x 2000 cells): the search
    copies the map and builds its bound grids, so a bigger map (up to the 8000 x 8000
    upload limit) would take seconds of CPU and hundreds of MB per try; there only
    ``SetPose`` localizes.
    """

    min_score: float = 0.5
    max_runner_up_fraction: float = 0.85
    hit_range_m: float = 5.6
    basin_xy_m: float = 1.0
    basin_theta_rad: float = math.radians(25.0)
    guess_window_m: float = 1.0
    guess_window_rad: float = math.radians(30.0)
    max_points: int = 240
    min_points: int = 20
    retry_s: float = 2.0
    auto_search: bool = True
    max_search_cells: int = 4_000_000


@dataclass(frozen=True, slots=True)
class SearchOutcome:
    """What one search decided: ``pose`` when accepted (else None) and why."""

    pose: Pose2D | None
    score: float | None
    uniqueness: float | None
    message: str


def search_beams(
    ranges_mm: npt.ArrayLike,
    first_step: int,
    cluster: int,
    stamp_ns: int,
    pre: PreprocessConfig,
    hit_range_m: float,
) -> Beams:
    """A URG reply preprocessed for the search: as the mapper does, but echoes up to
    ``hit_range_m`` are hits."""
    far = dataclasses.replace(pre, d_th_mm=max(pre.d_th_mm, hit_range_m * 1000.0))
    return preprocess_urg(ranges_mm, first_step, cluster, stamp_ns, far)


def robot_hits(beams: Beams, mount: LaserMount, max_points: int) -> FloatArray:
    """The scan's hits in the robot frame (N, 2), evenly thinned to at most ``max_points``."""
    pts = beams_to_laser_points(beams)[np.asarray(beams.hit, dtype=bool)]
    if len(pts) == 0:
        return np.zeros((0, 2))
    robot = np.asarray(laser_to_robot(pts, mount), dtype=np.float64)
    if len(robot) > max_points:
        robot = robot[np.linspace(0, len(robot) - 1, max_points).astype(np.int64)]
    return robot


def _accept(match: GlobalMatch | None, cfg: LocalizationConfig, where: str) -> SearchOutcome:
    if match is None:
        return SearchOutcome(None, None, None, f"{where}: no pose scores above {cfg.min_score:.2f}")
    uniq = match.uniqueness
    if match.score < cfg.min_score:
        return SearchOutcome(None, match.score, uniq, f"{where}: best score {match.score:.2f} is too low")
    if match.runner_up_score > cfg.max_runner_up_fraction * match.score:
        return SearchOutcome(
            None,
            match.score,
            uniq,
            f"{where}: not unique (another place scores {match.runner_up_score / match.score:.0%} as well)",
        )
    return SearchOutcome(match.pose, match.score, uniq, f"{where}: found (score {match.score:.2f})")


def search_pose(
    bb: BranchAndBoundGrid, points: FloatArray, guess: Pose2D | None, cfg: LocalizationConfig
) -> SearchOutcome:
    """Where the robot-frame ``points`` fit on ``bb``: the first guess's window first, then
    the whole map; accepted only when well scoring and unique (any thread)."""
    if len(points) < cfg.min_points:
        return SearchOutcome(None, None, None, f"too few laser hits ({len(points)})")

    def run(centre: Pose2D | None, window_m: float | None, window_rad: float) -> GlobalMatch | None:
        return bb.search(
            points,
            centre,
            window_m,
            window_rad,
            min_score=cfg.min_score,
            basin_xy_m=cfg.basin_xy_m,
            basin_theta_rad=cfg.basin_theta_rad,
            runner_up_min_fraction=cfg.max_runner_up_fraction,
        )

    tried = ""
    if guess is not None:
        found = _accept(run(guess, cfg.guess_window_m, cfg.guess_window_rad), cfg, "near the first guess")
        if found.pose is not None:
            return found
        tried = found.message + "; "
    whole = _accept(run(None, None, math.pi), cfg, "whole map")
    return SearchOutcome(whole.pose, whole.score, whole.uniqueness, tried + whole.message)


class Localizer:
    """The runtime's localized state, the global search and ``SetPose``.

    Args:
        grid: returns the live grid (read on the loop only).
        pose: returns the pose source's current estimate (odometry motion since a scan).
        pose_worker: re-anchors the pose source in order with its other inputs.
        hub: where the ``Localization`` state is published.
        mount: the laser mount (robot frame of the hits).
        preprocess: the mapper's scan preprocessing (``search_beams`` widens its hit range).
        config: acceptance rules.
        clock: monotonic ns clock.
    """

    def __init__(
        self,
        grid: Callable[[], OccupancyGrid],
        pose: Callable[[], Pose2D],
        pose_worker: PoseWorker,
        hub: Hub,
        mount: LaserMount,
        preprocess: PreprocessConfig,
        config: LocalizationConfig | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self._grid = grid
        self._pose = pose
        self._pose_worker = pose_worker
        self._hub = hub
        self._mount = mount
        self._pre = preprocess
        self.config = config if config is not None else LocalizationConfig()
        self._clock = clock
        self.localized = True
        self.source: str | None = "start"
        self.first_guess: Pose2D | None = None
        self.attempts = 0
        self._last: SearchOutcome | None = None
        self._message = "mapping a new map"
        self._generation = 0
        self._next_search_ns = 0
        self._searching = False
        self._executor: ThreadPoolExecutor | None = None
        # The prepared search grid, rebuilt when the map object or its version changes.
        self._bb: tuple[int, int, BranchAndBoundGrid] | None = None
        #: called with the outcome of every finished search (tests and the benchmark)
        self.listeners: list[Callable[[SearchOutcome], None]] = []

    # ------------------------------------------------------------------ state
    def message(self) -> p.Localization:
        g = self.first_guess
        last = self._last
        return p.Localization(
            localized=self.localized,
            source=self.source,  # type: ignore[arg-type]
            first_guess=None if g is None else p.PoseGuess(g.x_m, g.y_m, g.theta_rad),
            searching=self._searching,
            attempts=self.attempts,
            last_score=None if last is None else last.score,
            last_uniqueness=None if last is None else last.uniqueness,
            message=self._message,
        )

    def publish(self) -> None:
        self._hub.publish("Localization", p.encode_json(self.message()))

    def require(self, first_guess: Pose2D | None, why: str) -> None:
        """Not localized from now on (a continued or uploaded map); ``first_guess`` is offered."""
        self._generation += 1  # a search still running is for the old map: ignore it
        self.localized = False
        self.source = None
        self.first_guess = first_guess
        self._last = None
        self._next_search_ns = 0
        self._message = f"{why}: set the pose or wait for the search"
        log.info("not localized (%s); first guess %s", why, first_guess)
        self.publish()

    def set_pose(self, pose: Pose2D, user: str | None) -> str | None:
        """The operator's pose estimate; returns a refusal reason or None."""
        g = self._grid()
        x1 = g.origin_x_m + g.width * g.resolution_m
        y1 = g.origin_y_m + g.height * g.resolution_m
        if not (g.origin_x_m <= pose.x_m < x1 and g.origin_y_m <= pose.y_m < y1):
            return (
                f"x_m, y_m: ({pose.x_m:.2f}, {pose.y_m:.2f}) is outside the map "
                f"[{g.origin_x_m:.2f}, {x1:.2f}) x [{g.origin_y_m:.2f}, {y1:.2f})"
            )
        theta = math.atan2(math.sin(pose.theta_rad), math.cos(pose.theta_rad))
        self._localize(Pose2D(pose.x_m, pose.y_m, theta), "operator", f"pose set by {user or 'operator'}")
        return None

    def _localize(self, pose: Pose2D, source: str, message: str) -> None:
        self._generation += 1
        self._pose_worker.set_pose(pose)
        self.localized = True
        self.source = source
        self._message = message
        log.info("localized by %s at %s", source, pose)
        self.publish()

    # ------------------------------------------------------------------ search
    def offer_scan(self, msg: LaserScanMsg) -> None:
        """A scan while not localized (on the loop): maybe start a search with it.

        Raises ValueError for a reply the preprocessing refuses."""
        cfg = self.config
        now = self._clock()
        if self.localized or self._searching or not cfg.auto_search or now < self._next_search_ns:
            return
        grid = self._grid()
        cells = grid.width * grid.height
        if cells > cfg.max_search_cells:
            self._next_search_ns = now + int(cfg.retry_s * 1e9)
            message = (
                f"not localized: the map ({grid.width} x {grid.height} cells) is too large for "
                f"a global search (at most {cfg.max_search_cells} cells): set the pose on the map"
            )
            if message != self._message:
                self._message = message
                self.publish()
            return
        beams = search_beams(
            msg.ranges_mm, msg.first_step, msg.cluster, msg.host_stamp_ns, self._pre, cfg.hit_range_m
        )
        points = robot_hits(beams, self._mount, cfg.max_points)
        key = (id(grid), grid.version)
        cached = self._bb if self._bb is not None and self._bb[:2] == key else None
        logodds = grid.logodds.copy() if cached is None else np.zeros((1, 1))
        geometry = (grid.resolution_m, (grid.origin_x_m, grid.origin_y_m))
        at_scan = self._pose()
        generation = self._generation
        guess = self.first_guess
        self._searching = True
        self._next_search_ns = now + int(cfg.retry_s * 1e9)
        self.attempts += 1
        self.publish()
        loop = asyncio.get_running_loop()
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="localize")

        def work() -> tuple[BranchAndBoundGrid, SearchOutcome]:
            bb = cached[2] if cached is not None else BranchAndBoundGrid(logodds, *geometry, kind="log_odds")
            return bb, search_pose(bb, points, guess, cfg)

        def done(fut: Future[tuple[BranchAndBoundGrid, SearchOutcome]]) -> None:
            self._searching = False
            try:
                bb, outcome = fut.result()
            except Exception as exc:  # a failed search leaves the robot not localized
                log.exception("global search failed")
                outcome = SearchOutcome(None, None, None, f"search failed: {exc}")
            else:
                self._bb = (key[0], key[1], bb)
            if generation != self._generation:  # the map changed or the operator set the pose
                self.publish()
                return
            self._last = outcome
            if outcome.pose is not None:
                # The pose is of the scan's instant: add the motion since then.
                moved = self._pose().relative_to(at_scan)
                self._localize(outcome.pose.compose(moved), "search", outcome.message)
            else:
                self._message = f"not localized: {outcome.message}"
                self.publish()
            for cb in self.listeners:
                cb(outcome)

        future = self._executor.submit(work)
        future.add_done_callback(lambda f: None if loop.is_closed() else loop.call_soon_threadsafe(done, f))

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
