"""Choosing and refining the metaballs: cover selection, vacancy filling, merging, attraction.

Each step is a pure function over arrays (Pan et al. 2015, Sect. 4; algorithms.md Sect. 1.2–1.5).
Coverage is measured on a fixed set of interior sample points: a ball covers the points strictly
inside it, and the organ's coverage is the covered fraction of those points.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from metacut.geometry.ball_kernels import PointGrid, cover_counts, union_gap
from metacut.geometry.surface_query import SurfaceQuery


@njit(cache=True)
def _sift_down(keys, values, stamps, size, i):
    while True:
        largest = i
        for child in (2 * i + 1, 2 * i + 2):
            if child < size and (
                keys[child] > keys[largest]
                or (keys[child] == keys[largest] and values[child] < values[largest])
            ):
                largest = child
        if largest == i:
            return
        keys[i], keys[largest] = keys[largest], keys[i]
        values[i], values[largest] = values[largest], values[i]
        stamps[i], stamps[largest] = stamps[largest], stamps[i]
        i = largest


@njit(cache=True)
def select_cover(offsets, indices, covered, count):
    """Greedy maximum coverage (lazy greedy on an array max-heap; ties go to the lower index).

    Args:
        offsets, indices: CSR of the points covered by each candidate ball (int64).
        covered: (P,) bool, points already covered (updated in place).
        count: how many balls to choose.

    Returns:
        (K,) int64 indices of the chosen candidates in the order chosen, K ≤ count (fewer when
        everything is covered).
    """
    size = offsets.shape[0] - 1
    keys = np.empty(size, dtype=np.int64)
    values = np.arange(size)
    stamps = np.full(size, -1, dtype=np.int64)
    for b in range(size):
        keys[b] = 0
        for s in range(offsets[b], offsets[b + 1]):
            if not covered[indices[s]]:
                keys[b] += 1
    for i in range(size // 2 - 1, -1, -1):
        _sift_down(keys, values, stamps, size, i)
    chosen = np.empty(count, dtype=np.int64)
    n = 0
    while n < count and size > 0 and keys[0] > 0:
        b = values[0]
        if stamps[0] == n:
            chosen[n] = b
            n += 1
            for s in range(offsets[b], offsets[b + 1]):
                covered[indices[s]] = True
            size -= 1
            keys[0], values[0], stamps[0] = keys[size], values[size], stamps[size]
        else:
            gain = 0
            for s in range(offsets[b], offsets[b + 1]):
                if not covered[indices[s]]:
                    gain += 1
            keys[0] = gain
            stamps[0] = n
        _sift_down(keys, values, stamps, size, 0)
    return chosen[:n]


def gap_midpoint(c1: np.ndarray, r1: np.ndarray, c2: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Midpoint of the gap between two sphere surfaces along their centre line (Pan eq. 2).

    ``c_new = ((d + r2 - r1) / 2d) c1 + ((d + r1 - r2) / 2d) c2``, ``d = |c1 - c2|``.
    Arrays broadcast: c (..., 3), r (...,).
    """
    d = np.linalg.norm(c1 - c2, axis=-1)
    d = np.where(d > 0.0, d, 1.0)
    w1 = (d + r2 - r1) / (2.0 * d)
    w2 = (d + r1 - r2) / (2.0 * d)
    return w1[..., None] * c1 + w2[..., None] * c2


