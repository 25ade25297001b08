"""The link graph between spheres: capped overlap links, spread over directions, that keep each
shell connected.

Link rule (Pan eq. 5 with a connectivity guarantee, algorithms.md Sect. 1.6):
1. candidate pairs are the overlapping pairs (``|c_i - c_j| < r_i + r_j``) plus, so that no sphere is
   isolated, each sphere's few nearest spheres by surface gap; only pairs within one shell;
2. each sphere ranks its overlaps: first the widest (largest *span* ``|c_i - c_j| / (r_i + r_j)``),
   then, repeatedly, the one that maximises ``span * ((1 - cos theta) / 2)^DIRECTION_SPREAD``,
   ``theta`` being its angle to the nearest direction already ranked; a pair's rank is the better
   of its two ends' ranks;
3. a spanning forest (Kruskal, first among pairs whose ends are under the cap, then any pair still
   needed) makes every shell one connected component;
4. each sphere is then filled up to ``max_links`` with its remaining overlaps, a pair being added
   only while both ends are under the cap.

Passes 3 and 4 take overlapping pairs by rank (then by span, widest first), then the
non-overlapping ones, smallest gap first. Where spheres nest deeply (the ball volume 20-40x the
organ's), the deepest overlaps are nearly coincident pairs: a graph built from them reaches only a
sphere's own neighbourhood, and the point network built on it softens as the packing densifies.
Widest-first links reach further but bunch along a sheet's or a lobe's long direction; ranking by
direction spread gives every sphere links all round at the same link count. Against finite
elements on the dense default organ (500 spheres, free bending, ``tests/reference/fe_free.py``),
the surface's relative L2 error went 0.82 (deepest first) -> 0.44 (widest first) -> 0.32 (spread),
clamped 0.57 -> 0.50 -> 0.44; on the SOFA liver clamped 0.22 -> 0.24 -> 0.20
(docs/deformation.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

#: Exponent of the direction-spread factor in the overlap ranking (module docstring). Measured
#: 3, 6, 12, 24 and 50 (docs/deformation.md): 12 and above read alike; 24 was the best.
DIRECTION_SPREAD = 24.0


def candidate_pairs(
    centers: np.ndarray, radii: np.ndarray, shells: np.ndarray, *, nearest: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping pairs and each sphere's ``nearest`` neighbours by surface gap, within a shell.

    Returns:
        pairs (P, 2) int64 with i < j, sorted, and their overlap depth (P,) float64, m
        (negative for pairs that do not touch).
    """
    tree = cKDTree(centers)
    overlap = tree.query_pairs(r=2.0 * float(radii.max()), output_type="ndarray").astype(np.int64)
    k = min(nearest + 1, len(radii))
    _, near = tree.query(centers, k=k)
    near = np.asarray(near).reshape(len(radii), k)
    source = np.repeat(np.arange(len(radii)), k)
    knn = np.stack([source, near.ravel()], axis=1)
    pairs = np.vstack([overlap.reshape(-1, 2), knn])
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    pairs = np.unique(np.sort(pairs, axis=1), axis=0)
    pairs = pairs[shells[pairs[:, 0]] == shells[pairs[:, 1]]]
    depth = (
        radii[pairs[:, 0]]
        + radii[pairs[:, 1]]
        - np.linalg.norm(centers[pairs[:, 0]] - centers[pairs[:, 1]], axis=1)
    )
    keep = (depth > 0.0) | _is_knn(pairs, near)
    return pairs[keep], depth[keep]


def _is_knn(pairs: np.ndarray, near: np.ndarray) -> np.ndarray:
    """True for pairs (i, j) where j is among i's nearest or i among j's."""
    a = (near[pairs[:, 0]] == pairs[:, 1][:, None]).any(axis=1)
    b = (near[pairs[:, 1]] == pairs[:, 0][:, None]).any(axis=1)
    return a | b


