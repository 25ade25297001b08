"""Binding surface vertices to spheres (skinning weights), and the rest-pose blend they define.

Weights follow Pan et al. 2015 eq. 13: ``f(d, r) = exp(-(d - r)^2 / r^2)`` with ``d = |v - c|``,
largest for a vertex on the sphere's surface. A vertex binds to its ``max_spheres`` best spheres
among those it can *see* through the organ: the segment from the vertex to the sphere centre must
stay inside (no surface triangle crosses it; ray casting), so a vertex never binds across a
fold or a thin gap. Weights are normalised (partition of unity).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from metacut.geometry.surface_query import SurfaceQuery


def bind_skin(
    vertices: np.ndarray,
    centers: np.ndarray,
    radii: np.ndarray,
    query: SurfaceQuery,
    *,
    max_spheres: int = 4,
    candidates: int = 12,
    blocked: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Skin binding of each surface vertex.

    Args:
        vertices: (V, 3) float64 rest surface vertices, m.
        centers: (S, 3) float64 rest sphere centres, m.
        radii: (S,) float64 rest radii, m.
        query: inside queries of the organ surface.
        max_spheres: K, spheres per vertex.
        candidates: spheres considered per vertex (nearest by surface gap ``d - r``); a vertex
            that sees none of them looks among 4 times as many, and so on; one that sees no
            sphere at all is bound to the nearest.
        blocked: optional test of (M, 3) segment starts and ends -> (M,) bool; a sphere whose
            centre the vertex reaches only through a blocked segment (across a cut) is not seen.

    Returns:
        indices (V, K) int64 and weights (V, K) float64; each row of weights sums to 1, unused
        slots have weight 0 and repeat the row's first index.
    """
    sphere_count = len(radii)
    k_near = min(4 * candidates, sphere_count)
    _, near = cKDTree(centers).query(vertices, k=k_near)
    near = np.asarray(near, dtype=np.int64).reshape(len(vertices), k_near)
    gap = np.linalg.norm(vertices[:, None] - centers[near], axis=2) - radii[near]
    pick = np.argsort(gap, axis=1, kind="stable")[:, : min(candidates, k_near)]
    cand = np.take_along_axis(near, pick, axis=1)
    gap = np.take_along_axis(gap, pick, axis=1)
    visible = _visible(vertices, centers, cand, gap, query)
    if blocked is not None:
        starts = np.repeat(vertices, cand.shape[1], axis=0)
        visible &= ~blocked(starts, centers[cand].reshape(-1, 3)).reshape(cand.shape)
    score = np.exp(-((gap / radii[cand]) ** 2))
    score = np.where(visible, score, -1.0)
    order = np.argsort(-score, axis=1, kind="stable")[:, :max_spheres]
    indices = np.take_along_axis(cand, order, axis=1)
    weights = np.maximum(np.take_along_axis(score, order, axis=1), 0.0)
    blind = weights.sum(axis=1) == 0.0
    if blind.any() and candidates < sphere_count:
        # no sphere among the nearest that it sees (a vertex in a thin piece between cuts):
        # look further before binding it to the nearest one
        wider = bind_skin(
            vertices[blind],
            centers,
            radii,
            query,
            max_spheres=max_spheres,
            candidates=4 * candidates,
            blocked=blocked,
        )
        indices[blind], weights[blind] = wider
    else:
        indices[blind, 0] = cand[blind, 0]
        weights[blind, 0] = 1.0
    unused = weights == 0.0
    indices = np.where(unused, indices[:, :1], indices)
    weights /= weights.sum(axis=1, keepdims=True)
    return indices, weights


def _visible(
    vertices: np.ndarray,
    centers: np.ndarray,
    cand: np.ndarray,
    gap: np.ndarray,
    query: SurfaceQuery,
) -> np.ndarray:
    """(V, C) bool: the vertex lies in the ball, or the segment vertex → centre crosses no surface
    triangle (a ray starting a hair, 1e-6 of its length, off the vertex's own faces) and its points
    at 1/4, 1/2 and 3/4 are inside (which catches rays that slip through along a mesh edge)."""
    start = vertices[:, None, :] + 1e-6 * (centers[cand] - vertices[:, None, :])
    end = np.broadcast_to(centers[cand], start.shape)
    clear = query.segments_clear(start.reshape(-1, 3), end.reshape(-1, 3)).reshape(cand.shape)
    t = np.array([0.25, 0.5, 0.75])
    probes = start[:, :, None, :] + t[None, None, :, None] * (end - start)[:, :, None, :]
    inside = query.contains(probes.reshape(-1, 3)).reshape((*cand.shape, 3)).all(axis=2)
    return (clear & inside) | (gap < 0.0)


def blend_skin(
    indices: np.ndarray,
    weights: np.ndarray,
    rest_vertices: np.ndarray,
    rest_centers: np.ndarray,
    centers: np.ndarray,
    rotations: np.ndarray | None = None,
) -> np.ndarray:
    """Skinned vertex positions ``v = sum_j w_j (c_j + R_j (v0 - c0_j))`` (numpy reference).

    Args:
        indices, weights: (V, K) binding from :func:`bind_skin`.
        rest_vertices: (V, 3) m. rest_centers, centers: (S, 3) m.
        rotations: (S, 3, 3) per-sphere rotations, or None for identity.

    Returns:
        (V, 3) float64, m. At rest (centers = rest_centers, no rotation) it returns rest_vertices.
    """
    offsets = rest_vertices[:, None, :] - rest_centers[indices]
    if rotations is not None:
        offsets = np.einsum("vkab,vkb->vka", rotations[indices], offsets)
    return np.einsum("vk,vka->va", weights, centers[indices] + offsets)