def fill_vacancies(
    centers: np.ndarray,
    radii: np.ndarray,
    query: SurfaceQuery,
    *,
    min_radius: float,
    neighbors: int = 12,
    rounds: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """Add inscribed spheres in the gaps between neighbouring spheres (Pan Alg. 1).

    For each sphere and its ``neighbors`` nearest spheres by surface gap ``|c_s - c_t| - r_s - r_t``,
    the gap midpoint (eq. 2) becomes a new sphere of radius ``D(c_new)`` if it lies inside the organ,
    outside every sphere, and ``D(c_new) >= min_radius``. New spheres take part in the next round.

    Returns:
        the new spheres only: centres (N, 3) and radii (N,), m.
    """
    all_c, all_r = centers, radii
    new_c, new_r = [np.zeros((0, 3))], [np.zeros(0)]
    for _ in range(rounds):
        if len(all_r) < 2:
            break
        k = min(neighbors + 1, len(all_r))
        tree = cKDTree(all_c)
        k_query = min(4 * k, len(all_r))
        _, nearest = tree.query(all_c, k=k_query)
        nearest = np.asarray(nearest).reshape(len(all_r), k_query)
        gaps = (
            np.linalg.norm(all_c[nearest] - all_c[:, None], axis=2)
            - all_r[nearest]
            - all_r[:, None]
        )
        gaps[nearest == np.arange(len(all_r))[:, None]] = np.inf
        pick = np.argsort(gaps, axis=1, kind="stable")[:, : k - 1]
        partner = np.take_along_axis(nearest, pick, axis=1)
        gap = np.take_along_axis(gaps, pick, axis=1)
        source = np.broadcast_to(np.arange(len(all_r))[:, None], partner.shape)
        open_pair = gap > 0.0
        s, t = source[open_pair], partner[open_pair]
        s, t = np.minimum(s, t), np.maximum(s, t)
        pairs = np.unique(np.stack([s, t], axis=1), axis=0)
        if len(pairs) == 0:
            break
        mid = gap_midpoint(
            all_c[pairs[:, 0]], all_r[pairs[:, 0]], all_c[pairs[:, 1]], all_r[pairs[:, 1]]
        )
        ok = union_gap(mid, all_c, all_r) > 0.0
        mid = mid[ok]
        ok = query.inside(mid)
        mid = mid[ok]
        r_mid = query.distance(mid)
        ok = r_mid >= min_radius
        mid, r_mid = mid[ok], r_mid[ok]
        mid, r_mid = _non_overlapping(mid, r_mid)
        if len(r_mid) == 0:
            break
        new_c.append(mid)
        new_r.append(r_mid)
        all_c, all_r = np.vstack([all_c, mid]), np.concatenate([all_r, r_mid])
    return np.vstack(new_c), np.concatenate(new_r)


def _non_overlapping(centers: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest first, keep a ball only if its centre is outside every ball kept before it."""
    order = np.lexsort((np.arange(len(radii)), -radii))
    keep = _keep_outside(centers[order], radii[order])
    return centers[order][keep], radii[order][keep]


@njit(cache=True)
def _keep_outside(centers, radii):
    keep = np.zeros(radii.shape[0], dtype=np.bool_)
    kept = np.empty(radii.shape[0], dtype=np.int64)
    n = 0
    for a in range(radii.shape[0]):
        inside = False
        for m in range(n):
            b = kept[m]
            dx = centers[a, 0] - centers[b, 0]
            dy = centers[a, 1] - centers[b, 1]
            dz = centers[a, 2] - centers[b, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < radii[b] ** 2:
                inside = True
                break
        if not inside:
            keep[a] = True
            kept[n] = a
            n += 1
    return keep


def merge_close(
    centers: np.ndarray, radii: np.ndarray, query: SurfaceQuery, *, overlap: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Merge strongly overlapping pairs (Pan eq. 3) until none is left.

    A pair with ``|c1 - c2| < overlap * min(r1, r2)`` becomes one sphere at the midpoint with
    ``r = min(max(r1, r2), D(c_mid))``. Pan uses ``overlap = 1``; on a medial packing, whose
    neighbours sit closer than their radii along the medial sheet, that merges most of the set
    away (500 → 129 spheres, coverage 0.97 → 0.76 on the SOFA liver), so the default only merges
    near-duplicates. The closest pairs (relative to the smaller radius) merge first; a sphere takes
    part in at most one merge per pass.
    """
    centers, radii = centers.copy(), radii.copy()
    while True:
        tree = cKDTree(centers)
        pairs = tree.query_pairs(r=float(radii.max()), output_type="ndarray")
        if len(pairs) == 0:
            return centers, radii
        d = np.linalg.norm(centers[pairs[:, 0]] - centers[pairs[:, 1]], axis=1)
        r_small = np.minimum(radii[pairs[:, 0]], radii[pairs[:, 1]])
        close = d < overlap * r_small
        if not close.any():
            return centers, radii
        pairs, ratio = pairs[close], (d / r_small)[close]
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0], ratio))]
        used = np.zeros(len(radii), dtype=bool)
        take = []
        for a, b in pairs:
            if not (used[a] or used[b]):
                used[a] = used[b] = True
                take.append((a, b))
        take = np.asarray(take, dtype=np.int64)
        mid = 0.5 * (centers[take[:, 0]] + centers[take[:, 1]])
        r_mid = np.minimum(np.maximum(radii[take[:, 0]], radii[take[:, 1]]), query.distance(mid))
        keep = ~used
        centers = np.vstack([centers[keep], mid])
        radii = np.concatenate([radii[keep], r_mid])


