"""Pure math of the MLS node elasticity: small, stateless, degeneracy-guarded.

Nothing here loops over the model. Small matrices travel as row-major tuples of floats, which
numba keeps in registers: a 3x3 ``F`` is ``(f00, f01, f02, f10, f11, f12, f20, f21, f22)``, a
symmetric 3x3 is its six entries ``(00, 11, 22, 12, 02, 01)``.

Material law (algorithms.md 4.2, pitfalls 1-3 corrected): St-Venant-Kirchhoff with the 1/2,
``E = (F^T F - C0) / 2``, ``Psi = mu E:E + lambda/2 tr(E)^2``, ``P = dPsi/dF = F S`` with
``S = 2 mu E + lambda tr(E) I``, and the volume term ``kv/2 (det F - J0)^2`` whose ``dF`` is
``kv (det F - J0) cof(F)``, ``cof(F) = det(F) F^-T``. ``C0 = F0^T F0`` and ``J0 = det F0`` come
from the node's gradient at rest ``F0``: the identity (to roundoff) for a well-conditioned node,
and what the regularised moment matrix leaves of it otherwise, so that no node is strained at
rest or by a rigid motion (see ``metacut.sim.mls.kernels.rest_shape``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Singular values of a moment matrix below ``REGULARISE`` times the largest are raised to it.
REGULARISE = 1e-6

POLY6 = 315.0 / (64.0 * np.pi)


@njit(cache=True)
def poly6(r2: float, h: float) -> float:
    """Poly6 kernel ``315 / (64 pi h^9) (h^2 - r^2)^3`` (1/m^3) at squared distance ``r2``
    (m^2) for support ``h`` (m); 0 outside the support or for ``h <= 0``."""
    h2 = h * h
    if not (h > 0.0 and r2 < h2):
        return 0.0
    d = h2 - r2
    h3 = h2 * h
    return POLY6 / (h3 * h3 * h3) * d * d * d


@njit(cache=True)
def symmetric_eigen3(a: np.ndarray, vectors: np.ndarray) -> tuple[float, float, float]:
    """Eigenvalues of the symmetric 3x3 ``a`` by cyclic Jacobi rotations.

    ``a`` (3, 3) is overwritten (it ends diagonal); ``vectors`` (3, 3) receives the unit
    eigenvectors as columns, in the order of the returned eigenvalues. No allocation, no LAPACK:
    the same code runs on a GPU. Quadratic convergence; at most 32 sweeps.
    """
    for r in range(3):
        for c in range(3):
            vectors[r, c] = 1.0 if r == c else 0.0
    for _ in range(32):
        off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
        diagonal = a[0, 0] * a[0, 0] + a[1, 1] * a[1, 1] + a[2, 2] * a[2, 2]
        if not off > 1e-36 * diagonal:
            break
        for pair in range(3):
            p = 0 if pair < 2 else 1
            q = 1 if pair == 0 else 2
            r = 3 - p - q
            apq = a[p, q]
            if apq == 0.0:
                continue
            theta = (a[q, q] - a[p, p]) / (2.0 * apq)
            if abs(theta) > 1e150:
                t = 0.5 / theta
            else:
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
            c = 1.0 / np.sqrt(t * t + 1.0)
            s = t * c
            a[p, p] -= t * apq
            a[q, q] += t * apq
            a[p, q] = 0.0
            a[q, p] = 0.0
            arp = a[r, p]
            arq = a[r, q]
            a[r, p] = c * arp - s * arq
            a[p, r] = a[r, p]
            a[r, q] = s * arp + c * arq
            a[q, r] = a[r, q]
            for k in range(3):
                vkp = vectors[k, p]
                vkq = vectors[k, q]
                vectors[k, p] = c * vkp - s * vkq
                vectors[k, q] = s * vkp + c * vkq
    return a[0, 0], a[1, 1], a[2, 2]


@njit(cache=True)
def determinant_cofactor(f):
    """``det F`` and ``cof(F) = d det F / dF = det(F) F^-T`` (9-tuple) of the 3x3 tuple ``f``."""
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = f
    c00 = f11 * f22 - f12 * f21
    c01 = f12 * f20 - f10 * f22
    c02 = f10 * f21 - f11 * f20
    c10 = f02 * f21 - f01 * f22
    c11 = f00 * f22 - f02 * f20
    c12 = f01 * f20 - f00 * f21
    c20 = f01 * f12 - f02 * f11
    c21 = f02 * f10 - f00 * f12
    c22 = f00 * f11 - f01 * f10
    det = f00 * c00 + f01 * c01 + f02 * c02
    return det, (c00, c01, c02, c10, c11, c12, c20, c21, c22)


@njit(cache=True)
def right_cauchy_green(f):
    """``F^T F`` of the 3x3 tuple ``f`` as a symmetric 6-tuple ``(00, 11, 22, 12, 02, 01)``."""
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = f
    return (
        f00 * f00 + f10 * f10 + f20 * f20,
        f01 * f01 + f11 * f11 + f21 * f21,
        f02 * f02 + f12 * f12 + f22 * f22,
        f01 * f02 + f11 * f12 + f21 * f22,
        f00 * f02 + f10 * f12 + f20 * f22,
        f00 * f01 + f10 * f11 + f20 * f21,
    )


@njit(cache=True)
def green_strain(f, c0):
    """Green-Lagrange strain ``E = (F^T F - C0) / 2`` (symmetric 6-tuple) of the 3x3 tuple ``f``
    against the rest metric ``c0`` (symmetric 6-tuple)."""
    c = right_cauchy_green(f)
    return (
        0.5 * (c[0] - c0[0]),
        0.5 * (c[1] - c0[1]),
        0.5 * (c[2] - c0[2]),
        0.5 * (c[3] - c0[3]),
        0.5 * (c[4] - c0[4]),
        0.5 * (c[5] - c0[5]),
    )


@njit(cache=True)
def stvk_density(e, mu: float, lam: float) -> float:
    """St-Venant-Kirchhoff energy density ``mu E:E + lambda/2 tr(E)^2`` (Pa = J/m^3) of the
    symmetric strain 6-tuple ``e``; Lamé parameters ``mu``, ``lam`` (Pa)."""
    trace = e[0] + e[1] + e[2]
    ee = e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + 2.0 * (e[3] * e[3] + e[4] * e[4] + e[5] * e[5])
    return mu * ee + 0.5 * lam * trace * trace


@njit(cache=True)
def stvk_stress(f, e, mu: float, lam: float):
    """First Piola-Kirchhoff stress ``P = F S``, ``S = 2 mu E + lambda tr(E) I`` (Pa, 9-tuple)."""
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = f
    trace = lam * (e[0] + e[1] + e[2])
    s00 = 2.0 * mu * e[0] + trace
    s11 = 2.0 * mu * e[1] + trace
    s22 = 2.0 * mu * e[2] + trace
    s12 = 2.0 * mu * e[3]
    s02 = 2.0 * mu * e[4]
    s01 = 2.0 * mu * e[5]
    return (
        f00 * s00 + f01 * s01 + f02 * s02,
        f00 * s01 + f01 * s11 + f02 * s12,
        f00 * s02 + f01 * s12 + f02 * s22,
        f10 * s00 + f11 * s01 + f12 * s02,
        f10 * s01 + f11 * s11 + f12 * s12,
        f10 * s02 + f11 * s12 + f12 * s22,
        f20 * s00 + f21 * s01 + f22 * s02,
        f20 * s01 + f21 * s11 + f22 * s12,
        f20 * s02 + f21 * s12 + f22 * s22,
    )


@njit(cache=True)
def node_density_stress(f, c0, j0: float, mu: float, lam: float, kv: float):
    """Energy density ``Psi + kv/2 (det F - J0)^2`` (Pa) and its ``dF``, the stress
    ``P = F S + kv (det F - J0) cof(F)`` (Pa, 9-tuple), of one node."""
    e = green_strain(f, c0)
    p = stvk_stress(f, e, mu, lam)
    det, cof = determinant_cofactor(f)
    dj = det - j0
    k = kv * dj
    stress = (
        p[0] + k * cof[0],
        p[1] + k * cof[1],
        p[2] + k * cof[2],
        p[3] + k * cof[3],
        p[4] + k * cof[4],
        p[5] + k * cof[5],
        p[6] + k * cof[6],
        p[7] + k * cof[7],
        p[8] + k * cof[8],
    )
    return stvk_density(e, mu, lam) + 0.5 * kv * dj * dj, stress


@njit(cache=True)
def apply3(a, x0: float, x1: float, x2: float):
    """``a x`` for the 3x3 tuple ``a`` and the vector ``(x0, x1, x2)``."""
    return (
        a[0] * x0 + a[1] * x1 + a[2] * x2,
        a[3] * x0 + a[4] * x1 + a[5] * x2,
        a[6] * x0 + a[7] * x1 + a[8] * x2,
    )


@njit(cache=True)
def xpbd_delta_lambda(
    c: float, lam: float, gradient_norm: float, alpha_tilde: float, gamma: float, rate: float
) -> float:
    """Multiplier increment of one XPBD constraint with Rayleigh damping (Macklin et al. 2016
    eq. 26): ``(-C - alpha~ lambda - gamma grad C . (x - x_start)) / ((1 + gamma) sum_j w_j
    |grad_j C|^2 + alpha~)``; ``rate`` is ``grad C . (x - x_start)``. 0 when nothing can move."""
    denominator = (1.0 + gamma) * gradient_norm + alpha_tilde
    if not (denominator > 0.0 and np.isfinite(denominator)):
        return 0.0
    return (-c - alpha_tilde * lam - gamma * rate) / denominator


@njit(cache=True)
def times_symmetric(g, m):
    """``G M`` for the 3x3 tuple ``g`` and the symmetric 6-tuple ``m`` (9-tuple)."""
    m00, m11, m22, m12, m02, m01 = m
    return (
        g[0] * m00 + g[1] * m01 + g[2] * m02,
        g[0] * m01 + g[1] * m11 + g[2] * m12,
        g[0] * m02 + g[1] * m12 + g[2] * m22,
        g[3] * m00 + g[4] * m01 + g[5] * m02,
        g[3] * m01 + g[4] * m11 + g[5] * m12,
        g[3] * m02 + g[4] * m12 + g[5] * m22,
        g[6] * m00 + g[7] * m01 + g[8] * m02,
        g[6] * m01 + g[7] * m11 + g[8] * m12,
        g[6] * m02 + g[7] * m12 + g[8] * m22,
    )


@njit(cache=True)
def dot9(a, b) -> float:
    """``A : B`` of two 3x3 tuples."""
    return (
        a[0] * b[0]
        + a[1] * b[1]
        + a[2] * b[2]
        + a[3] * b[3]
        + a[4] * b[4]
        + a[5] * b[5]
        + a[6] * b[6]
        + a[7] * b[7]
        + a[8] * b[8]
    )


@njit(cache=True)
def axpy9(s: float, a, b):
    """``b + s a`` for two 3x3 tuples."""
    return (
        b[0] + s * a[0],
        b[1] + s * a[1],
        b[2] + s * a[2],
        b[3] + s * a[3],
        b[4] + s * a[4],
        b[5] + s * a[5],
        b[6] + s * a[6],
        b[7] + s * a[7],
        b[8] + s * a[8],
    )


SQRT_HALF = np.sqrt(0.5)
SQRT_TWO = np.sqrt(2.0)


@njit(cache=True)
def strain_constraint(f, c0, component: int):
    """Value and ``dC/dF`` (9-tuple) of the strain constraint ``component``: 0..5 the Mandel
    components ``E_00, E_11, E_22, sqrt2 E_12, sqrt2 E_02, sqrt2 E_01`` of
    ``E = (F^T F - C0) / 2`` (so that ``E:E`` is their sum of squares), 6 the trace ``tr E``.
    ``dE_aa/dF`` has F's column a in column a; ``d(sqrt2 E_pq)/dF`` has F's column q / sqrt2 in
    column p and F's column p / sqrt2 in column q; ``d tr E / dF = F``."""
    e = green_strain(f, c0)
    z = 0.0
    if component == 0:
        return e[0], (f[0], z, z, f[3], z, z, f[6], z, z)
    if component == 1:
        return e[1], (z, f[1], z, z, f[4], z, z, f[7], z)
    if component == 2:
        return e[2], (z, z, f[2], z, z, f[5], z, z, f[8])
    h = SQRT_HALF
    if component == 3:
        return SQRT_TWO * e[3], (z, h * f[2], h * f[1], z, h * f[5], h * f[4], z, h * f[8], h * f[7])  # fmt: skip
    if component == 4:
        return SQRT_TWO * e[4], (h * f[2], z, h * f[0], h * f[5], z, h * f[3], h * f[8], z, h * f[6])  # fmt: skip
    if component == 5:
        return SQRT_TWO * e[5], (h * f[1], h * f[0], z, h * f[4], h * f[3], z, h * f[7], h * f[6], z)  # fmt: skip
    return e[0] + e[1] + e[2], f


@njit(cache=True)
def gradient_step(f, fs, t, g, m, c: float, lam: float, alpha_tilde: float, gamma: float):
    """One XPBD projection of a node constraint ``C(F)`` with ``dC/dF = g``, done on the 3x3
    level. ``F = sum_j x_j d_j^T`` is linear in the positions, so ``grad_j C = g d_j``,
    ``sum_j w_j |grad_j C|^2 = g : (g M)`` with ``M = sum_j w_j d_j d_j^T`` (symmetric 6-tuple,
    the node's own point included), and the move ``dx_j = w_j dlambda g d_j`` changes ``F`` by
    exactly ``dlambda g M``. ``fs`` is ``F`` at the substep start (for the damping rate
    ``g : (F - F_start)``). Returns ``dlambda``, the new ``F`` and ``T + dlambda g`` (the
    node's accumulated move is ``dx_j = w_j T d_j``)."""
    gm = times_symmetric(g, m)
    rate = 0.0
    if gamma != 0.0:
        rate = dot9(g, f) - dot9(g, fs)
    dl = xpbd_delta_lambda(c, lam, dot9(g, gm), alpha_tilde, gamma, rate)
    return dl, axpy9(dl, gm, f), axpy9(dl, g, t)
