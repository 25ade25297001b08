"""Sphere masses that add up to density × organ volume.

Overlapping spheres double-count volume, so ``rho 4/3 pi r^3`` overshoots (algorithms.md Sect. 1.6).
Each interior sample point (uniform in the organ) is given to the sphere of least power distance
``|p - c|^2 - r^2`` (the power diagram of the spheres, which splits overlaps along the radical plane
and also claims gaps nearest to each sphere); a sphere's mass is its share of points, times the
organ's mass. Every sphere gets at least one point so that no mass is zero.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def power_cell_owner(points, centers, radii):
    """(N,) int64 index of the sphere with least power distance to each point."""
    owner = np.empty(points.shape[0], dtype=np.int64)
    for a in range(points.shape[0]):
        best = np.inf
        best_b = 0
        for b in range(centers.shape[0]):
            dx = points[a, 0] - centers[b, 0]
            dy = points[a, 1] - centers[b, 1]
            dz = points[a, 2] - centers[b, 2]
            d2 = dx * dx + dy * dy + dz * dz - radii[b] * radii[b]
            if d2 < best:
                best = d2
                best_b = b
        owner[a] = best_b
    return owner


def sphere_masses(
    centers: np.ndarray, radii: np.ndarray, interior_points: np.ndarray, total_mass: float
) -> np.ndarray:
    """Mass of each sphere, kg, summing to ``total_mass``.

    Args:
        centers: (S, 3) float64, m.
        radii: (S,) float64, m.
        interior_points: (N, 3) float64 uniform samples of the organ's interior, m.
        total_mass: density × mesh volume, kg.

    Returns:
        (S,) float64, kg.
    """
    owner = power_cell_owner(np.ascontiguousarray(interior_points), centers, radii)
    share = np.bincount(owner, minlength=len(radii)).astype(np.float64) + 1.0
    return total_mass * share / share.sum()
