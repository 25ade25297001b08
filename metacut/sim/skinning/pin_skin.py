"""The skin of a pinned organ: surface vertices in a hard pin's region follow the pin, and those
near it blend into it.

A hard pin by region holds every surface vertex inside the region exactly: the vertex follows
a "bone", one more row of the skinning's displacement maps after the spheres' (``A = 0``,
``b = offset``), with weight 1. Just outside, the spheres' rigid maps alone would make the
surface step at the region's boundary (their arms reach a sphere radius beyond the held
material): on the SOFA liver clamped at its end under g/100 the vertices next to the held ones
moved 0.63 mm, 16 % of the largest sag. So a vertex at distance ``d`` outside gives the bone the
weight ``1 - d / delta`` (``delta``: the mean radius of its spheres, the skin's reach), taken from
its lightest slot, and the surface leaves the clamp continuously.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def hold_skin(
    skin_indices: np.ndarray,
    skin_weights: np.ndarray,
    rest_vertices: np.ndarray,
    sphere_radii: np.ndarray,
    regions: Sequence[object],
    first_bone: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The skin binding with the vertices in and near the given regions following their bones.

    Args:
        skin_indices: (V, K) int64 spheres of each vertex; skin_weights: (V, K) float64, rows
            summing to 1.
        rest_vertices: (V, 3) float64, m.
        sphere_radii: (S,) float64 rest radii, m.
        regions: the hard pins' regions, each with ``distance(points)`` (m, 0 inside); region b
            is bone ``first_bone + b``. Where several reach a vertex, the nearest takes it.
        first_bone: index of the first bone (the sphere count).

    Returns:
        (V, K) int64 indices and (V, K) float64 weights, rows still summing to 1: a vertex
        inside a region has its bone at weight 1, one within ``delta`` of it at ``1 - d/delta``.
    """
    indices = skin_indices.copy()
    weights = skin_weights.copy()
    reach = np.einsum("vk,vk->v", skin_weights, sphere_radii[skin_indices])
    share = np.zeros(len(indices))
    bone = np.full(len(indices), -1)
    for number, region in enumerate(regions):
        pull = 1.0 - region.distance(rest_vertices) / reach
        better = pull > share
        share[better] = pull[better]
        bone[better] = first_bone + number
    rows = np.flatnonzero(share > 0.0)
    share = np.minimum(share[rows], 1.0)
    lightest = np.argmin(weights[rows], axis=1)
    weights[rows, lightest] = 0.0
    kept = weights[rows].sum(axis=1)
    scale = np.divide(1.0 - share, kept, out=np.zeros_like(kept), where=kept > 0.0)
    weights[rows] *= scale[:, None]
    weights[rows, lightest] = share + np.where(kept > 0.0, 0.0, 1.0 - share)
    indices[rows, lightest] = bone[rows]
    return np.ascontiguousarray(indices), np.ascontiguousarray(weights)
