"""The four diagonal links of each linked sphere pair (numba).

Sphere i's points are its centre ``c_i`` and four extent points ``e_ik``; the pair (i, j) is
joined by the matched links ``e_ik - e_jk`` and by four of the eight candidate diagonals
``c_i - e_jk`` and ``e_ik - c_j``. For sphere j moving rigidly against sphere i (translation
``t``, rotation ``w`` about ``c_j`` scaled by the pair's mean extent, so both are lengths), link
``a - b`` of length ``l`` stretches by ``g . (t, w)`` with
``g = (u, ((b - c_j) / s) x u) / l``, ``u`` its direction; with stiffness ~ 1/l^2 the pair's
stiffness is ``sum g g^T`` over its links.

No link of the pair resists the twist about the line of centres: each link ends on that line
or, for the matched links, runs along it up to the radii's difference times a tetrahedron
vertex, which the twist moves at right angles to the link. So every choice is singular in that
mode (the criterion over all six motions read 0 for every choice, and rounding picked one).
The choice maximises the smallest eigenvalue over the five other motions: the gradients are
written in a basis of them (``t``, then ``w`` along two unit normals of the line).

Per pair, Rayleigh quotients along the weakest mode with all eight candidates bound every
choice's smallest eigenvalue from above; choices are visited by decreasing bound, and a
Cholesky factorisation of ``K - t I`` says whether one beats the best so far (only those are
evaluated, by Laguerre steps from below). The pick is the earliest choice, in
``itertools.combinations`` order, within ``SUBSET_MARGIN`` (times the pair's stiffness scale)
of the best, so rounding-level differences do not change it. The numpy batch of 70 eigenvalue
problems per pair it replaces took 0.3 s for 2000 pairs.
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit

#: The 70 ways of taking four of the eight candidates: 0-3 are ``c_i - e_jk``, 4-7 ``e_ik - c_j``.
DIAGONAL_SUBSETS = np.array(list(itertools.combinations(range(8), 4)), dtype=np.int64)

#: A choice within this fraction of the pair's scale (trace of its stiffness with all eight
#: candidates) of the best one counts as a tie, and the earliest tied choice is taken.
SUBSET_MARGIN = 1e-9

#: Smallest eigenvalues are found to this fraction of the margin: far closer than it, so the
#: pick is the one exact eigenvalues would give (unless one lies that close to the margin).
VALUE_PRECISION = 1e-4

#: Motions the gradients are written in: translation (3) and rotation about two normals.
MOTIONS = 5


def pair_gradients(
    positions: np.ndarray, ci: np.ndarray, cj: np.ndarray, ei: np.ndarray, ej: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Twist-free gradients of P linked pairs' links: matched (P, 4, 5) and candidate (P, 8, 5).

    Args:
        positions: (N, 3) float64 point positions, m.
        ci, cj: (P,) int64 centre points of the pairs' spheres i and j.
        ei, ej: (P, 4) int64 their extent points, matched by index.
    """
    arrays = _as_arrays(positions, ci, cj, ei, ej)
    base = np.empty((len(arrays[1]), 4, MOTIONS))
    candidates = np.empty((len(arrays[1]), 8, MOTIONS))
    _gradients_kernel(*arrays, base, candidates)
    return base, candidates


def pair_diagonals(
    positions: np.ndarray, ci: np.ndarray, cj: np.ndarray, ei: np.ndarray, ej: np.ndarray
) -> np.ndarray:
    """(P,) int64 row of ``DIAGONAL_SUBSETS`` chosen for each pair (arguments as
    :func:`pair_gradients`): the candidates that leave it stiffest in its weakest mode."""
    return _choose_kernel(*_as_arrays(positions, ci, cj, ei, ej), DIAGONAL_SUBSETS, SUBSET_MARGIN)


def _as_arrays(positions, ci, cj, ei, ej):
    return (
        np.ascontiguousarray(positions, dtype=np.float64),
        np.ascontiguousarray(ci, dtype=np.int64),
        np.ascontiguousarray(cj, dtype=np.int64),
        np.ascontiguousarray(ei, dtype=np.int64),
        np.ascontiguousarray(ej, dtype=np.int64),
    )


