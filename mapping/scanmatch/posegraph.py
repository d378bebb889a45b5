"""A 2D pose graph solved by sparse Gauss-Newton (scipy's sparse LU).

Nodes are poses T_world_node; an edge (i, j, z, info) says "node j seen from node i is
z" with information matrix ``info`` over (x_m, y_m, theta_rad) of the error
``t2v(z^-1 (x_i^-1 x_j))``. Jacobians follow the standard least-squares formulation of
graph SLAM (Grisetti et al., "A tutorial on graph-based SLAM", 2010). Node 0 is held
fixed (the gauge). Edges flagged ``robust`` (loop closures) get a Cauchy weight, so one
wrong closure bends the graph less than it would with plain least squares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mapping.types import BoolArray, FloatArray, Pose2D

IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class Edge:
    """A relative-pose constraint: node ``j`` in the frame of node ``i`` is ``z``."""

    i: int
    j: int
    z: Pose2D
    info: FloatArray
    robust: bool = False


def _wrap(a: FloatArray) -> FloatArray:
    out: FloatArray = (a + math.pi) % (2.0 * math.pi) - math.pi
    return out


class PoseGraph:
    """Nodes, edges, and a Gauss-Newton optimiser over the node poses.

    Args:
        cauchy_scale: Mahalanobis scale of the Cauchy kernel applied to robust edges.
    """

    def __init__(self, cauchy_scale: float = 3.0) -> None:
        # Node poses in the first ``_n`` rows (capacity doubles): ``poses_array`` is called
        # for every scan, and building it from a Python list cost a tenth of a replay.
        self._xyt: FloatArray = np.zeros((0, 3))
        self._n = 0
        self.edges: list[Edge] = []
        self.cauchy_scale = float(cauchy_scale)
        self._cached: tuple[IntArray, IntArray, FloatArray, FloatArray, BoolArray] = (
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros((0, 3)),
            np.zeros((0, 3, 3)),
            np.zeros(0, bool),
        )

    def __len__(self) -> int:
        return self._n

    def add_node(self, pose: Pose2D) -> int:
        """Add a node at ``pose``; returns its index."""
        if self._n == self._xyt.shape[0]:
            grown = np.zeros((max(64, 2 * self._n), 3))
            grown[: self._n] = self._xyt[: self._n]
            self._xyt = grown
        self._xyt[self._n] = (pose.x_m, pose.y_m, pose.theta_rad)
        self._n += 1
        return self._n - 1

    def pose(self, i: int) -> Pose2D:
        if not -self._n <= i < self._n:
            raise IndexError(f"node {i} of {self._n}")
        x, y, t = self._xyt[i % self._n].tolist()
        return Pose2D(x, y, t)

    def poses_array(self) -> FloatArray:
        """All node poses, shape (N, 3): x_m, y_m, theta_rad (a copy)."""
        out: FloatArray = self._xyt[: self._n].copy()
        return out

    def set_poses(self, poses: FloatArray) -> None:
        """Replace every node pose; ``poses`` is (N, 3) for the N nodes."""
        arr = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        if arr.shape[0] != self._n:
            raise ValueError(f"{arr.shape[0]} poses for {self._n} nodes")
        self._xyt[: self._n] = arr

    def add_edge(self, edge: Edge) -> None:
        """Add a constraint; both nodes must exist and ``info`` must be 3x3 symmetric PSD."""
        n = self._n
        if not (0 <= edge.i < n and 0 <= edge.j < n) or edge.i == edge.j:
            raise ValueError(f"edge ({edge.i}, {edge.j}) does not join two distinct nodes of {n}")
        info = np.asarray(edge.info, dtype=np.float64)
        if info.shape != (3, 3) or not np.all(np.isfinite(info)):
            raise ValueError("edge information must be a finite 3x3 matrix")
        self.edges.append(edge)

    def _edge_arrays(self) -> tuple[IntArray, IntArray, FloatArray, FloatArray, BoolArray]:
        """The edges as arrays, rebuilt only for edges added since the last call."""
        done = self._cached[0].shape[0]
        new = self.edges[done:]
        if new:
            m = len(new)
            self._cached = (
                np.concatenate([self._cached[0], np.fromiter((e.i for e in new), np.int64, m)]),
                np.concatenate([self._cached[1], np.fromiter((e.j for e in new), np.int64, m)]),
                np.concatenate([self._cached[2], np.array([[e.z.x_m, e.z.y_m, e.z.theta_rad] for e in new])]),
                np.concatenate(
                    [self._cached[3], np.stack([np.asarray(e.info, dtype=np.float64) for e in new])]
                ),
                np.concatenate([self._cached[4], np.fromiter((e.robust for e in new), bool, m)]),
            )
        return self._cached

    def _linearise(
        self, x: FloatArray, cauchy_scale: float | None = None
    ) -> tuple[sp.csr_matrix, FloatArray, float]:
        ii, jj, z, info, robust = self._edge_arrays()
        m = ii.shape[0]

        xi, xj = x[ii], x[jj]
        ci, si = np.cos(xi[:, 2]), np.sin(xi[:, 2])
        cz, sz = np.cos(z[:, 2]), np.sin(z[:, 2])
        dx, dy = xj[:, 0] - xi[:, 0], xj[:, 1] - xi[:, 1]
        # R_i^T (t_j - t_i), then R_z^T (that - t_z).
        ax, ay = ci * dx + si * dy, -si * dx + ci * dy
        bx, by = ax - z[:, 0], ay - z[:, 1]
        err = np.empty((m, 3))
        err[:, 0] = cz * bx + sz * by
        err[:, 1] = -sz * bx + cz * by
        err[:, 2] = _wrap(xj[:, 2] - xi[:, 2] - z[:, 2])

        # A = d err / d x_i, B = d err / d x_j (each m x 3 x 3).
        rzt = np.zeros((m, 2, 2))
        rzt[:, 0, 0], rzt[:, 0, 1], rzt[:, 1, 0], rzt[:, 1, 1] = cz, sz, -sz, cz
        rit = np.zeros((m, 2, 2))
        rit[:, 0, 0], rit[:, 0, 1], rit[:, 1, 0], rit[:, 1, 1] = ci, si, -si, ci
        drit = np.zeros((m, 2, 2))
        drit[:, 0, 0], drit[:, 0, 1], drit[:, 1, 0], drit[:, 1, 1] = -si, ci, -ci, -si
        rr = rzt @ rit
        d = np.stack([dx, dy], axis=1)[:, :, None]
        a = np.zeros((m, 3, 3))
        b = np.zeros((m, 3, 3))
        a[:, :2, :2] = -rr
        a[:, :2, 2] = (rzt @ drit @ d)[:, :, 0]
        a[:, 2, 2] = -1.0
        b[:, :2, :2] = rr
        b[:, 2, 2] = 1.0

        chi2 = np.einsum("ka,kab,kb->k", err, info, err)
        weight = np.ones(m)
        c = self.cauchy_scale if cauchy_scale is None else cauchy_scale
        c2 = c * c
        weight[robust] = 1.0 / (1.0 + chi2[robust] / c2)
        winfo = info * weight[:, None, None]
        total = float(np.sum(np.where(robust, c2 * np.log1p(chi2 / c2), chi2)))

        at = np.transpose(a, (0, 2, 1))
        bt = np.transpose(b, (0, 2, 1))
        h_ii = at @ winfo @ a
        h_ij = at @ winfo @ b
        h_jj = bt @ winfo @ b
        we = (winfo @ err[:, :, None])[:, :, 0]
        g_i = (at @ we[:, :, None])[:, :, 0]
        g_j = (bt @ we[:, :, None])[:, :, 0]

        n = x.shape[0]
        r3 = np.arange(3)
        rows_list, cols_list, vals_list = [], [], []
        for blk, ra, ca in (
            (h_ii, ii, ii),
            (h_ij, ii, jj),
            (np.transpose(h_ij, (0, 2, 1)), jj, ii),
            (h_jj, jj, jj),
        ):
            rows_list.append((3 * ra[:, None, None] + r3[None, :, None]).repeat(3, axis=2).ravel())
            cols_list.append((3 * ca[:, None, None] + r3[None, None, :]).repeat(3, axis=1).ravel())
            vals_list.append(blk.ravel())
        hess = sp.coo_matrix(
            (np.concatenate(vals_list), (np.concatenate(rows_list), np.concatenate(cols_list))),
            shape=(3 * n, 3 * n),
        ).tocsr()
        grad = np.zeros(3 * n)
        np.add.at(grad, (3 * ii[:, None] + r3[None, :]).ravel(), g_i.ravel())
        np.add.at(grad, (3 * jj[:, None] + r3[None, :]).ravel(), g_j.ravel())
        return hess, grad, total

    def optimize(self, iterations: int = 10, tolerance: float = 1e-6) -> float:
        """Run Gauss-Newton in place; returns the final (robust) total chi-square.

        Node 0 stays fixed. Stops when the largest update is below ``tolerance``.
        """
        if self._n < 2 or not self.edges:
            return 0.0
        x = self.poses_array()
        n = x.shape[0]
        total = 0.0
        # Anchor node 0 with a stiff prior (the gauge freedom of a relative-only graph).
        anchor = sp.coo_matrix((np.full(3, 1e12), (np.arange(3), np.arange(3))), shape=(3 * n, 3 * n))
        for it in range(iterations):
            # Graduated non-convexity: start almost quadratic, so that a true closure with
            # a large initial error (drift) can pull the graph in, then tighten the kernel
            # so that a closure the rest of the graph disagrees with loses its weight.
            scale = self.cauchy_scale * max(1.0, 1000.0 / 10.0 ** (it))
            hess, grad, total = self._linearise(x, scale)
            step = spla.spsolve((hess + anchor).tocsc(), -grad)
            if not np.all(np.isfinite(step)):
                break
            x = x + step.reshape(n, 3)
            x[:, 2] = _wrap(x[:, 2])
            if float(np.max(np.abs(step))) < tolerance and scale <= self.cauchy_scale:
                break
        self.set_poses(x)
        return total