@njit(cache=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True)
def _capped_links(pairs, depth, order, sphere_count, max_links):
    """Degree-capped spanning forest, then fill-up; pairs visited in ``order``.

    Pass 1: Kruskal over pairs whose ends are both under the cap. Pass 2: Kruskal over the rest,
    to join what pass 1 left apart (only here may a sphere exceed the cap). Pass 3: add overlapping
    pairs (``depth > 0``) while both ends are under the cap.
    """
    parent = np.arange(sphere_count)
    degree = np.zeros(sphere_count, dtype=np.int64)
    chosen = np.zeros(pairs.shape[0], dtype=np.bool_)
    for capped in (True, False):
        for e in order:
            a, b = pairs[e, 0], pairs[e, 1]
            if chosen[e] or (capped and (degree[a] >= max_links or degree[b] >= max_links)):
                continue
            ra, rb = _find(parent, a), _find(parent, b)
            if ra != rb:
                parent[ra] = rb
                chosen[e] = True
                degree[a] += 1
                degree[b] += 1
    for e in order:
        a, b = pairs[e, 0], pairs[e, 1]
        if not chosen[e] and depth[e] > 0.0 and degree[a] < max_links and degree[b] < max_links:
            chosen[e] = True
            degree[a] += 1
            degree[b] += 1
    return chosen


def build_links(
    centers: np.ndarray, radii: np.ndarray, shells: np.ndarray, *, max_links: int = 9
) -> np.ndarray:
    """Links between spheres by the rule in the module docstring.

    Args:
        centers: (S, 3) float64, m.
        radii: (S,) float64, m.
        shells: (S,) int64 shell index of each sphere (spheres of different shells never link).
        max_links: cap on links per sphere (exceeded only where connectivity needs it).

    Returns:
        (L, 2) int64 pairs with i < j, sorted lexicographically.
    """
    if len(radii) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    pairs, depth = candidate_pairs(centers, radii, shells)
    reach = radii[pairs[:, 0]] + radii[pairs[:, 1]]
    span = 1.0 - depth / reach  # |c_i - c_j| / (r_i + r_j): < 1 for an overlapping pair
    rank = _spread_ranks(pairs, depth, span, centers, 3 * max_links)
    order = np.lexsort((pairs[:, 1], pairs[:, 0], np.where(depth > 0.0, -span, span), rank))
    chosen = _capped_links(pairs, depth, order, len(radii), max_links)
    return _bridge_components(centers, radii, shells, pairs[chosen])


def _spread_ranks(
    pairs: np.ndarray, depth: np.ndarray, span: np.ndarray, centers: np.ndarray, picks: int
) -> np.ndarray:
    """(P,) int64 rank of each pair among its ends' overlaps, spread over directions (the better
    of the two ends'; ``picks`` for overlaps ranked at neither end and for non-overlapping pairs)."""
    overlapping = np.flatnonzero(depth > 0.0)
    ends = np.concatenate([pairs[overlapping, 0], pairs[overlapping, 1]])
    others = np.concatenate([pairs[overlapping, 1], pairs[overlapping, 0]])
    incident = np.concatenate([overlapping, overlapping])
    by_sphere = np.argsort(ends, kind="stable")
    offsets = np.searchsorted(ends[by_sphere], np.arange(len(centers) + 1))
    return _spread_ranks_kernel(
        offsets, incident[by_sphere], others[by_sphere], span, centers, picks, DIRECTION_SPREAD
    )