@njit(cache=True)
def _pair_gradients(positions, ci, cj, ei, ej, p, base, candidates):
    """Gradients of pair p's matched links into ``base`` (4, 5), candidates into (8, 5)."""
    xi0, xi1, xi2 = positions[ci[p], 0], positions[ci[p], 1], positions[ci[p], 2]
    xj0, xj1, xj2 = positions[cj[p], 0], positions[cj[p], 1], positions[cj[p], 2]
    a0, a1, a2 = xj0 - xi0, xj1 - xi1, xj2 - xi2
    length = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if length > 0.0:
        a0, a1, a2 = a0 / length, a1 / length, a2 / length
    else:
        a0, a1, a2 = 1.0, 0.0, 0.0
    # first normal: the axis crossed with the coordinate axis least along it
    if abs(a0) <= abs(a1) and abs(a0) <= abs(a2):
        n0, n1, n2 = 0.0, a2, -a1
    elif abs(a1) <= abs(a2):
        n0, n1, n2 = -a2, 0.0, a0
    else:
        n0, n1, n2 = a1, -a0, 0.0
    norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    n0, n1, n2 = n0 / norm, n1 / norm, n2 / norm
    m0, m1, m2 = a1 * n2 - a2 * n1, a2 * n0 - a0 * n2, a0 * n1 - a1 * n0
    extent_i = positions[ei[p, 0]]
    extent_j = positions[ej[p, 0]]
    scale = 0.5 * np.sqrt(
        (extent_i[0] - xi0) ** 2 + (extent_i[1] - xi1) ** 2 + (extent_i[2] - xi2) ** 2
    ) + 0.5 * np.sqrt(
        (extent_j[0] - xj0) ** 2 + (extent_j[1] - xj1) ** 2 + (extent_j[2] - xj2) ** 2
    )
    for k in range(12):
        if k < 4:
            a, b = ei[p, k], ej[p, k]
        elif k < 8:
            a, b = ci[p], ej[p, k - 4]
        else:
            a, b = ei[p, k - 8], cj[p]
        s0 = positions[b, 0] - positions[a, 0]
        s1 = positions[b, 1] - positions[a, 1]
        s2 = positions[b, 2] - positions[a, 2]
        link = max(np.sqrt(s0 * s0 + s1 * s1 + s2 * s2), 1e-12)
        u0, u1, u2 = s0 / link, s1 / link, s2 / link
        r0 = (positions[b, 0] - xj0) / scale
        r1 = (positions[b, 1] - xj1) / scale
        r2 = (positions[b, 2] - xj2) / scale
        t0, t1, t2 = r1 * u2 - r2 * u1, r2 * u0 - r0 * u2, r0 * u1 - r1 * u0
        out = base[k] if k < 4 else candidates[k - 4]
        out[0] = u0 / link
        out[1] = u1 / link
        out[2] = u2 / link
        out[3] = (t0 * n0 + t1 * n1 + t2 * n2) / link
        out[4] = (t0 * m0 + t1 * m1 + t2 * m2) / link


@njit(cache=True)
def _gradients_kernel(positions, ci, cj, ei, ej, base, candidates):
    for p in range(len(ci)):
        _pair_gradients(positions, ci, cj, ei, ej, p, base[p], candidates[p])


@njit(cache=True)
def _exceeds(m, n, t, work):
    """Whether ``m - t I`` is positive definite: its Cholesky factor, packed by rows (entry
    ``(i, j)``, ``j <= i``, at ``i (i + 1) / 2 + j`` in ``m`` and ``work``), exists."""
    row_j = 0
    for j in range(n):
        d = m[row_j + j] - t
        for k in range(j):
            d -= work[row_j + k] * work[row_j + k]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        work[row_j + j] = d
        row_i = row_j + j + 1
        for i in range(j + 1, n):
            v = m[row_i + j]
            for k in range(j):
                v -= work[row_i + k] * work[row_j + k]
            work[row_i + j] = v / d
            row_i += i + 1
        row_j += j + 1
    return True


