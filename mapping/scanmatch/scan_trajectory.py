"""Every scan's pose relative to its keyframe, stored compactly.

The pose graph optimises keyframes only; a scan's world pose is its keyframe's current
pose composed with the scan's fixed pose relative to it, so loop closures move every
scan. Replay needs all of them (the written trajectory); the live server does not, so
``keep=False`` stores nothing per scan and the trajectory is the keyframes' alone.

Stored as growing numpy arrays, 36 bytes a scan (int64 stamp, int32 keyframe, three
float64), instead of a tuple of Python objects (about 250 bytes): an Intel log looped
five times is about 2.4 MB.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from mapping.types import FloatArray, Pose2D


class ScanTrajectory:
    """Append-only (stamp_ns, keyframe, pose relative to it) per scan.

    Args:
        keep: store every scan; with False only :attr:`count` grows.
    """

    def __init__(self, keep: bool = True) -> None:
        self.keep = keep
        self.count = 0
        self._stamps: npt.NDArray[np.int64] = np.zeros(0, np.int64)
        self._keyframes: npt.NDArray[np.int32] = np.zeros(0, np.int32)
        self._rel: FloatArray = np.zeros((0, 3))

    def __len__(self) -> int:
        """Scans stored (0 with ``keep=False``)."""
        return self.count if self.keep else 0

    def append(self, stamp_ns: int, keyframe: int, rel: Pose2D) -> None:
        if self.keep:
            n = self.count
            if n == self._stamps.shape[0]:
                cap = max(1024, 2 * n)
                self._stamps = np.resize(self._stamps, cap)
                self._keyframes = np.resize(self._keyframes, cap)
                self._rel = np.resize(self._rel, (cap, 3))
            self._stamps[n] = stamp_ns
            self._keyframes[n] = keyframe
            self._rel[n] = (rel.x_m, rel.y_m, rel.theta_rad)
        self.count += 1

    def extend(self, stamps: npt.ArrayLike, keyframes: npt.ArrayLike, rel: npt.ArrayLike) -> None:
        """Append many rows at once (a restored graph's scans); counted even when not kept."""
        st = np.asarray(stamps, dtype=np.int64).reshape(-1)
        kf = np.asarray(keyframes, dtype=np.int32).reshape(-1)
        r = np.asarray(rel, dtype=np.float64).reshape(-1, 3)
        if self.keep:
            n = self.count
            self._stamps = np.concatenate([self._stamps[:n], st])
            self._keyframes = np.concatenate([self._keyframes[:n], kf])
            self._rel = np.concatenate([self._rel[:n], r])
        self.count += st.shape[0]

    def rows(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int32], FloatArray]:
        """Views of the stored stamps, keyframe indices and relative poses (N, 3)."""
        n = len(self)
        return self._stamps[:n], self._keyframes[:n], self._rel[:n]

    def world_poses(self, node_poses: FloatArray) -> list[tuple[int, Pose2D]]:
        """Every stored scan's (stamp_ns, T_world_robot) on the graph poses ``node_poses``
        (N, 3), i.e. ``node_pose.compose(rel)`` for each scan."""
        stamps, kf, rel = self.rows()
        base = np.asarray(node_poses, dtype=np.float64).reshape(-1, 3)[kf]
        c, s = np.cos(base[:, 2]), np.sin(base[:, 2])
        x = base[:, 0] + c * rel[:, 0] - s * rel[:, 1]
        y = base[:, 1] + s * rel[:, 0] + c * rel[:, 1]
        th = (base[:, 2] + rel[:, 2] + np.pi) % (2.0 * np.pi) - np.pi
        return [
            (t, Pose2D(a, b, h))
            for t, a, b, h in zip(stamps.tolist(), x.tolist(), y.tolist(), th.tolist(), strict=True)
        ]