@njit(cache=True)
def _spread_ranks_kernel(offsets, incident, others, span, centers, picks, spread):
    rank = np.full(len(span), picks, dtype=np.int64)
    for i in range(len(offsets) - 1):
        start, count = offsets[i], offsets[i + 1] - offsets[i]
        directions = np.empty((count, 3))
        for k in range(count):
            d = centers[others[start + k]] - centers[i]
            directions[k] = d / max(np.sqrt(d @ d), 1e-300)
        nearest_cos = np.full(count, -1.0)
        taken = np.zeros(count, dtype=np.bool_)
        for r in range(min(count, picks)):
            best, best_score = -1, -1.0
            for k in range(count):
                if taken[k]:
                    continue
                score = span[incident[start + k]] * (0.5 * (1.0 - nearest_cos[k])) ** spread
                if score > best_score:
                    best, best_score = k, score
            taken[best] = True
            e = incident[start + best]
            rank[e] = min(rank[e], r)
            for k in range(count):
                nearest_cos[k] = max(nearest_cos[k], directions[k] @ directions[best])
    return rank


def _bridge_components(
    centers: np.ndarray, radii: np.ndarray, shells: np.ndarray, links: np.ndarray
) -> np.ndarray:
    """Join the link components within each shell by their closest pairs (by surface gap).

    The nearest-neighbour candidates connect almost every packing; groups of spheres far apart
    inside one shell (thick parts joined by a thin wall) may still be separate, and get the
    pair of spheres with the smallest gap between them as a link, repeatedly, until each shell is
    one component.
    """
    links = links.copy()
    while True:
        graph = coo_matrix(
            (np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(len(radii), len(radii))
        )
        labels = connected_components(graph, directed=False)[1]
        bridge = _closest_bridge(centers, radii, shells, labels)
        if bridge is None:
            return links[np.lexsort((links[:, 1], links[:, 0]))]
        links = np.vstack([links, bridge])


def _closest_bridge(
    centers: np.ndarray, radii: np.ndarray, shells: np.ndarray, labels: np.ndarray
) -> np.ndarray | None:
    """(1, 2) the closest pair joining a smaller component to the rest of its shell, or None."""
    for shell in np.unique(shells):
        members = np.flatnonzero(shells == shell)
        groups, sizes = np.unique(labels[members], return_counts=True)
        if len(groups) < 2:
            continue
        small = members[labels[members] == groups[np.argmin(sizes)]]
        rest = members[labels[members] != labels[small[0]]]
        distance, nearest = cKDTree(centers[rest]).query(centers[small], k=min(8, len(rest)))
        distance = np.asarray(distance).reshape(len(small), -1)
        nearest = rest[np.asarray(nearest).reshape(len(small), -1)]
        gap = distance - radii[small][:, None] - radii[nearest]
        a, b = np.unravel_index(np.argmin(gap), gap.shape)
        pair = sorted((int(small[a]), int(nearest[a, b])))
        return np.array([pair], dtype=np.int64)
    return None


def adjacency_csr(links: np.ndarray, sphere_count: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency of an undirected link list: offsets (S+1,) and sorted neighbours (2L,) int64."""
    both = np.vstack([links, links[:, ::-1]])
    order = np.lexsort((both[:, 1], both[:, 0]))
    both = both[order]
    offsets = np.zeros(sphere_count + 1, dtype=np.int64)
    np.add.at(offsets, both[:, 0] + 1, 1)
    return np.cumsum(offsets), both[:, 1].astype(np.int64)


def component_count(links: np.ndarray, sphere_count: int) -> int:
    """Number of connected components of the link graph (isolated spheres count as one each)."""
    graph = coo_matrix(
        (np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(sphere_count, sphere_count)
    )
    return int(connected_components(graph, directed=False)[0])


def laplacian_rest(centers: np.ndarray, offsets: np.ndarray, neighbors: np.ndarray) -> np.ndarray:
    """Rest Laplacian coordinates ``L_i = c_i - mean_{j in N(i)} c_j`` (Pan eq. 9–11), (S, 3) m.

    A sphere without neighbours gets L = 0.
    """
    counts = np.diff(offsets)
    sums = np.zeros_like(centers)
    np.add.at(sums, np.repeat(np.arange(len(centers)), counts), centers[neighbors])
    mean = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], centers)
    return centers - mean
