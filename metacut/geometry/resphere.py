"""A group of meshfree nodes back to spheres, in rest coordinates (after a scalpel stroke).

When the blade lifts, each connected group of nodes (one piece, one side of the cut) is turned
back into spheres (algorithms.md Sect. 5). The group's boundary is given as samples with inward
unit normals: the organ's surface, the cut (swept) surface and the interface with the old spheres
(:func:`boundary_samples_from_triangles`, :func:`boundary_samples_from_nodes`). Then
:func:`nodes_to_spheres`:

1. **medial balls** by the shrinking-ball method (Ma, Bae & Choi 2012): from a boundary sample
   ``b`` with inward normal ``m`` the ball ``c = b + r m`` starts at ``r = max_radius`` and, while
   the boundary sample ``q`` nearest to ``c`` lies strictly inside, shrinks to the ball tangent at
   ``b`` through ``q``: ``r = |q - b|^2 / (2 m . (q - b))``. Starting at ``max_radius`` (not at
   infinity) gives, where the medial ball is larger, the ``max_radius`` ball tangent at ``b``:
   capped balls that hug the boundary instead of capped balls on the medial axis, which leave the
   layer near the boundary uncovered. The balls are shrunk only from the samples that are some
   node's nearest sample (about one per boundary node, a third to a fifth of the samples at
   s / 2; the others give near-copies of the same balls, and cost 2-3x the time). Balls whose
   centre is not within ``spacing`` of a node (not inside the group) or whose radius is not above
   ``min_radius`` are dropped;
2. **down-sampling**, greedy and deterministic: candidates largest first (ties by sample order);
   a candidate is skipped if its centre lies within ``center_spacing * r`` of an already chosen
   centre of radius ``r`` (a Poisson-disk sampling with spacing proportional to the local radius);
3. **radius** ``r = clip(D(c), min_radius, max_radius)``, ``D(c)`` the distance from the centre to
   the nearest boundary sample;
4. **middle layer**: each node not strictly inside a ball yet (grown by ``cover_margin``),
   largest clearance ``D(X)`` first, gets the largest of a few balls that contain it
   (:func:`_middle_layer`): centred on it, tangent at its nearest sample, or moved off a sharp
   edge along the way out of the boundary; radii again ``clip(D(c), min_radius, max_radius)``.
   Every node ends up strictly inside a ball so grown;
5. **masses**: each node goes to the ball of least power ``|X - c|^2 - r^2`` among those that
   contain it so grown (lowest index on ties); a sphere's mass is the sum of its nodes' masses
   (``numpy.bincount``, in node order), so the total is conserved to rounding; spheres left with
   no node are dropped.

A ball reaches past the sampled surface only between samples (by ``sqrt(r^2 + g^2) - r``, ``g``
the gap to the nearest sample: at most 0.11 s for samples s / 2 apart) and where its radius is
floored. Parts of the boundary that are not sampled (e.g. an interface with old spheres the caller
did not pass) are not seen: balls grow through them up to ``max_radius``. An empty group or an
empty boundary is refused (:class:`~metacut.errors.BuildError`); a single node gives one sphere.

The kernels work on uniform-grid bucket indices of the samples (cell ``max(2 s, max_radius /
2)``) and of the nodes (cell s); every query is exact (ring search with cell pruning, then the
squared-distance comparison), so results do not depend on the grid. They run serially: a call
takes a few milliseconds, and on the 2-core target a ``prange`` loop waits for a busy core
(a 0.6 ms query pass took 14 ms with the other core loaded) and compiles 1.5x longer.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from metacut.errors import BuildError

#: Samples closer than this fraction of the spacing to the tangent point count as the same point
#: in the shrinking-ball iteration (duplicates on shared triangle edges, node-derived samples).
COINCIDENT_FRACTION = 1e-6


class NodeSpheres(NamedTuple):
    """Spheres that replace a node group, in rest coordinates."""

    sphere_centers: np.ndarray  #: (M, 3) float64, m
    sphere_radii: np.ndarray  #: (M,) float64, m
    sphere_masses: np.ndarray  #: (M,) float64, kg; sum = sum of the node masses
    node_sphere: np.ndarray  #: (N,) int64, the sphere each node's mass went to


class _PointGrid(NamedTuple):
    """Points bucketed in a uniform grid; ``points`` are sorted by cell."""

    points: np.ndarray  # (P, 3) float64, sorted by cell
    order: np.ndarray  # (P,) int64, input index of each sorted point
    cell_start: np.ndarray  # (C + 1,) int64
    lower: np.ndarray  # (3,) float64, corner of cell (0, 0, 0)
    shape: np.ndarray  # (3,) int64
    cell_size: float


def _point_grid(points: np.ndarray, cell_size: float) -> _PointGrid:
    lower = points.min(axis=0)
    shape = np.floor((points.max(axis=0) - lower) / cell_size).astype(np.int64) + 1
    ijk = np.minimum(np.floor((points - lower) / cell_size).astype(np.int64), shape - 1)
    cells = (ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]
    order = np.argsort(cells, kind="stable").astype(np.int64)
    cell_start = np.zeros(int(np.prod(shape)) + 1, dtype=np.int64)
    np.cumsum(np.bincount(cells, minlength=len(cell_start) - 1), out=cell_start[1:])
    return _PointGrid(
        np.ascontiguousarray(points[order]), order, cell_start, lower, shape, float(cell_size)
    )


# --------------------------------------------------------------------------------------------
# numba kernels


@njit(cache=True)
def _nearest(grid, q, max_dist, skip, skip_d2):
    """Nearest grid point strictly closer than ``max_dist`` to ``q``, ignoring points within
    ``sqrt(skip_d2)`` of ``skip`` (pass ``skip_d2 < 0`` to ignore none).

    Returns (sorted index or -1, squared distance). Ring search over the cells that overlap the
    bounding box of the ball (q, max_dist): ring k holds the cells at Chebyshev distance k from
    q's cell, all at least (k - 1) h from q, so the search ends once the best is within (k h).
    """
    pts = grid.points
    h = grid.cell_size
    sx, sy, sz = grid.shape[0], grid.shape[1], grid.shape[2]
    q0, q1, q2 = q[0], q[1], q[2]
    g0, g1, g2 = grid.lower[0], grid.lower[1], grid.lower[2]
    c0 = int(np.floor((q0 - g0) / h))
    c1 = int(np.floor((q1 - g1) / h))
    c2 = int(np.floor((q2 - g2) / h))
    lo0 = max(int(np.floor((q0 - max_dist - g0) / h)), 0)
    lo1 = max(int(np.floor((q1 - max_dist - g1) / h)), 0)
    lo2 = max(int(np.floor((q2 - max_dist - g2) / h)), 0)
    hi0 = min(int(np.floor((q0 + max_dist - g0) / h)), sx - 1)
    hi1 = min(int(np.floor((q1 + max_dist - g1) / h)), sy - 1)
    hi2 = min(int(np.floor((q2 + max_dist - g2) / h)), sz - 1)
    best = -1
    best_d2 = max_dist * max_dist
    if lo0 > hi0 or lo1 > hi1 or lo2 > hi2:
        return best, best_d2
    k_max = max(max(c0 - lo0, hi0 - c0), max(c1 - lo1, hi1 - c1))
    k_max = max(k_max, max(c2 - lo2, hi2 - c2))
    s0, s1, s2 = skip[0], skip[1], skip[2]
    for k in range(k_max + 1):
        for i in range(max(c0 - k, lo0), min(c0 + k, hi0) + 1):
            side_i = i == c0 - k or i == c0 + k
            gap0 = max(max(g0 + i * h - q0, q0 - (g0 + (i + 1) * h)), 0.0)
            for j in range(max(c1 - k, lo1), min(c1 + k, hi1) + 1):
                full = side_i or j == c1 - k or j == c1 + k
                step = 1 if (full or k == 0) else 2 * k
                gap1 = max(max(g1 + j * h - q1, q1 - (g1 + (j + 1) * h)), 0.0)
                for kk in range(c2 - k, c2 + k + 1, step):
                    if kk < lo2 or kk > hi2:
                        continue
                    gap2 = max(max(g2 + kk * h - q2, q2 - (g2 + (kk + 1) * h)), 0.0)
                    if gap0 * gap0 + gap1 * gap1 + gap2 * gap2 >= best_d2:
                        continue  # the whole cell is no closer than the best so far
                    cell = (i * sy + j) * sz + kk
                    for p in range(grid.cell_start[cell], grid.cell_start[cell + 1]):
                        dx = pts[p, 0] - q0
                        dy = pts[p, 1] - q1
                        dz = pts[p, 2] - q2
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 < best_d2:
                            if skip_d2 >= 0.0:
                                ex = pts[p, 0] - s0
                                ey = pts[p, 1] - s1
                                ez = pts[p, 2] - s2
                                if ex * ex + ey * ey + ez * ez <= skip_d2:
                                    continue
                            best = p
                            best_d2 = d2
        if best >= 0 and best_d2 <= (k * h) * (k * h):
            break
    return best, best_d2


@njit(cache=True)
def _shrink_ball(grid, b, m, r_start, r_stop, skip_d2):
    """Shrinking ball tangent at ``b`` with inward unit normal ``m`` (Ma, Bae & Choi 2012).

    Returns (centre (3,), radius); stops early (radius < r_stop) where the ball collapses.
    """
    r = r_start
    c = b + r * m
    for _ in range(200):
        c = b + r * m
        j, _d2 = _nearest(grid, c, r, b, skip_d2)
        if j < 0:
            break
        dq = grid.points[j] - b
        denom = 2.0 * (m[0] * dq[0] + m[1] * dq[1] + m[2] * dq[2])
        if denom <= 0.0:
            break  # q on the sphere's tangent plane: inside only by rounding
        r_new = (dq[0] * dq[0] + dq[1] * dq[1] + dq[2] * dq[2]) / denom
        if r_new >= r:
            break  # q on the sphere: inside only by rounding
        r = r_new
        c = b + r * m
        if r < r_stop:
            break
    return c, r


@njit(cache=True)
def _shrink_all(grid, normals, sources, r_start, r_stop, skip_d2, centers_out, radii_out):
    """Shrinking balls from the sorted grid points ``sources``."""
    for a in range(sources.shape[0]):
        i = sources[a]
        c, r = _shrink_ball(grid, grid.points[i], normals[i], r_start, r_stop, skip_d2)
        centers_out[a] = c
        radii_out[a] = r


@njit(cache=True)
def _nearest_all(grid, queries, max_dist, index_out, dist_out):
    """Nearest grid point (sorted index, -1 if none closer than max_dist) and its distance
    (max_dist if none) for each query."""
    none = np.zeros(3)
    for a in range(queries.shape[0]):
        j, d2 = _nearest(grid, queries[a], max_dist, none, -1.0)
        index_out[a] = j
        dist_out[a] = np.sqrt(d2) if j >= 0 else max_dist


@njit(cache=True)
def _select_spread(centers, radii, center_spacing, cell_size):
    """Greedy pick over candidates sorted largest first: skip a candidate whose centre lies within
    ``center_spacing * r`` of a chosen centre of radius r (r >= the candidate's). (C,) bool."""
    n = centers.shape[0]
    chosen = np.zeros(n, dtype=np.bool_)
    if n == 0:
        return chosen
    lower = np.empty(3)
    shape = np.empty(3, dtype=np.int64)
    for d in range(3):
        lower[d] = centers[:, d].min()
        shape[d] = int((centers[:, d].max() - lower[d]) / cell_size) + 1
    head = -np.ones(shape[0] * shape[1] * shape[2], dtype=np.int64)
    nxt = -np.ones(n, dtype=np.int64)
    reach = int(np.ceil(center_spacing * radii[0] / cell_size))
    for a in range(n):
        c = centers[a]
        ci = int((c[0] - lower[0]) / cell_size)
        cj = int((c[1] - lower[1]) / cell_size)
        ck = int((c[2] - lower[2]) / cell_size)
        near = False
        for i in range(max(ci - reach, 0), min(ci + reach, shape[0] - 1) + 1):
            for j in range(max(cj - reach, 0), min(cj + reach, shape[1] - 1) + 1):
                for k in range(max(ck - reach, 0), min(ck + reach, shape[2] - 1) + 1):
                    b = head[(i * shape[1] + j) * shape[2] + k]
                    while b >= 0 and not near:
                        dx = centers[b, 0] - c[0]
                        dy = centers[b, 1] - c[1]
                        dz = centers[b, 2] - c[2]
                        s = center_spacing * radii[b]
                        near = dx * dx + dy * dy + dz * dz < s * s
                        b = nxt[b]
        if not near:
            chosen[a] = True
            cell = (ci * shape[1] + cj) * shape[2] + ck
            nxt[a] = head[cell]
            head[cell] = a
    return chosen


@njit(cache=True)
def _mark_inside(nodes, c, r, flags):
    """Set flags[p] for the grid points strictly inside ball (c, r) (r may include a margin)."""
    pts = nodes.points
    h = nodes.cell_size
    r2 = r * r
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    for d in range(3):
        lo[d] = max(int(np.floor((c[d] - r - nodes.lower[d]) / h)), 0)
        hi[d] = min(int(np.floor((c[d] + r - nodes.lower[d]) / h)), nodes.shape[d] - 1)
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            for k in range(lo[2], hi[2] + 1):
                cell = (i * nodes.shape[1] + j) * nodes.shape[2] + k
                for p in range(nodes.cell_start[cell], nodes.cell_start[cell + 1]):
                    dx = pts[p, 0] - c[0]
                    dy = pts[p, 1] - c[1]
                    dz = pts[p, 2] - c[2]
                    if dx * dx + dy * dy + dz * dz < r2:
                        flags[p] = True


@njit(cache=True)
def _ball_radius(boundary, c, min_radius, max_radius):
    none = np.zeros(3)
    j, d2 = _nearest(boundary, c, max_radius, none, -1.0)
    d = np.sqrt(d2) if j >= 0 else max_radius
    return min(max(d, min_radius), max_radius)


@njit(cache=True)
def _away_direction(boundary, x, rho):
    """Unit mean of ``(x - q) / |x - q|`` over the samples q within ``rho`` of x: the way out of
    the nearby boundary (the normal at a face, the bisector at an edge). Zero if undefined."""
    pts = boundary.points
    h = boundary.cell_size
    ux = uy = uz = 0.0
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    for d in range(3):
        lo[d] = max(int(np.floor((x[d] - rho - boundary.lower[d]) / h)), 0)
        hi[d] = min(int(np.floor((x[d] + rho - boundary.lower[d]) / h)), boundary.shape[d] - 1)
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            for k in range(lo[2], hi[2] + 1):
                cell = (i * boundary.shape[1] + j) * boundary.shape[2] + k
                for p in range(boundary.cell_start[cell], boundary.cell_start[cell + 1]):
                    ex = x[0] - pts[p, 0]
                    ey = x[1] - pts[p, 1]
                    ez = x[2] - pts[p, 2]
                    length = np.sqrt(ex * ex + ey * ey + ez * ez)
                    if 0.0 < length < rho:
                        ux += ex / length
                        uy += ey / length
                        uz += ez / length
    u = np.zeros(3)
    norm = np.sqrt(ux * ux + uy * uy + uz * uz)
    if norm >= 1e-6:
        u[0], u[1], u[2] = ux / norm, uy / norm, uz / norm
    return u


@njit(cache=True)
def _near_triangles(tri, lower, upper):
    """(T,) bool triangles (T, 3, 3) whose bounding box meets the box ``lower``..``upper``."""
    near = np.zeros(tri.shape[0], dtype=np.bool_)
    for t in range(tri.shape[0]):
        inside = True
        for d in range(3):
            low = min(tri[t, 0, d], tri[t, 1, d], tri[t, 2, d])
            high = max(tri[t, 0, d], tri[t, 1, d], tri[t, 2, d])
            if low > upper[d] or high < lower[d]:
                inside = False
        near[t] = inside
    return near


@njit(cache=True)
def _lattice_samples(tri, counts):
    """Samples of each triangle (T, 3, 3) on its barycentric lattice: ``(a / k1, b / k3)``
    along the edges from corner 0 (``a / k1 + b / k3 <= 1``), plus the inner samples of the
    third edge (``k2`` steps), with ``counts`` (T, 3) int64 ``(k1, k2, k3)``. Returns (K, 3)
    points, m, and (K,) int64 the triangle of each."""
    total = 0
    for t in range(tri.shape[0]):
        k1, k2, k3 = counts[t, 0], counts[t, 1], counts[t, 2]
        for a in range(k1 + 1):
            for b in range(k3 + 1):
                if a / k1 + b / k3 <= 1.0 + 1e-12:
                    total += 1
        total += k2 - 1
    points = np.empty((total, 3))
    owner = np.empty(total, dtype=np.int64)
    n = 0
    for t in range(tri.shape[0]):
        k1, k2, k3 = counts[t, 0], counts[t, 1], counts[t, 2]
        for a in range(k1 + 1 + k2 - 1):
            for b in range(k3 + 1 if a <= k1 else 1):
                if a <= k1:
                    u, v = a / k1, b / k3
                    if u + v > 1.0 + 1e-12:
                        continue
                else:
                    v = (a - k1) / k2
                    u = 1.0 - v
                w = 1.0 - (u + v)
                for d in range(3):
                    points[n, d] = w * tri[t, 0, d] + u * tri[t, 1, d] + v * tri[t, 2, d]
                owner[n] = t
                n += 1
    return points, owner


@njit(cache=True)
def _toward_nodes(nodes, points, reach, out):
    """Unit mean direction from each point to the nodes within ``reach`` (zero if none)."""
    for a in range(points.shape[0]):
        out[a] = -_away_direction(nodes, points[a], reach)


@njit(cache=True)
def _inside(x, c, r):
    e = x - c
    return e[0] * e[0] + e[1] * e[1] + e[2] * e[2] < r * r


@njit(cache=True)
def _middle_layer(
    boundary,
    nodes,
    clearance,
    nearest,
    centers,
    radii,
    count,
    spacing,
    min_radius,
    max_radius,
    skip_d2,
    margin,
):
    """Add balls (in place, after the first ``count``) until every node is strictly inside one
    grown by ``margin`` (m).

    ``clearance``/``nearest``: each sorted node's distance to the boundary (capped at max_radius)
    and its nearest boundary sample (sorted index, -1 if none within max_radius). For a node not
    yet covered, the largest of these balls that contains it is added: centred on the node; the
    shrinking ball tangent at its nearest sample in the direction of the node; balls centred on
    the line from the node along :func:`_away_direction` (steps 0.5-3 clearances, the node
    within 0.9 radius; what reaches into a sharp edge, where the tangent ball collapses).
    Returns the new sphere count.
    """
    n = nodes.points.shape[0]
    covered = np.zeros(n, dtype=np.bool_)
    for s in range(count):
        _mark_inside(nodes, centers[s], radii[s] + margin, covered)
    order = np.argsort(-clearance, kind="mergesort")
    for a in order:
        if covered[a]:
            continue
        x = nodes.points[a]
        d = clearance[a]
        best_c = x.copy()
        best_r = _ball_radius(boundary, x, min_radius, max_radius)
        if nearest[a] >= 0 and d > 1e-3 * min_radius:
            b = boundary.points[nearest[a]]
            c, _r = _shrink_ball(boundary, b, (x - b) / d, max_radius, min_radius, skip_d2)
            r = _ball_radius(boundary, c, min_radius, max_radius)
            if r > best_r and _inside(x, c, r):
                best_c, best_r = c, r
            u = _away_direction(boundary, x, d + 0.5 * spacing)
            if u[0] != 0.0 or u[1] != 0.0 or u[2] != 0.0:
                for f in (0.5, 1.0, 1.5, 2.0, 3.0):
                    c = x + (f * d) * u
                    r = _ball_radius(boundary, c, min_radius, max_radius)
                    if r > best_r and f * d < 0.9 * r:
                        best_c, best_r = c, r
        centers[count] = best_c
        radii[count] = best_r
        count += 1
        _mark_inside(nodes, best_c, best_r + margin, covered)
    return count


@njit(cache=True)
def _power_owner(nodes, centers, radii, margin):
    """Sorted-node owner: least power ``|X - c|^2 - r^2`` among the balls that strictly
    contain the node when grown by ``margin`` (first on ties); -1 where none does."""
    n = nodes.points.shape[0]
    owner = -np.ones(n, dtype=np.int64)
    best = np.full(n, np.inf)
    pts = nodes.points
    h = nodes.cell_size
    for s in range(centers.shape[0]):
        c = centers[s]
        r2 = radii[s] * radii[s]
        reach = radii[s] + margin
        reach2 = reach * reach
        lo = np.empty(3, dtype=np.int64)
        hi = np.empty(3, dtype=np.int64)
        for d in range(3):
            lo[d] = max(int(np.floor((c[d] - reach - nodes.lower[d]) / h)), 0)
            hi[d] = min(int(np.floor((c[d] + reach - nodes.lower[d]) / h)), nodes.shape[d] - 1)
        for i in range(lo[0], hi[0] + 1):
            for j in range(lo[1], hi[1] + 1):
                for k in range(lo[2], hi[2] + 1):
                    cell = (i * nodes.shape[1] + j) * nodes.shape[2] + k
                    for p in range(nodes.cell_start[cell], nodes.cell_start[cell + 1]):
                        dx = pts[p, 0] - c[0]
                        dy = pts[p, 1] - c[1]
                        dz = pts[p, 2] - c[2]
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 < reach2 and d2 - r2 < best[p]:
                            best[p] = d2 - r2
                            owner[p] = s
    return owner


# --------------------------------------------------------------------------------------------
# validation


def _points_array(name: str, value: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(value, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise BuildError(f"{name}: expected shape (K, 3), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise BuildError(f"{name}: expected finite coordinates, got a NaN or infinity")
    return array


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0.0):
        raise BuildError(f"{name}: expected a finite length > 0 m, got {value}")
    return value


# --------------------------------------------------------------------------------------------
# public functions


def nodes_to_spheres(
    node_rest: np.ndarray,
    node_masses: np.ndarray,
    spacing: float,
    boundary_points: np.ndarray,
    boundary_normals: np.ndarray,
    *,
    max_radius: float,
    min_radius: float | None = None,
    center_spacing: float = 0.5,
    cover_margin: float = 0.0,
) -> NodeSpheres:
    """Spheres that replace one connected group of nodes (module docstring for the method).

    Args:
        node_rest: (N, 3) float64 rest positions of the group's nodes, m (N >= 1).
        node_masses: (N,) float64 node masses, kg (>= 0).
        spacing: lattice spacing s of the nodes, m.
        boundary_points: (B, 3) float64 samples of the group's boundary, m (B >= 1), at about
            s / 2 apart.
        boundary_normals: (B, 3) float64 unit normals at the samples, pointing into the group.
        max_radius: largest sphere radius, m.
        min_radius: smallest sphere radius, m; default s / 2.
        center_spacing: a medial candidate is skipped within ``center_spacing * r`` of a chosen
            centre of radius r (0.5: 5 nodes per sphere on a 1 cm slab, max_radius 5 mm; 1.0:
            6 per sphere, 2 % less of the volume covered).
        cover_margin: a node within ``cover_margin`` (m, >= 0) of a ball counts as covered by
            it (steps 4 and 5): with s / 2 the middle layer leaves out the balls of about one
            spacing that only reach the group's outermost nodes.

    Returns:
        :class:`NodeSpheres`: medial spheres first (largest first), then the middle layer.
        Every node lies strictly inside its own sphere grown by ``cover_margin``.

    Raises:
        BuildError (a ValueError): empty group or boundary, bad shapes, non-finite values,
        non-unit normals, non-positive lengths, ``min_radius > max_radius``.
    """
    nodes_xyz = _points_array("node_rest", node_rest)
    if len(nodes_xyz) == 0:
        raise BuildError("node_rest: expected at least one node, got an empty group")
    masses = np.ascontiguousarray(node_masses, dtype=np.float64)
    if masses.shape != (len(nodes_xyz),):
        raise BuildError(
            f"node_masses: expected shape ({len(nodes_xyz)},) like node_rest, got {masses.shape}"
        )
    if not np.all(np.isfinite(masses) & (masses >= 0.0)):
        raise BuildError("node_masses: expected finite masses >= 0 kg, got a negative or NaN one")
    spacing = _positive("spacing", spacing)
    max_radius = _positive("max_radius", max_radius)
    min_radius = 0.5 * spacing if min_radius is None else _positive("min_radius", min_radius)
    if min_radius > max_radius:
        raise BuildError(f"min_radius: expected <= max_radius = {max_radius} m, got {min_radius} m")
    if not (np.isfinite(center_spacing) and center_spacing > 0.0):
        raise BuildError(f"center_spacing: expected a number > 0, got {center_spacing}")
    if not (np.isfinite(cover_margin) and cover_margin >= 0.0):
        raise BuildError(f"cover_margin: expected a length >= 0 m, got {cover_margin}")
    points = _points_array("boundary_points", boundary_points)
    if len(points) == 0:
        raise BuildError(
            "boundary_points: expected at least one boundary sample, got none "
            "(sample the group's surfaces with boundary_samples_from_triangles/_from_nodes)"
        )
    normals = _points_array("boundary_normals", boundary_normals)
    if normals.shape != points.shape:
        raise BuildError(
            f"boundary_normals: expected shape {points.shape} like boundary_points, "
            f"got {normals.shape}"
        )
    length = np.linalg.norm(normals, axis=1)
    if np.any(np.abs(length - 1.0) > 1e-6):
        bad = float(length[np.argmax(np.abs(length - 1.0))])
        raise BuildError(f"boundary_normals: expected unit vectors, got one of length {bad}")

    nodes = _point_grid(nodes_xyz, spacing)
    # samples farther than 2 max_radius + s from every node touch no ball that can be kept
    reach = 2.0 * max_radius + spacing
    near_node = np.empty(len(points), dtype=np.int64)
    _nearest_all(nodes, points, reach, near_node, np.empty(len(points)))
    near = near_node >= 0
    if not np.any(near):
        raise BuildError(
            f"boundary_points: expected samples within 2 max_radius + spacing = {reach} m of the "
            "nodes, got none that near"
        )
    if not np.all(near):
        points, normals = points[near], normals[near]
    boundary = _point_grid(points, max(2.0 * spacing, 0.5 * max_radius))
    skip_d2 = (COINCIDENT_FRACTION * spacing) ** 2

    # node clearances and their nearest samples (the feet of the nodes)
    nearest = np.empty(len(nodes_xyz), dtype=np.int64)
    clearance = np.empty(len(nodes_xyz))
    _nearest_all(boundary, nodes.points, max_radius, nearest, clearance)

    # 1. medial (shrinking) balls, kept where the centre is inside the group
    sources = np.unique(nearest[nearest >= 0])
    cand_c = np.empty((len(sources), 3))
    cand_r = np.empty(len(sources))
    _shrink_all(
        boundary, normals[boundary.order], sources, max_radius, min_radius, skip_d2, cand_c, cand_r
    )
    near_node = np.empty(len(sources), dtype=np.int64)
    node_dist = np.empty(len(sources))
    _nearest_all(nodes, cand_c, spacing, near_node, node_dist)
    keep = np.flatnonzero((cand_r > (1.0 + 1e-9) * min_radius) & (near_node >= 0))
    keep = keep[np.lexsort((boundary.order[sources[keep]], -cand_r[keep]))]
    cand_c = np.ascontiguousarray(cand_c[keep])
    cand_r = cand_r[keep]

    # 2. greedy, largest first, spacing proportional to radius
    if len(cand_r):
        cell = max(center_spacing * float(cand_r[0]), 0.5 * spacing)
        cand_c = cand_c[_select_spread(cand_c, cand_r, center_spacing, cell)]

    # 3. radii = clipped distance to the nearest boundary sample
    count = len(cand_c)
    centers = np.empty((count + len(nodes_xyz), 3))
    radii = np.empty(count + len(nodes_xyz))
    centers[:count] = cand_c
    hit = np.empty(count, dtype=np.int64)
    _nearest_all(boundary, centers[:count], max_radius, hit, radii[:count])
    np.clip(radii[:count], min_radius, max_radius, out=radii[:count])

    # 4. middle layer
    count = _middle_layer(
        boundary,
        nodes,
        clearance,
        nearest,
        centers,
        radii,
        count,
        spacing,
        min_radius,
        max_radius,
        skip_d2,
        cover_margin,
    )
    centers, radii = centers[:count], radii[:count]

    # 5. power-cell owners, masses, spheres without nodes dropped
    owner_sorted = _power_owner(nodes, centers, radii, cover_margin)
    if np.any(owner_sorted < 0):  # cannot happen: the middle layer covers every node
        raise AssertionError("nodes_to_spheres: a node is inside no sphere")
    owner = np.empty(len(nodes_xyz), dtype=np.int64)
    owner[nodes.order] = owner_sorted
    used = np.zeros(count, dtype=bool)
    used[owner] = True
    renumber = np.cumsum(used) - 1
    owner = renumber[owner].astype(np.int64)
    sphere_masses = np.bincount(owner, weights=masses, minlength=int(used.sum()))
    return NodeSpheres(
        np.ascontiguousarray(centers[used]), radii[used].copy(), sphere_masses, owner
    )


def boundary_samples_from_nodes(
    node_rest: np.ndarray,
    spacing: float,
    *,
    reach: float = 2.0,
    threshold: float = 0.25,
    offset: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boundary samples at the group's nodes with a one-sided neighbourhood.

    Node i is on the boundary when ``|sum_j (X_j - X_i)| / sum_j |X_j - X_i| > threshold`` over
    the other nodes within ``reach * spacing``; its inward normal is the direction of
    ``sum_j (X_j - X_i)``, and its sample is moved ``offset * spacing`` outwards, onto the face of
    its lattice cell (where surface samples of the same boundary lie). On a full lattice with
    reach 2 s the ratio is 0.33 at a flat face, 0.49 at an edge, 0.61 at a corner and 0.04 one
    layer in, hence the default 0.25 (the continuum half-ball value is exactly 0.5, so a 0.5
    threshold misses flat faces). Nodes with no neighbour are skipped (no direction).

    Args:
        node_rest: (N, 3) float64, m.
        spacing: lattice spacing s, m.

    Returns:
        points (K, 3) float64 m, inward unit normals (K, 3), node indices (K,) int64.
    """
    xyz = _points_array("node_rest", node_rest)
    spacing = _positive("spacing", spacing)
    n = len(xyz)
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    pairs = cKDTree(xyz).query_pairs(r=reach * spacing * (1.0 + 1e-9), output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    e = xyz[j] - xyz[i]
    length = np.linalg.norm(e, axis=1)
    total = np.zeros((n, 3))
    for d in range(3):
        total[:, d] = np.bincount(i, weights=e[:, d], minlength=n) - np.bincount(
            j, weights=e[:, d], minlength=n
        )
    reach_sum = np.bincount(i, weights=length, minlength=n) + np.bincount(
        j, weights=length, minlength=n
    )
    norm = np.linalg.norm(total, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        side = np.flatnonzero((reach_sum > 0.0) & (norm > threshold * reach_sum))
    normals = total[side] / norm[side, None]
    return xyz[side] - offset * spacing * normals, normals, side.astype(np.int64)


def boundary_samples_from_triangles(
    triangles: np.ndarray,
    node_rest: np.ndarray,
    spacing: float,
    *,
    sample_spacing: float | None = None,
    max_distance: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Samples of triangles (cut surface, organ surface) near the group, normals toward it.

    Each triangle is sampled on a barycentric lattice with ``k = ceil(longest edge /
    sample_spacing)`` steps per edge; samples farther than ``max_distance`` from every node are
    dropped; each normal is the triangle's, turned toward the nodes within ``max_distance``
    (the mean of the unit directions to them). Samples shared by triangles (edges, vertices) are
    merged, their oriented normals averaged. Degenerate triangles are skipped.

    Args:
        triangles: (T, 3, 3) float64 corner positions, m.
        node_rest: (N, 3) float64 the group's nodes, m.
        spacing: lattice spacing s, m.
        sample_spacing: default s / 2, m.
        max_distance: default s, m.

    Returns:
        points (K, 3) float64 m and inward unit normals (K, 3), sorted by position.
    """
    tri = np.ascontiguousarray(triangles, dtype=np.float64)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3):
        raise BuildError(f"triangles: expected shape (T, 3, 3), got {tri.shape}")
    if not np.all(np.isfinite(tri)):
        raise BuildError("triangles: expected finite coordinates, got a NaN or infinity")
    xyz = _points_array("node_rest", node_rest)
    spacing = _positive("spacing", spacing)
    step = 0.5 * spacing if sample_spacing is None else _positive("sample_spacing", sample_spacing)
    reach = spacing if max_distance is None else _positive("max_distance", max_distance)
    empty = (np.zeros((0, 3)), np.zeros((0, 3)))
    if len(tri) == 0 or len(xyz) == 0:
        return empty
    # only triangles whose bounding box comes within reach of the group's can give samples
    tri = tri[_near_triangles(tri, xyz.min(axis=0) - reach, xyz.max(axis=0) + reach)]
    if len(tri) == 0:
        return empty
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(normal, axis=1)
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    ok = area2 > 1e-12 * edges**2
    tri, normal = tri[ok], normal[ok] / area2[ok, None]
    # the corner opposite the longest edge (the widest angle) and its two edges span a lattice
    # of about ``step`` along each edge; the longest edge gets its own row of samples
    corner = np.argmax(np.linalg.norm(np.roll(tri, 1, axis=1) - np.roll(tri, 2, axis=1), axis=2), 1)
    tri = tri[np.arange(len(tri))[:, None], (corner[:, None] + np.arange(3)) % 3]
    counts = np.maximum(np.ceil(np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2) / step), 1)
    counts = counts.astype(np.int64)  # (T, 3): steps along edges 01, 12, 20
    points, owner = _lattice_samples(np.ascontiguousarray(tri), np.ascontiguousarray(counts))
    normals = normal[owner]
    toward = np.zeros_like(points)
    _toward_nodes(_point_grid(xyz, spacing), points, reach, toward)
    close = np.any(toward != 0.0, axis=1)
    sign = np.where(np.einsum("kd,kd->k", toward, normals) < 0.0, -1.0, 1.0)
    points, normals = points[close], normals[close] * sign[close, None]
    if len(points) == 0:
        return empty
    keys = np.round(points / (COINCIDENT_FRACTION * spacing)).astype(np.int64)
    order = np.lexsort((keys[:, 2], keys[:, 1], keys[:, 0]))
    keys = keys[order]
    start = np.flatnonzero(np.r_[True, np.any(keys[1:] != keys[:-1], axis=1)])
    summed = np.add.reduceat(normals[order], start, axis=0)
    first = order[start]
    length = np.linalg.norm(summed, axis=1)
    flat = length < 1e-6  # opposite normals (a two-sided sheet): keep the first one
    summed[flat] = normals[first[flat]]
    length[flat] = 1.0
    return np.ascontiguousarray(points[first]), summed / length[:, None]


def links_between(
    sphere_centers: np.ndarray,
    sphere_radii: np.ndarray,
    new_spheres: np.ndarray,
    blocked: Callable[[np.ndarray, np.ndarray], np.ndarray] | None,
) -> np.ndarray:
    """Candidate links of the new spheres: the overlapping pairs (``|c_i - c_j| < r_i + r_j``)
    with at least one new end (new-new and new-old), without those ``blocked`` rejects.

    Args:
        sphere_centers: (S, 3) float64 centres of all spheres, old and new, m.
        sphere_radii: (S,) float64, m.
        new_spheres: (M,) int64 indices of the new spheres into the arrays above.
        blocked: ``blocked(starts (P, 3), ends (P, 3)) -> (P,) bool``, True where the segment
            between two centres must not be linked (e.g. it crosses the swept surface); None
            blocks nothing.

    Returns:
        (P, 2) int64 pairs ``i < j``, sorted; old-old pairs are never returned.
    """
    centers = _points_array("sphere_centers", sphere_centers)
    radii = np.ascontiguousarray(sphere_radii, dtype=np.float64)
    if radii.shape != (len(centers),):
        raise BuildError(f"sphere_radii: expected shape ({len(centers)},), got {radii.shape}")
    new = np.asarray(new_spheres)
    if new.ndim != 1 or (len(new) and not np.issubdtype(new.dtype, np.integer)):
        raise BuildError(f"new_spheres: expected a 1-D integer index array, got {new.dtype}")
    new = new.astype(np.int64)
    if len(new) and (new.min() < 0 or new.max() >= len(centers)):
        raise BuildError(
            f"new_spheres: expected indices in [0, {len(centers)}), got {new.min()}..{new.max()}"
        )
    if len(new) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    new = np.unique(new)
    is_new = np.zeros(len(centers), dtype=bool)
    is_new[new] = True
    old = np.flatnonzero(~is_new)
    new_tree = cKDTree(centers[new])
    among = new_tree.query_pairs(2.0 * float(radii[new].max()), output_type="ndarray")
    pairs = [new[among.reshape(-1, 2)]]
    if len(old):
        reach = float(radii[new].max() + radii[old].max())
        near = new_tree.sparse_distance_matrix(cKDTree(centers[old]), reach, output_type="ndarray")
        pairs.append(np.column_stack([new[near["i"]], old[near["j"]]]))
    pairs = np.sort(np.vstack(pairs).astype(np.int64), axis=1)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    gap = np.linalg.norm(centers[pairs[:, 1]] - centers[pairs[:, 0]], axis=1)
    pairs = pairs[gap < radii[pairs].sum(axis=1)]
    if blocked is not None and len(pairs):
        mask = np.asarray(blocked(centers[pairs[:, 0]], centers[pairs[:, 1]]))
        if mask.shape != (len(pairs),) or mask.dtype != np.bool_:
            raise BuildError(
                f"blocked: expected a ({len(pairs)},) bool array, "
                f"got {mask.dtype} of shape {mask.shape}"
            )
        pairs = pairs[~mask]
    return pairs
