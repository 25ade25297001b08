"""Numba kernels over sets of balls and points: which points each ball covers, gaps to a union.

Pure functions over flat arrays (no Python objects), so they can be ported to a GPU backend.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


class PointGrid:
    """A uniform-grid bucket index of fixed points, for ball queries.

    The points are stored sorted by grid cell (``self.points``), and every index this grid returns
    refers to that order; a ball's list of covered points therefore comes out sorted.

    Args:
        points: (N, 3) float64, m.
        cell_size: grid spacing, m (about the typical query radius / 2 is a good choice).
    """

    def __init__(self, points: np.ndarray, cell_size: float) -> None:
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        self.cell_size = float(cell_size)
        self.lower = points.min(axis=0) - 1e-9 if len(points) else np.zeros(3)
        upper = points.max(axis=0) if len(points) else np.zeros(3)
        self.shape = np.maximum(np.ceil((upper - self.lower) / cell_size).astype(np.int64), 1) + 1
        ijk = np.clip(((points - self.lower) / cell_size).astype(np.int64), 0, self.shape - 1)
        cells = (ijk[:, 0] * self.shape[1] + ijk[:, 1]) * self.shape[2] + ijk[:, 2]
        order = np.argsort(cells, kind="stable")
        self.points = np.ascontiguousarray(points[order])
        counts = np.bincount(cells, minlength=int(np.prod(self.shape)))
        self.cell_start = np.zeros(len(counts) + 1, dtype=np.int64)
        np.cumsum(counts, out=self.cell_start[1:])

    def cover(self, centers: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points strictly inside each ball, as CSR (offsets (B+1,), sorted point indices) int64."""
        centers = np.ascontiguousarray(centers, dtype=np.float64).reshape(-1, 3)
        radii = np.ascontiguousarray(radii, dtype=np.float64)
        grid = (self.points, self.cell_start, self.lower, self.cell_size, self.shape)
        counts = np.zeros(len(radii), dtype=np.int64)
        empty = np.zeros(0, dtype=np.int64)
        _ball_scan(*grid, centers, radii, counts, empty, empty)
        offsets = np.zeros(len(radii) + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        indices = np.empty(offsets[-1], dtype=np.int64)
        _ball_scan(*grid, centers, radii, counts, offsets, indices)
        return offsets, indices


@njit(cache=True, parallel=True)
def _ball_scan(
    points, cell_start, lower, cell_size, shape, centers, radii, counts_out, offsets, indices_out
):
    """First pass (offsets empty): count points per ball; second pass: write their indices."""
    fill = offsets.shape[0] > 0
    for b in prange(centers.shape[0]):
        c = centers[b]
        r = radii[b]
        r2 = r * r
        lo = np.empty(3, dtype=np.int64)
        hi = np.empty(3, dtype=np.int64)
        for d in range(3):
            lo[d] = min(max(int((c[d] - r - lower[d]) / cell_size), 0), shape[d] - 1)
            hi[d] = min(max(int((c[d] + r - lower[d]) / cell_size), 0), shape[d] - 1)
        n = 0
        for i in range(lo[0], hi[0] + 1):
            for j in range(lo[1], hi[1] + 1):
                for k in range(lo[2], hi[2] + 1):
                    cell = (i * shape[1] + j) * shape[2] + k
                    for p in range(cell_start[cell], cell_start[cell + 1]):
                        dx = points[p, 0] - c[0]
                        dy = points[p, 1] - c[1]
                        dz = points[p, 2] - c[2]
                        if dx * dx + dy * dy + dz * dz < r2:
                            if fill:
                                indices_out[offsets[b] + n] = p
                            n += 1
        if not fill:
            counts_out[b] = n


@njit(cache=True)
def union_gap(points, centers, radii):
    """Distance from each point to the union of balls, 0 inside it.

    Args:
        points: (N, 3) float64, m.
        centers: (B, 3) float64, m.
        radii: (B,) float64, m.

    Returns:
        (N,) float64, m: ``max(0, min_i |p - c_i| - r_i)``.
    """
    out = np.empty(points.shape[0])
    for a in range(points.shape[0]):
        best = np.inf
        for b in range(centers.shape[0]):
            dx = points[a, 0] - centers[b, 0]
            dy = points[a, 1] - centers[b, 1]
            dz = points[a, 2] - centers[b, 2]
            g = np.sqrt(dx * dx + dy * dy + dz * dz) - radii[b]
            if g < best:
                best = g
        out[a] = max(best, 0.0)
    return out


@njit(cache=True)
def cover_counts(offsets, indices, selected, point_count):
    """How many selected balls cover each point: (point_count,) int64."""
    counts = np.zeros(point_count, dtype=np.int64)
    for b in selected:
        for s in range(offsets[b], offsets[b + 1]):
            counts[indices[s]] += 1
    return counts
