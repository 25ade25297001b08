"""Medial-axis ball candidates from the Voronoi diagram of surface samples.

The Voronoi vertices of dense surface samples that lie inside the organ approximate its medial
axis (Amenta's poles; Bradshaw & O'Sullivan 2004, algorithms.md Sect. 1.1). Each candidate ball is
centred on such a vertex with the radius of the largest inscribed ball there, ``D(c)`` (the exact
distance to the surface), so no candidate protrudes. Where the samples are too sparse the Voronoi
ball pokes out of the surface (``R - D(c)`` large); the closest surface points of the worst ones are
added as new samples and the diagram rebuilt (the toolkit's adaptive refinement).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay

from metacut.geometry.sampling import sample_surface
from metacut.geometry.surface_query import SurfaceQuery


def tetrahedron_circumcenters(
    points: np.ndarray, tets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Circumcentres and circumradii of tetrahedra.

    Args:
        points: (N, 3) float64, m.
        tets: (T, 4) int64 vertex indices.

    Returns:
        centres (T', 3) and radii (T',) for the T' non-degenerate tetrahedra, and their indices
        into ``tets`` as a third array.
    """
    a = points[tets[:, 0]]
    edges = np.stack([points[tets[:, k]] - a for k in (1, 2, 3)], axis=1)
    rhs = 0.5 * np.einsum("tij,tij->ti", edges, edges)
    det = np.linalg.det(edges)
    scale = np.einsum("tij,tij->t", edges, edges) ** 1.5
    ok = np.abs(det) > 1e-12 * scale
    offset = np.linalg.solve(edges[ok], rhs[ok][..., None])[..., 0]
    return a[ok] + offset, np.linalg.norm(offset, axis=1), np.flatnonzero(ok)


def medial_candidates(
    query: SurfaceQuery,
    *,
    sample_count: int,
    min_radius: float,
    rng: np.random.Generator,
    refine_rounds: int = 2,
    refine_tolerance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Inscribed medial balls of a closed surface.

    Args:
        query: distance/inside queries of the closed surface.
        sample_count: initial number of area-uniform surface samples (the mesh vertices are added).
        min_radius: candidates smaller than this are dropped, m.
        rng: random generator.
        refine_rounds: adaptive refinement rounds.
        refine_tolerance: a Voronoi ball poking out by more than this (m) triggers refinement.

    Returns:
        centres (C, 3) float64 m and radii (C,) float64 m, sorted by decreasing radius.
    """
    samples, _ = sample_surface(query.vertices, query.faces, sample_count, rng)
    samples = np.unique(np.vstack([query.vertices, samples]), axis=0)
    lower, upper = query.vertices.min(axis=0), query.vertices.max(axis=0)
    jitter = 1e-7 * float(np.linalg.norm(upper - lower))
    for round_index in range(refine_rounds + 1):
        # Co-planar and co-spherical samples (boxes, balls) make Qhull crawl; a deterministic
        # jitter of 1e-7 of the diagonal makes the input generic at no cost in accuracy.
        samples = samples + rng.normal(scale=jitter, size=samples.shape)
        tets = Delaunay(samples).simplices.astype(np.int64)
        centers, voronoi_radii, _ = tetrahedron_circumcenters(samples, tets)
        in_box = np.all((centers > lower) & (centers < upper), axis=1)
        centers, voronoi_radii = centers[in_box], voronoi_radii[in_box]
        maybe = query.contains(centers) & (voronoi_radii >= min_radius)
        # The Voronoi radius bounds D(c) from above; thin on it first, so the winding-number test
        # and the exact (for points far from the surface, slow) distance query run on one centre
        # per cell only.
        centers, voronoi_radii = thin_candidates(
            centers[maybe], voronoi_radii[maybe], min_radius=min_radius
        )
        inside = query.inside(centers)
        centers, voronoi_radii = centers[inside], voronoi_radii[inside]
        distance, _, closest = query.closest(centers)
        if round_index == refine_rounds:
            break
        error = voronoi_radii - distance
        worst = np.flatnonzero(error > refine_tolerance)
        if len(worst) == 0:
            break
        worst = worst[np.argsort(-error[worst], kind="stable")][: max(len(samples) // 4, 1)]
        samples = np.unique(np.vstack([samples, closest[worst]]), axis=0)
    keep = distance >= min_radius
    centers, radii = centers[keep], distance[keep]
    return thin_candidates(centers, radii, min_radius=min_radius)


def thin_candidates(
    centers: np.ndarray, radii: np.ndarray, *, min_radius: float, growth: float = 1.5
) -> tuple[np.ndarray, np.ndarray]:
    """Keep the largest ball per grid cell, with cells scaled to the ball size.

    Balls are binned by radius class ``k = floor(log_growth(r / min_radius))``; within class k the
    grid spacing is ``0.25 min_radius growth^k`` (a fifth to a quarter of the radius), so near-copies
    of large balls collapse while small features keep their candidates.

    Returns:
        centres (C, 3) and radii (C,), sorted by decreasing radius (ties by position order).
    """
    if len(radii) == 0:
        return centers.reshape(0, 3), radii
    size_class = np.floor(np.log(radii / min_radius) / np.log(growth)).astype(np.int64)
    cell_size = 0.25 * min_radius * growth ** size_class.astype(np.float64)
    cells = np.floor((centers - centers.min(axis=0)) / cell_size[:, None]).astype(np.int64)
    cells = np.column_stack([size_class, cells])
    order = np.lexsort((-radii, cells[:, 3], cells[:, 2], cells[:, 1], cells[:, 0]))
    cells = cells[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(cells[1:] != cells[:-1], axis=1)
    keep = order[first]
    keep = keep[np.lexsort((keep, -radii[keep]))]
    return centers[keep], radii[keep]
