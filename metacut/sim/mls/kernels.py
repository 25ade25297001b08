"""Numba kernels of the MLS node elasticity: loops over the node slots, no allocation per node.

Data layout (fixed capacity, flat arrays; algorithms.md 4.2 and 4.6):

* ``x``, ``X`` (P, 3) float64, m: current and rest positions of all the solver's points
  (spheres and nodes alike); ``w`` (P,) 1/kg: inverse masses, 0 for a fixed point.
* ``node_points`` (N,) int64: the point of each node slot; ``node_active`` (N,) bool: slots
  that are off are skipped everywhere (their outputs are left alone).
* ``neighbors`` (N, K) int64: point indices of each node's neighbours, ``-1`` for an empty slot;
  no point twice, the node's own point not among them.
* ``support`` (N,) m: kernel radius h; ``volumes`` (N,) m^3: the node's share of the volume.
* from :func:`rest_shape`: ``shape`` (N, K, 3) 1/m, ``d_j = A^-1 (w_ij X_ij)`` per neighbour
  slot (0 in empty slots); ``self_shape`` (N, 3) 1/m, ``d_i = -sum_j d_j``;
  ``rest_gradient`` (N, 3, 3), ``F0 = sum_j X_ij d_j^T``, the identity to roundoff unless the
  moment matrix was regularised; ``residual_weight`` (N, K) 1/m^2, ``c_j = w_ij / tr A``
  (0 on a regularised node).

Deformation gradient (the "F - I identity", Müller et al. 2004 eqs. 15-21):
``F_i = sum_j (x_j - x_i) d_j^T``, exact for any affine motion of the neighbours.

Energy of node i (J): ``v_i (Psi(E) + kv/2 (det F - J0)^2 + ks/2 sum_j c_j |r_j|^2)``, St-VK
with the 1/2 (``metacut.sim.mls.constraints``), a volume term against inversion, and a
least-squares stabilisation on the residuals ``r_j = x_ij - F X_ij`` of the linear fit
(Beissel & Belytschko 1996, "Nodal integration of the element-free Galerkin method"; the
hourglass control of Ganzenmüller 2015 for SPH has the same form). Without it, nodal
integration on a lattice has zero-energy modes: in a centrally symmetric neighbourhood
``d_{-j} = -d_j`` and ``d_i = 0``, so a checkerboard field leaves every interior F at I. The
term is zero for affine motion, rotation invariant, and vanishes as O(s^2) relative to the
elastic energy of a smooth field under refinement. Measured on the cantilever of
``tests/verification/test_mls_beam.py`` (L = 0.2 m, a = 0.02 m, lattice spacing s, h = 2 s,
26 neighbours, nu = 0.3; tip sag over Euler-Bernoulli + Timoshenko at static equilibrium):

==========  =====  =====  =====
ks / mu     a/4    a/6    a/8
==========  =====  =====  =====
0           1.447  1.199  1.117
2           1.228  1.118
4           1.074  1.051  1.035
5           1.011  1.022
==========  =====  =====  =====

(nu = 0.45, a/4: 1.389, 1.036 at ks = 4 mu). ``ks = 4 mu`` is the suggested value. The volume
term adds ``kv`` to ``lam`` at small strain: take ``lam = lam_material - kv``.

XPBD formulation (:func:`solve_nodes`). Two were measured on a 0.1 m x 0.02 m cantilever
(s = 5 mm, E = 2 MPa, nu = 0.3, ks = 4 mu, 368 points), 60 Hz frames, one sweep per substep,
velocity drag 60/s, the settled tip sag over the Newton equilibrium of the same model:

* Bender et al. 2014 / ``XPBD::solve_FEMTetraConstraint``: one energy constraint
  ``C = sqrt(2 U_i)`` with compliance 1 (plus ``det F - J0``): 8.93 at 40 substeps per frame,
  1.232 at 160;
* split constraints (Macklin & Müller 2021 style), kept: 4.09 at 40, 1.149 at 160, for about
  the same time per sweep. Each split constraint is a polynomial in the positions (no
  ``sqrt`` with an undefined gradient at rest), so XPBD's linearisation error is first order in
  the strain: a converged substep matches implicit Euler on :func:`node_energy` to 1.2e-4 at
  2e-4 strain (the residual springs are linear and match to 1e-12). A ``sqrt`` constraint's
  gradient turns as it shrinks: the same test left 16 % for the residual term written as one
  ``sqrt(sum_j c_j |r_j|^2)`` constraint.

XPBD's steady state differs from the equilibrium until the substep resolves the stiffest
mode (``omega_max h`` of order 1) or the sweeps converge. Damped gravity sag of a 0.06 m
beam (E = 0.5 MPa, 240 points) over its Newton equilibrium, substeps x sweeps per 60 Hz
frame: 20x1 3.86, 40x1 1.61, 80x1 1.117, 160x1 1.025 (about h^2.3); 40x2 1.111 (the cost of
80x1, the same error); 40x4 0.951 and 10x50 0.915 (under-converged sweeps can also land on
the stiff side); 40x20 1.0005 and 10x200 1.0015 (converged).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numba import njit, prange

from metacut.sim.mls.constraints import (
    REGULARISE,
    apply3,
    determinant_cofactor,
    gradient_step,
    node_density_stress,
    poly6,
    right_cauchy_green,
    strain_constraint,
    symmetric_eigen3,
)
from metacut.sim.parallel import prange_only


@njit(cache=True)
def rest_shape(
    X,
    node_points,
    node_active,
    neighbors,
    support,
    shape_out,
    self_shape_out,
    rest_gradient_out,
    residual_weight_out,
    condition_out,
    nodes_to_update,
):
    """MLS shape vectors of the nodes ``nodes_to_update`` (M,) int64, from rest positions.

    Per node i: poly6 weights ``w_ij`` at the rest offsets ``X_ij = X_j - X_i`` (m), moment
    matrix ``A = sum_j w_ij X_ij X_ij^T`` (Müller eq. 14), ``d_j = A^-1 (w_ij X_ij)``,
    ``d_i = -sum_j d_j`` into ``shape_out`` (N, K, 3) and ``self_shape_out`` (N, 3), 1/m.
    ``A^-1`` is taken through ``A``'s eigen-decomposition with every eigenvalue raised to at
    least ``REGULARISE`` times the largest, so a flat, linear or sparse neighbourhood still
    gives finite shape vectors; ``condition_out`` (N,) receives the unregularised
    ``lambda_max / lambda_min`` (inf when ``lambda_min <= 0``: fewer than four points not in
    one plane). ``rest_gradient_out`` (N, 3, 3) receives ``F0 = sum_j X_ij d_j^T = A A_reg^-1``:
    the identity (to roundoff) for a well-conditioned node, a projector onto the spanned
    directions otherwise; the energy measures strain against ``F0^T F0``, so a regularised node
    has no stress at rest or under rigid motion and no stiffness in the directions its
    neighbours do not span (nor stabilisation: its ``residual_weight_out`` (N, K) row, else
    ``c_j = w_ij / tr A`` in 1/m^2, is 0, since its fit leaves residuals at rest). A node with
    no weighted neighbour (or inactive) gets zeros (no energy, no force) and an infinite
    condition number. Two 3x3 work arrays are allocated per call, none per node.

    Only the listed nodes are recomputed: a cut re-does the nodes that lost neighbours. Never
    recompute with current positions (Lagrangian weights).
    """
    a = np.empty((3, 3))
    vectors = np.empty((3, 3))
    for t in range(nodes_to_update.shape[0]):
        n = nodes_to_update[t]
        shape_out[n, :, :] = 0.0
        self_shape_out[n, :] = 0.0
        rest_gradient_out[n, :, :] = 0.0
        residual_weight_out[n, :] = 0.0
        condition_out[n] = np.inf
        if not node_active[n]:
            continue
        i = node_points[n]
        h = support[n]
        a[:, :] = 0.0
        for k in range(neighbors.shape[1]):
            j = neighbors[n, k]
            if j < 0:
                continue
            r0 = X[j, 0] - X[i, 0]
            r1 = X[j, 1] - X[i, 1]
            r2 = X[j, 2] - X[i, 2]
            weight = poly6(r0 * r0 + r1 * r1 + r2 * r2, h)
            a[0, 0] += weight * r0 * r0
            a[0, 1] += weight * r0 * r1
            a[0, 2] += weight * r0 * r2
            a[1, 1] += weight * r1 * r1
            a[1, 2] += weight * r1 * r2
            a[2, 2] += weight * r2 * r2
        a[1, 0] = a[0, 1]
        a[2, 0] = a[0, 2]
        a[2, 1] = a[1, 2]
        a_trace = a[0, 0] + a[1, 1] + a[2, 2]
        l0, l1, l2 = symmetric_eigen3(a, vectors)
        largest = max(l0, max(l1, l2))
        smallest = min(l0, min(l1, l2))
        if not largest > 0.0:
            continue
        condition_out[n] = largest / smallest if smallest > 0.0 else np.inf
        floor = REGULARISE * largest
        i0 = 1.0 / max(l0, floor)
        i1 = 1.0 / max(l1, floor)
        i2 = 1.0 / max(l2, floor)
        # A_reg^-1 = V diag(1 / max(l, floor)) V^T, row major.
        inverse = (
            vectors[0, 0] * vectors[0, 0] * i0
            + vectors[0, 1] * vectors[0, 1] * i1
            + vectors[0, 2] * vectors[0, 2] * i2,
            vectors[0, 0] * vectors[1, 0] * i0
            + vectors[0, 1] * vectors[1, 1] * i1
            + vectors[0, 2] * vectors[1, 2] * i2,
            vectors[0, 0] * vectors[2, 0] * i0
            + vectors[0, 1] * vectors[2, 1] * i1
            + vectors[0, 2] * vectors[2, 2] * i2,
            vectors[1, 0] * vectors[0, 0] * i0
            + vectors[1, 1] * vectors[0, 1] * i1
            + vectors[1, 2] * vectors[0, 2] * i2,
            vectors[1, 0] * vectors[1, 0] * i0
            + vectors[1, 1] * vectors[1, 1] * i1
            + vectors[1, 2] * vectors[1, 2] * i2,
            vectors[1, 0] * vectors[2, 0] * i0
            + vectors[1, 1] * vectors[2, 1] * i1
            + vectors[1, 2] * vectors[2, 2] * i2,
            vectors[2, 0] * vectors[0, 0] * i0
            + vectors[2, 1] * vectors[0, 1] * i1
            + vectors[2, 2] * vectors[0, 2] * i2,
            vectors[2, 0] * vectors[1, 0] * i0
            + vectors[2, 1] * vectors[1, 1] * i1
            + vectors[2, 2] * vectors[1, 2] * i2,
            vectors[2, 0] * vectors[2, 0] * i0
            + vectors[2, 1] * vectors[2, 1] * i1
            + vectors[2, 2] * vectors[2, 2] * i2,
        )
        for k in range(neighbors.shape[1]):
            j = neighbors[n, k]
            if j < 0:
                continue
            r0 = X[j, 0] - X[i, 0]
            r1 = X[j, 1] - X[i, 1]
            r2 = X[j, 2] - X[i, 2]
            weight = poly6(r0 * r0 + r1 * r1 + r2 * r2, h)
            d0, d1, d2 = apply3(inverse, weight * r0, weight * r1, weight * r2)
            shape_out[n, k, 0] = d0
            shape_out[n, k, 1] = d1
            shape_out[n, k, 2] = d2
            self_shape_out[n, 0] -= d0
            self_shape_out[n, 1] -= d1
            self_shape_out[n, 2] -= d2
        # A regularised node's fit leaves residuals at rest: no stabilisation there.
        trace = a_trace if smallest >= floor else 0.0
        if trace > 0.0:
            for k in range(neighbors.shape[1]):
                j = neighbors[n, k]
                if j < 0:
                    continue
                r0 = X[j, 0] - X[i, 0]
                r1 = X[j, 1] - X[i, 1]
                r2 = X[j, 2] - X[i, 2]
                residual_weight_out[n, k] = poly6(r0 * r0 + r1 * r1 + r2 * r2, h) / trace
        # F0 with the same arithmetic as node_gradient, so that the strain at rest is exactly 0.
        f0 = node_gradient(X, node_points, neighbors, shape_out, n)
        for r in range(3):
            for c in range(3):
                rest_gradient_out[n, r, c] = f0[3 * r + c]


@njit(cache=True)
def node_gradient(x, node_points, neighbors, shape, n):
    """Deformation gradient ``F = sum_j (x_j - x_i) d_j^T`` of node slot ``n`` (9-tuple)."""
    i = node_points[n]
    xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
    f00 = f01 = f02 = f10 = f11 = f12 = f20 = f21 = f22 = 0.0
    for k in range(neighbors.shape[1]):
        j = neighbors[n, k]
        if j < 0:
            continue
        u0 = x[j, 0] - xi0
        u1 = x[j, 1] - xi1
        u2 = x[j, 2] - xi2
        d0, d1, d2 = shape[n, k, 0], shape[n, k, 1], shape[n, k, 2]
        f00 += u0 * d0
        f01 += u0 * d1
        f02 += u0 * d2
        f10 += u1 * d0
        f11 += u1 * d1
        f12 += u1 * d2
        f20 += u2 * d0
        f21 += u2 * d1
        f22 += u2 * d2
    return (f00, f01, f02, f10, f11, f12, f20, f21, f22)


@njit(cache=True)
def rest_metric(rest_gradient, n):
    """``C0 = F0^T F0`` (symmetric 6-tuple) and ``J0 = det F0`` of node slot ``n``."""
    f0 = (
        rest_gradient[n, 0, 0],
        rest_gradient[n, 0, 1],
        rest_gradient[n, 0, 2],
        rest_gradient[n, 1, 0],
        rest_gradient[n, 1, 1],
        rest_gradient[n, 1, 2],
        rest_gradient[n, 2, 0],
        rest_gradient[n, 2, 1],
        rest_gradient[n, 2, 2],
    )
    det, _ = determinant_cofactor(f0)
    return right_cauchy_green(f0), det


@njit(cache=True, parallel=prange_only())
def deformation_gradients(x, node_points, node_active, neighbors, shape, gradients_out):
    """``F_i`` (N, 3, 3) of every active node from the current positions ``x`` (P, 3) m."""
    for n in prange(node_points.shape[0]):
        if not node_active[n]:
            continue
        f = node_gradient(x, node_points, neighbors, shape, n)
        for r in range(3):
            for c in range(3):
                gradients_out[n, r, c] = f[3 * r + c]


@njit(cache=True)
def node_residual(x, X, i, j, f):
    """Residual ``r_ij = (x_j - x_i) - F (X_j - X_i)`` (m) of neighbour ``j`` of the node at
    point ``i`` with gradient ``f``, and the rest offset ``X_ij`` (m)."""
    q0 = X[j, 0] - X[i, 0]
    q1 = X[j, 1] - X[i, 1]
    q2 = X[j, 2] - X[i, 2]
    g0, g1, g2 = apply3(f, q0, q1, q2)
    r0 = x[j, 0] - x[i, 0] - g0
    r1 = x[j, 1] - x[i, 1] - g1
    r2 = x[j, 2] - x[i, 2] - g2
    return r0, r1, r2, q0, q1, q2


@njit(cache=True)
def residual_squares(x, X, node_points, neighbors, residual_weight, n, f) -> float:
    """``sum_j c_j |r_j|^2`` (dimensionless) of node slot ``n`` with gradient ``f``."""
    i = node_points[n]
    total = 0.0
    for k in range(neighbors.shape[1]):
        j = neighbors[n, k]
        if j < 0:
            continue
        r0, r1, r2, _, _, _ = node_residual(x, X, i, j, f)
        total += residual_weight[n, k] * (r0 * r0 + r1 * r1 + r2 * r2)
    return total


@njit(cache=True)
def node_energy(
    x,
    X,
    node_points,
    node_active,
    neighbors,
    shape,
    rest_gradient,
    residual_weight,
    volumes,
    mu,
    lam,
    kv,
    ks,
) -> float:
    """Elastic energy (J) of the active nodes, ``sum_i v_i (Psi(E_i) + kv/2 (det F_i - J0_i)^2
    + ks/2 sum_j c_ij |r_ij|^2)``: St-VK with Lamé ``mu``, ``lam`` (Pa), the volume term of
    stiffness ``kv`` (Pa) and the least-squares stabilisation of stiffness ``ks`` (Pa) on the
    residuals ``r_ij = x_ij - F_i X_ij`` of the linear fit (module docstring)."""
    total = 0.0
    for n in range(node_points.shape[0]):
        if not node_active[n]:
            continue
        f = node_gradient(x, node_points, neighbors, shape, n)
        c0, j0 = rest_metric(rest_gradient, n)
        psi, _ = node_density_stress(f, c0, j0, mu, lam, kv)
        if ks != 0.0:
            psi += 0.5 * ks * residual_squares(x, X, node_points, neighbors, residual_weight, n, f)
        total += volumes[n] * psi
    return total


@njit(cache=True)
def node_forces(
    x,
    X,
    node_points,
    node_active,
    neighbors,
    shape,
    self_shape,
    rest_gradient,
    residual_weight,
    volumes,
    mu,
    lam,
    kv,
    ks,
    forces_out,
):
    """Adds the elastic forces (N), the negative gradient of :func:`node_energy`, to
    ``forces_out`` (P, 3): ``f_j = -v_i (P_i d_j + ks c_ij r_ij)`` and
    ``f_i = -v_i (P_i d_i - ks sum_j c_ij r_ij)`` with ``P = F S + kv (det F - J0) cof F``.
    The stabilisation's dependence on the positions through ``F`` adds nothing: ``F`` is the
    weighted least-squares fit, so ``sum_j c_j r_j X_ij^T = 0`` (the normal equations; the
    residual weights are 0 on the regularised nodes, where they would not hold). Serial:
    neighbourhoods overlap."""
    for n in range(node_points.shape[0]):
        if not node_active[n]:
            continue
        i = node_points[n]
        f = node_gradient(x, node_points, neighbors, shape, n)
        c0, j0 = rest_metric(rest_gradient, n)
        _, p = node_density_stress(f, c0, j0, mu, lam, kv)
        v = volumes[n]
        s0 = s1 = s2 = 0.0
        for k in range(neighbors.shape[1]):
            j = neighbors[n, k]
            if j < 0:
                continue
            g0, g1, g2 = apply3(p, shape[n, k, 0], shape[n, k, 1], shape[n, k, 2])
            if ks != 0.0:
                c = ks * residual_weight[n, k]
                r0, r1, r2, _, _, _ = node_residual(x, X, i, j, f)
                g0 += c * r0
                g1 += c * r1
                g2 += c * r2
                s0 += c * r0
                s1 += c * r1
                s2 += c * r2
            forces_out[j, 0] -= v * g0
            forces_out[j, 1] -= v * g1
            forces_out[j, 2] -= v * g2
        g0, g1, g2 = apply3(p, self_shape[n, 0], self_shape[n, 1], self_shape[n, 2])
        forces_out[i, 0] -= v * (g0 - s0)
        forces_out[i, 1] -= v * (g1 - s1)
        forces_out[i, 2] -= v * (g2 - s2)


@njit(cache=True, parallel=prange_only())
def interpolate(
    x,
    X,
    node_points,
    node_active,
    support,
    gradients,
    rest_gradient,
    follower_rest,
    follower_nodes,
    follower_out,
):
    """Positions (F, 3) m of follower points driven by nodes (Müller et al. 2004 Sect. 5).

    ``x_p = sum_i omega_i (x_i + G_i (X_p - X_i)) / sum_i omega_i`` over the node slots
    ``follower_nodes`` (F, K) int64 (-1 empty) of each follower, with rest positions
    ``follower_rest`` (F, 3) m, poly6 weights ``omega_i`` of ``|X_p - X_i|`` for the node's
    support, and ``G_i = F_i + I - F0_i`` from ``gradients`` (N, 3, 3)
    (:func:`deformation_gradients`): ``F_i`` itself for a well-conditioned node, the rest
    directions kept where the node's moment matrix was regularised. Exact for affine motion.
    A follower outside every listed node's support takes equal weights over its active listed
    nodes; one with no active listed node is left as it is.
    """
    for p in prange(follower_rest.shape[0]):
        weight_sum = 0.0
        count = 0
        s0 = s1 = s2 = 0.0
        u0 = u1 = u2 = 0.0
        for k in range(follower_nodes.shape[1]):
            n = follower_nodes[p, k]
            if n < 0 or not node_active[n]:
                continue
            i = node_points[n]
            r0 = follower_rest[p, 0] - X[i, 0]
            r1 = follower_rest[p, 1] - X[i, 1]
            r2 = follower_rest[p, 2] - X[i, 2]
            # (G_i - I) r = (F_i - F0_i) r, added to x_i + r.
            y0 = x[i, 0] + r0
            y1 = x[i, 1] + r1
            y2 = x[i, 2] + r2
            for c in range(3):
                rc = r0 if c == 0 else (r1 if c == 1 else r2)
                y0 += (gradients[n, 0, c] - rest_gradient[n, 0, c]) * rc
                y1 += (gradients[n, 1, c] - rest_gradient[n, 1, c]) * rc
                y2 += (gradients[n, 2, c] - rest_gradient[n, 2, c]) * rc
            weight = poly6(r0 * r0 + r1 * r1 + r2 * r2, support[n])
            weight_sum += weight
            s0 += weight * y0
            s1 += weight * y1
            s2 += weight * y2
            count += 1
            u0 += y0
            u1 += y1
            u2 += y2
        if weight_sum > 0.0:
            follower_out[p, 0] = s0 / weight_sum
            follower_out[p, 1] = s1 / weight_sum
            follower_out[p, 2] = s2 / weight_sum
        elif count > 0:
            follower_out[p, 0] = u0 / count
            follower_out[p, 1] = u1 / count
            follower_out[p, 2] = u2 / count


class NodeMultiplier(IntEnum):
    """Columns of the XPBD multipliers ``multipliers`` (N, 8) of :func:`solve_nodes`."""

    STRAIN_00 = 0
    STRAIN_11 = 1
    STRAIN_22 = 2
    STRAIN_12 = 3
    STRAIN_02 = 4
    STRAIN_01 = 5
    TRACE = 6
    VOLUME = 7


MULTIPLIER_COLUMNS = len(NodeMultiplier)
_TRACE = int(NodeMultiplier.TRACE)
_VOLUME = int(NodeMultiplier.VOLUME)


@njit(cache=True)
def solve_nodes(
    x,
    x_start,
    w,
    X,
    node_points,
    node_active,
    neighbors,
    shape,
    self_shape,
    rest_gradient,
    residual_weight,
    volumes,
    mu,
    lam,
    kv,
    ks,
    gamma,
    inv_h2,
    multipliers,
    residual_multipliers,
):
    """One Gauss-Seidel sweep of the nodes' XPBD constraints over the active slots, serial, in
    slot order (deterministic). Moves ``x`` (P, 3) m in place; no allocation.

    Per node, the energy ``v (Psi + kv/2 (det F - J0)^2 + ks/2 sum_j c_j |r_j|^2)`` of
    :func:`node_energy` is split into constraints whose squares, over their compliances, sum to
    it (in the manner of Macklin & Müller 2021; the module docstring compares the alternative):

    * ``det F - J0``, compliance ``1 / (kv v)`` (column VOLUME);
    * the six Mandel components of ``E``, compliance ``1 / (2 mu v)``, and ``tr E``,
      compliance ``1 / (lam v)`` (columns STRAIN_00..STRAIN_01, TRACE): ``Psi = mu E:E +
      lam/2 tr(E)^2``;
    * per neighbour j, the residual vector ``r_j = x_j - x_i - F X_ij``, compliance
      ``1 / (ks v c_j)`` (``residual_multipliers`` (N, K, 3)): a zero-length spring from the
      neighbour to where the node's fit puts it, moving only ``x_j`` and ``x_i``. Its full
      gradient also moves every neighbour through ``F``, but that part sums to ``ks v R d_l``
      with ``R = sum_j c_j r_j X_ij^T = 0`` (F is the least-squares fit), so the converged
      state is the same.

    The first eight are solved on the 3x3 level (:func:`gradient_step`) after one pass over the
    neighbours that forms ``F`` and ``M``; a second pass applies their move and projects the
    residual springs one by one, keeping ``F`` up to date. A modulus that is not positive
    switches its constraints off.

    ``w`` (P,) 1/kg; ``inv_h2`` = 1/h^2 for the substep h (s). ``gamma = beta / h`` is
    Rayleigh (stiffness-proportional) damping with damping time ``beta`` (s), Macklin et al.
    2016 eq. 26, as in ``metacut.sim.xpbd.kernels.solve_links``; it needs ``x_start`` (P, 3),
    the positions at the substep start (not read when ``gamma == 0``). ``multipliers`` (N, 8),
    columns :class:`NodeMultiplier`, and ``residual_multipliers`` (N, K, 3) are the
    accumulated lambdas: the caller zeroes both at the start of every substep and keeps them
    over that substep's sweeps.
    """
    zero = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for n in range(node_points.shape[0]):
        if not node_active[n]:
            continue
        v = volumes[n]
        if not v > 0.0:
            continue
        i = node_points[n]
        wi = w[i]
        # Pass 1: F and M = sum_j w_j d_j d_j^T (the node's own point included).
        e0, e1, e2 = self_shape[n, 0], self_shape[n, 1], self_shape[n, 2]
        m00 = wi * e0 * e0
        m11 = wi * e1 * e1
        m22 = wi * e2 * e2
        m12 = wi * e1 * e2
        m02 = wi * e0 * e2
        m01 = wi * e0 * e1
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]
        f00 = f01 = f02 = f10 = f11 = f12 = f20 = f21 = f22 = 0.0
        for k in range(neighbors.shape[1]):
            j = neighbors[n, k]
            if j < 0:
                continue
            wj = w[j]
            d0, d1, d2 = shape[n, k, 0], shape[n, k, 1], shape[n, k, 2]
            u0 = x[j, 0] - xi0
            u1 = x[j, 1] - xi1
            u2 = x[j, 2] - xi2
            f00 += u0 * d0
            f01 += u0 * d1
            f02 += u0 * d2
            f10 += u1 * d0
            f11 += u1 * d1
            f12 += u1 * d2
            f20 += u2 * d0
            f21 += u2 * d1
            f22 += u2 * d2
            m00 += wj * d0 * d0
            m11 += wj * d1 * d1
            m22 += wj * d2 * d2
            m12 += wj * d1 * d2
            m02 += wj * d0 * d2
            m01 += wj * d0 * d1
        if m00 + m11 + m22 == 0.0:
            continue  # nothing around this node can move
        f = (f00, f01, f02, f10, f11, f12, f20, f21, f22)
        m = (m00, m11, m22, m12, m02, m01)
        fs = f
        if gamma != 0.0:
            fs = node_gradient(x_start, node_points, neighbors, shape, n)
        c0, j0 = rest_metric(rest_gradient, n)
        # The 3x3-level constraints: volume, strain, trace; T collects sum dlambda dC/dF.
        t = zero
        if kv > 0.0:
            det, cof = determinant_cofactor(f)
            dl, f, t = gradient_step(
                f, fs, t, cof, m, det - j0, multipliers[n, _VOLUME], inv_h2 / (kv * v), gamma
            )
            multipliers[n, _VOLUME] += dl
        for component in range(_TRACE + 1):
            modulus = lam if component == _TRACE else 2.0 * mu
            if not modulus > 0.0:
                continue
            c, g = strain_constraint(f, c0, component)
            dl, f, t = gradient_step(
                f, fs, t, g, m, c, multipliers[n, component], inv_h2 / (modulus * v), gamma
            )
            multipliers[n, component] += dl
        # Pass 2: apply the move w_j T d_j, then project each residual spring.
        ti0, ti1, ti2 = apply3(t, e0, e1, e2)
        yi0 = xi0 + wi * ti0
        yi1 = xi1 + wi * ti1
        yi2 = xi2 + wi * ti2
        for k in range(neighbors.shape[1]):
            j = neighbors[n, k]
            if j < 0:
                continue
            wj = w[j]
            d0, d1, d2 = shape[n, k, 0], shape[n, k, 1], shape[n, k, 2]
            tj0, tj1, tj2 = apply3(t, d0, d1, d2)
            y0 = x[j, 0] + wj * tj0
            y1 = x[j, 1] + wj * tj1
            y2 = x[j, 2] + wj * tj2
            stiffness = ks * v * residual_weight[n, k]
            if stiffness > 0.0 and wj + wi > 0.0:
                q0 = X[j, 0] - X[i, 0]
                q1 = X[j, 1] - X[i, 1]
                q2 = X[j, 2] - X[i, 2]
                g0, g1, g2 = apply3(f, q0, q1, q2)
                r0 = y0 - yi0 - g0
                r1 = y1 - yi1 - g1
                r2 = y2 - yi2 - g2
                alpha_tilde = inv_h2 / stiffness
                inverse = 1.0 / ((1.0 + gamma) * (wj + wi) + alpha_tilde)
                b0 = r0 + alpha_tilde * residual_multipliers[n, k, 0]
                b1 = r1 + alpha_tilde * residual_multipliers[n, k, 1]
                b2 = r2 + alpha_tilde * residual_multipliers[n, k, 2]
                if gamma != 0.0:
                    # Rate r - r_start: r is linear in the positions.
                    h0, h1, h2 = apply3(fs, q0, q1, q2)
                    b0 += gamma * (r0 - (x_start[j, 0] - x_start[i, 0] - h0))
                    b1 += gamma * (r1 - (x_start[j, 1] - x_start[i, 1] - h1))
                    b2 += gamma * (r2 - (x_start[j, 2] - x_start[i, 2] - h2))
                l0 = -b0 * inverse
                l1 = -b1 * inverse
                l2 = -b2 * inverse
                residual_multipliers[n, k, 0] += l0
                residual_multipliers[n, k, 1] += l1
                residual_multipliers[n, k, 2] += l2
                y0 += wj * l0
                y1 += wj * l1
                y2 += wj * l2
                yi0 -= wi * l0
                yi1 -= wi * l1
                yi2 -= wi * l2
                # dF = dx_j d_j^T + dx_i d_i^T with dx_j = w_j l, dx_i = -w_i l.
                a0, a1, a2 = wj * d0 - wi * e0, wj * d1 - wi * e1, wj * d2 - wi * e2
                f = (
                    f[0] + l0 * a0,
                    f[1] + l0 * a1,
                    f[2] + l0 * a2,
                    f[3] + l1 * a0,
                    f[4] + l1 * a1,
                    f[5] + l1 * a2,
                    f[6] + l2 * a0,
                    f[7] + l2 * a1,
                    f[8] + l2 * a2,
                )
            if wj != 0.0:
                x[j, 0] = y0
                x[j, 1] = y1
                x[j, 2] = y2
        if wi != 0.0:
            x[i, 0] = yi0
            x[i, 1] = yi1
            x[i, 2] = yi2
