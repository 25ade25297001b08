"""Deterministic point samples on a triangle surface and inside its volume."""

from __future__ import annotations

import numpy as np


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform random points on a triangle surface.

    Args:
        vertices: (V, 3) float64, m.
        faces: (F, 3) int64.
        count: number of samples.
        rng: the random generator (the only source of randomness).

    Returns:
        points (count, 3) float64, m, and the face index of each point (count,) int64.
    """
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    cdf = np.cumsum(areas)
    face = np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right")
    face = np.minimum(face, len(faces) - 1).astype(np.int64)
    a, b = rng.random(count), rng.random(count)
    flip = a + b > 1.0
    a[flip], b[flip] = 1.0 - a[flip], 1.0 - b[flip]
    points = v0[face] + a[:, None] * (v1[face] - v0[face]) + b[:, None] * (v2[face] - v0[face])
    return points, face


def jittered_grid(
    lower: np.ndarray, upper: np.ndarray, count: int, rng: np.random.Generator
) -> np.ndarray:
    """About ``count`` stratified points in a box: one uniform random point per grid cell.

    Args:
        lower, upper: (3,) float64 box corners, m.
        count: wanted number of points (the grid is the cube root rounded per axis).

    Returns:
        (M, 3) float64 points, m, M ≈ count.
    """
    extent = np.maximum(upper - lower, 1e-300)
    cell = (np.prod(extent) / count) ** (1.0 / 3.0)
    shape = np.maximum(np.round(extent / cell).astype(np.int64), 1)
    axes = [np.arange(n, dtype=np.float64) for n in shape]
    idx = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    step = extent / shape
    return lower + (idx + rng.random(idx.shape)) * step