def fit_radii(centers: np.ndarray, query: SurfaceQuery) -> np.ndarray:
    """Inscribed radius at each centre, ``r = D(c)`` (Pan eq. 1: no sphere protrudes), m."""
    return query.distance(centers)


@njit(cache=True)
def _unique_cover(offsets, indices, counts):
    """Points covered by this ball and no other, per ball: (B,) int64."""
    out = np.zeros(offsets.shape[0] - 1, dtype=np.int64)
    for b in range(out.shape[0]):
        for s in range(offsets[b], offsets[b + 1]):
            if counts[indices[s]] == 1:
                out[b] += 1
    return out


@njit(cache=True)
def _drop_least_useful(offsets, indices, counts, drop_count):
    """Remove, one at a time, the ball with the fewest uniquely covered points; (B,) bool keep."""
    balls = offsets.shape[0] - 1
    keep = np.ones(balls, dtype=np.bool_)
    unique = _unique_cover(offsets, indices, counts)
    for _ in range(drop_count):
        best = -1
        for b in range(balls):
            if keep[b] and (best < 0 or unique[b] < unique[best]):
                best = b
        keep[best] = False
        for s in range(offsets[best], offsets[best + 1]):
            p = indices[s]
            counts[p] -= 1
        unique[:] = 0
        for b in range(balls):
            if keep[b]:
                for s in range(offsets[b], offsets[b + 1]):
                    if counts[indices[s]] == 1:
                        unique[b] += 1
    return keep