@njit(cache=True)
def _weakest(m, n, low, precision, work, inverse):
    """Smallest eigenvalue of packed ``m`` to within ``precision``, from ``low`` below it.

    With ``A = m - t I`` positive definite, ``G = tr(A^-1)`` bounds the gap to the smallest
    eigenvalue: ``1 / G <= lambda_1 - t <= n / G``. Laguerre steps (``G`` and
    ``H = tr(A^-2)``) climb to it from below without passing it, cubically near it. On return
    ``inverse`` holds ``L^-1`` for the last ``t`` factorised.
    """
    t = low
    for _ in range(100):
        if not _exceeds(m, n, t, work):
            return t
        g = 0.0
        for j in range(n):  # L^-1 by forward substitution; tr(A^-1) = |L^-1|_F^2
            inverse[j, j] = 1.0 / work[j * (j + 1) // 2 + j]
            g += inverse[j, j] * inverse[j, j]
            for i in range(j + 1, n):
                row_i = i * (i + 1) // 2
                v = 0.0
                for k in range(j, i):
                    v -= work[row_i + k] * inverse[k, j]
                inverse[i, j] = v / work[row_i + i]
                g += inverse[i, j] * inverse[i, j]
        if n < precision * g:
            return t + 1.0 / g
        h = 0.0
        for i in range(n):  # tr(A^-2) = |A^-1|_F^2, A^-1 = L^-T L^-1
            for j in range(i + 1):
                v = 0.0
                for k in range(i, n):
                    v += inverse[k, i] * inverse[k, j]
                h += v * v if i == j else 2.0 * v * v
        t += n / (g + np.sqrt(max((n - 1) * (n * h - g * g), 0.0)))
    return t


@njit(cache=True)
def _weakest_direction(inverse, n, probe):
    """Unit column of ``A^-1 = L^-T L^-1`` of largest diagonal into ``probe`` (near ``A``'s
    weakest eigenvector when ``A`` is close to singular); False if it has no direction."""
    best = -1.0
    column = 0
    for j in range(n):
        v = 0.0
        for k in range(j, n):
            v += inverse[k, j] * inverse[k, j]
        if v > best:
            best = v
            column = j
    norm = 0.0
    for i in range(n):
        v = 0.0
        for k in range(max(i, column), n):
            v += inverse[k, i] * inverse[k, column]
        probe[i] = v
        norm += v * v
    norm = np.sqrt(norm)
    if not (norm > 0.0 and np.isfinite(norm)):
        return False
    for i in range(n):
        probe[i] /= norm
    return True


@njit(cache=True)
def _fill(m, k_base, outer, subset):
    for e in range(m.shape[0]):
        m[e] = k_base[e]
    for c in subset:
        for e in range(m.shape[0]):
            m[e] += outer[c, e]


@njit(cache=True)
def _choose_kernel(positions, ci, cj, ei, ej, subsets, margin):
    n = MOTIONS
    packed = n * (n + 1) // 2
    subset_count = subsets.shape[0]
    choice = np.zeros(len(ci), dtype=np.int64)
    base = np.empty((4, n))
    candidates = np.empty((8, n))
    k_base = np.empty(packed)
    outer = np.empty((8, packed))
    m = np.empty(packed)
    work = np.empty(packed)
    inverse = np.empty((n, n))
    probe = np.empty(n)
    along = np.empty(8)
    bound = np.empty(subset_count)
    visited = np.empty(subset_count, dtype=np.bool_)
    for p in range(len(ci)):
        _pair_gradients(positions, ci, cj, ei, ej, p, base, candidates)
        e = 0
        scale = 0.0
        for i in range(n):
            for j in range(i + 1):
                v = 0.0
                for b in range(4):
                    v += base[b, i] * base[b, j]
                k_base[e] = v
                for c in range(8):
                    outer[c, e] = candidates[c, i] * candidates[c, j]
                if i == j:
                    scale += v
                    for c in range(8):
                        scale += outer[c, e]
                e += 1
        if not (np.isfinite(scale) and scale > 0.0):
            continue
        tol = margin * scale
        step = VALUE_PRECISION * tol
        guard = 1e-14 * scale
        # 1. bounds: Rayleigh quotients along the weakest mode with all eight candidates in
        for e in range(packed):
            m[e] = k_base[e]
            for c in range(8):
                m[e] += outer[c, e]
        _weakest(m, n, -tol, 1e-3 * scale, work, inverse)
        bounded = _weakest_direction(inverse, n, probe)
        base_along = 0.0
        for b in range(4):
            v = 0.0
            for i in range(n):
                v += base[b, i] * probe[i]
            base_along += v * v
        for c in range(8):
            v = 0.0
            for i in range(n):
                v += candidates[c, i] * probe[i]
            along[c] = v * v
        for s in range(subset_count):
            v = base_along
            for c in subsets[s]:
                v += along[c]
            bound[s] = v if bounded else np.inf
            visited[s] = False
        # 2. the best value: choices by decreasing bound while it might beat the best so far
        best = -np.inf
        for _ in range(subset_count):
            s = -1
            for r in range(subset_count):
                if not visited[r] and (s < 0 or bound[r] > bound[s]):
                    s = r
            if best > -np.inf and bound[s] <= best + step - guard:
                break
            visited[s] = True
            _fill(m, k_base, outer, subsets[s])
            low = best + step if best > -np.inf else -tol
            if _exceeds(m, n, low, work):
                best = _weakest(m, n, low, step, work, inverse)
        # 3. the earliest choice within the margin of it
        for s in range(subset_count):
            if bound[s] < best - tol - guard:
                continue
            _fill(m, k_base, outer, subsets[s])
            if _exceeds(m, n, best - tol, work):
                choice[p] = s
                break
    return choice
