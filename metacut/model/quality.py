"""Quality figures of a metaball packing, measured on samples independent of the build.

The build draws its samples from ``default_rng(seed)``; these figures use a fixed evaluation
stream (``default_rng([EVALUATION_SEED, ...])``), a fresh jittered grid over the bounding box and
fresh area-uniform surface samples, so a packing cannot be tuned to the points it is judged on.
"""

from __future__ import annotations

import numpy as np

from metacut.geometry.ball_kernels import PointGrid, union_gap
from metacut.geometry.sampling import jittered_grid, sample_surface
from metacut.geometry.surface_query import SurfaceQuery

EVALUATION_SEED = 20161
VOLUME_SAMPLES = 400_000
SURFACE_SAMPLES = 20_000


def packing_quality(
    query: SurfaceQuery,
    sphere_centers: np.ndarray,
    sphere_radii: np.ndarray,
    *,
    volume_samples: int = VOLUME_SAMPLES,
    surface_samples: int = SURFACE_SAMPLES,
) -> dict[str, float]:
    """Coverage, outside fraction, protrusion and surface gap of a set of spheres.

    Args:
        query: the organ surface.
        sphere_centers: (S, 3) float64, m.
        sphere_radii: (S,) float64, m.

    Returns:
        ``coverage`` (fraction of the organ's interior inside at least one sphere),
        ``outside_fraction`` (fraction of the spheres' union outside the surface),
        ``protrusion_max_m`` (max over spheres of ``r - D(c)`` for inside centres, ``r + D(c)``
        for outside ones; 0 if none protrudes), ``surface_gap_mean_rel`` and ``surface_gap_max_rel``
        (distance from surface samples to the union, over the bounding-box diagonal).
    """
    rng = np.random.default_rng([EVALUATION_SEED, 1])
    lower, upper = query.vertices.min(axis=0), query.vertices.max(axis=0)
    diagonal = float(np.linalg.norm(upper - lower))
    distance = query.distance(sphere_centers)
    inside_centers = query.inside(sphere_centers)
    protrusion = np.where(inside_centers, sphere_radii - distance, sphere_radii + distance)
    margin = max(float(protrusion.max(initial=0.0)), 0.0) + 1e-9
    cell = max(float(np.median(sphere_radii)), diagonal * 1e-3)
    grid = PointGrid(jittered_grid(lower - margin, upper + margin, volume_samples, rng), cell)
    inside = query.contains(grid.points)
    _, covered_idx = grid.cover(sphere_centers, sphere_radii)
    in_union = np.zeros(len(grid.points), dtype=bool)
    in_union[covered_idx] = True
    surface_points, _ = sample_surface(query.vertices, query.faces, surface_samples, rng)
    gap = union_gap(surface_points, sphere_centers, sphere_radii) / diagonal
    return {
        "coverage": float((in_union & inside).sum() / max(inside.sum(), 1)),
        "outside_fraction": float((in_union & ~inside).sum() / max(in_union.sum(), 1)),
        "protrusion_max_m": max(float(protrusion.max(initial=0.0)), 0.0),
        "surface_gap_mean_rel": float(gap.mean()),
        "surface_gap_max_rel": float(gap.max()),
    }