def top_up(
    centers: np.ndarray,
    radii: np.ndarray,
    candidate_centers: np.ndarray,
    candidate_radii: np.ndarray,
    grid: PointGrid,
    count: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Add greedily the candidates that cover most still-uncovered points until ``count`` spheres."""
    if len(radii) >= count:
        return centers, radii
    _, indices = grid.cover(centers, radii)
    covered = np.zeros(len(grid.points), dtype=bool)
    covered[indices] = True
    cand_off, cand_idx = grid.cover(candidate_centers, candidate_radii)
    chosen = select_cover(cand_off, cand_idx, covered, count - len(radii))
    return (
        np.vstack([centers, candidate_centers[chosen]]),
        np.concatenate([radii, candidate_radii[chosen]]),
    )


def trim_to_count(
    centers: np.ndarray, radii: np.ndarray, grid: PointGrid, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """Drop the spheres that add least coverage until ``count`` are left."""
    if len(radii) <= count:
        return centers, radii
    offsets, indices = grid.cover(centers, radii)
    counts = cover_counts(offsets, indices, np.arange(len(radii)), len(grid.points))
    keep = _drop_least_useful(offsets, indices, counts, len(radii) - count)
    return centers[keep], radii[keep]


def _attraction_directions(
    centers: np.ndarray, charges: np.ndarray, offsets: np.ndarray, indices: np.ndarray
) -> np.ndarray:
    """Unit Coulomb resultant ``sum_v (v - c) / |v - c|^3`` of the charges near each sphere.

    Args:
        centers: (B, 3) m. charges: (P, 3) m. offsets, indices: CSR of the charges near each ball.

    Returns:
        (B, 3) unit vectors (zero where no charge pulls).
    """
    ball = np.repeat(np.arange(len(centers)), np.diff(offsets))
    d = charges[indices] - centers[ball]
    n = np.linalg.norm(d, axis=1)
    w = np.where(n > 0.0, 1.0 / np.maximum(n, 1e-300) ** 3, 0.0)
    force = np.column_stack(
        [np.bincount(ball, weights=d[:, k] * w, minlength=len(centers)) for k in range(3)]
    )
    norm = np.linalg.norm(force, axis=1, keepdims=True)
    return np.where(norm > 0.0, force / np.maximum(norm, 1e-300), 0.0)


@njit(cache=True)
def _accept_moves(old_offsets, old_indices, new_offsets, new_indices, counts, order):
    """Accept, in the given order, each move that covers more points than it uncovers."""
    accepted = np.zeros(old_offsets.shape[0] - 1, dtype=np.bool_)
    for b in order:
        gain = 0
        for s in range(new_offsets[b], new_offsets[b + 1]):
            if counts[new_indices[s]] == 0:
                gain += 1
        for s in range(old_offsets[b], old_offsets[b + 1]):
            p = old_indices[s]
            if counts[p] == 1:
                inside_new = False
                lo, hi = new_offsets[b], new_offsets[b + 1]
                while lo < hi:
                    mid = (lo + hi) // 2
                    if new_indices[mid] < p:
                        lo = mid + 1
                    else:
                        hi = mid
                if lo < new_offsets[b + 1] and new_indices[lo] == p:
                    inside_new = True
                if not inside_new:
                    gain -= 1
        if gain > 0:
            accepted[b] = True
            for s in range(old_offsets[b], old_offsets[b + 1]):
                counts[old_indices[s]] -= 1
            for s in range(new_offsets[b], new_offsets[b + 1]):
                counts[new_indices[s]] += 1
    return accepted


def attract(
    centers: np.ndarray,
    radii: np.ndarray,
    query: SurfaceQuery,
    grid: PointGrid,
    *,
    step: float,
    reach: float,
    rounds: int = 8,
    min_radius: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Global "electrostatic" attraction toward uncovered interior (Pan eq. 4, Alg. 2).

    Every uncovered interior point is a unit positive charge; each sphere feels the Coulomb resultant
    ``F_j = sum_v (v - c_j) / |v - c_j|^3`` of the uncovered points within ``r_j + reach`` and
    proposes a move of ``step`` along it, its radius refitted to the inscribed radius there. Moves
    that cover more points than they uncover are accepted (sequentially, most-attracted first, with
    exact coverage counts), and rounds repeat until no move is accepted.

    Returns:
        the moved centres (B, 3) and radii (B,), m.
    """
    centers, radii = centers.copy(), radii.copy()
    point_count = len(grid.points)
    for _ in range(rounds):
        offsets, indices = grid.cover(centers, radii)
        counts = cover_counts(offsets, indices, np.arange(len(radii)), point_count)
        uncovered = grid.points[counts == 0]
        if len(uncovered) == 0:
            break
        near = PointGrid(uncovered, grid.cell_size)
        u_off, u_idx = near.cover(centers, radii + reach)
        pull = np.diff(u_off)
        direction = _attraction_directions(centers, near.points, u_off, u_idx)
        moving = np.flatnonzero(pull > 0)
        proposed = centers + step * direction
        proposed_r = radii.copy()
        proposed_r[moving] = query.distance(proposed[moving])
        inside = np.ones(len(radii), dtype=bool)
        inside[moving] = query.inside(proposed[moving])
        valid = inside & (proposed_r >= min_radius) & (pull > 0)
        proposed_r[~valid] = radii[~valid]
        proposed[~valid] = centers[~valid]
        new_off, new_idx = grid.cover(proposed, proposed_r)
        order = np.flatnonzero(valid)
        order = order[np.lexsort((order, -pull[order]))]
        accepted = _accept_moves(offsets, indices, new_off, new_idx, counts, order)
        if not accepted.any():
            break
        centers[accepted], radii[accepted] = proposed[accepted], proposed_r[accepted]
    return centers, radii
