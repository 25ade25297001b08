"""Numba kernels of the XPBD sphere solver: one pass over the model each, no allocation.

Argument groups follow the house grammar: the passes take the typed bundles of
``metacut.sim.xpbd.bundles`` (``body``: BodyArrays, ``nodes``: NodeArrays, ``state``:
StateArrays, ``control``: ControlArrays, ``work``: WorkArrays, ``settings``: Settings), in that
order, then scalars; each unpacks the arrays it uses into locals before its loops. The small
constraint sweeps used on more than one set of arrays (links, attachments) and the pure math
helpers take arrays. Passes are Gauss-Seidel sweeps; the orchestration is
:func:`advance_frame`, called once per frame by ``SolverXPBD``.

The body is split into ``SOLVER_PARTS`` parts (``metacut.model.body``): the links and clusters
inside each part touch only that part's points, so :func:`sweep` runs the parts side by side
(one thread each, :func:`parts_side_by_side`) and then the few constraints between the parts. The arithmetic
order depends only on the model, never on the thread count or timing, so results are
reproducible bit for bit (and the same with ``NUMBA_DISABLE_JIT=1``).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numba import njit, prange

from metacut.model.body import SOLVER_PARTS
from metacut.sim.mls.kernels import solve_nodes
from metacut.sim.parallel import prange_only
from metacut.sim.xpbd.constraints import (
    closest_on_segment,
    determinant9,
    extract_rotation,
    inverse_inertia,
    solve_symmetric3,
    xpbd_delta_lambda,
)

PROBE = 1
NO_CONTACT = -1
TABLE_CONTACT = -2

#: Options of the kernels only other kernels call: no Python or C entry point is built (each
#: would unpack every array of the bundles, a large share of the cold compile), and no reference
#: counting: they allocate nothing, and numba would otherwise increment and decrement every
#: array of the bundles they take at each call (atomics the two threads share). A kernel here
#: that allocates fails to compile.
INTERNAL = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True, "_nrt": False}


@njit(cache=True, **INTERNAL)
def predict(x, v, x_prev, w, gravity, point_forces, h):
    """Symplectic Euler prediction of every free point under gravity (3,) m/s^2 and the
    external point forces (P, 3) N (dead loads); stores the start positions."""
    for p in range(x.shape[0]):
        for k in range(3):
            x_prev[p, k] = x[p, k]
        if w[p] > 0.0:
            for k in range(3):
                v[p, k] += h * (gravity[k] + w[p] * point_forces[p, k])
                x[p, k] += h * v[p, k]


#: Columns of the per-link work array ``link_work`` (L, 8): rest length (m), alpha~ = compliance
#: / h^2, the inverse XPBD denominator, the unit start direction (3), the start length (m), and
#: the multiplier lambda. One row per link keeps a sweep on one stream of memory.
LINK_REST, LINK_ALPHA, LINK_INVERSE, LINK_NX, LINK_NY, LINK_NZ, LINK_START, LINK_LAMBDA = range(8)


@njit(cache=True, parallel=prange_only())
def link_frame_start(w, link_points, rest_lengths, compliances, inv_h2, gamma, link_work):
    """Fill the frame-constant columns of ``link_work``: rest length, ``alpha~`` and the XPBD
    denominator of a unit gradient ``1 / ((1 + gamma)(w_p + w_q) + alpha~)`` (the inverse masses
    and the substep are fixed over a frame); 0 where both ends are held and the link is hard
    (then it is skipped)."""
    for e in prange(link_points.shape[0]):
        alpha_tilde = compliances[e] * inv_h2
        denominator = (1.0 + gamma) * (w[link_points[e, 0]] + w[link_points[e, 1]]) + alpha_tilde
        link_work[e, LINK_REST] = rest_lengths[e]
        link_work[e, LINK_ALPHA] = alpha_tilde
        link_work[e, LINK_INVERSE] = 1.0 / denominator if denominator > 0.0 else 0.0


@njit(cache=True)
def solve_links(x, x_start, w, link_points, link_work, gamma, first, start, stop):
    """Distance constraints ``C = |x_p - x_q| - l`` on links ``start:stop`` (one sweep).

    The correction runs along the link's unit direction at the start of the substep, ``n``
    (computed in the ``first`` sweep of the substep, which also starts lambda at 0, and kept in
    ``link_work``). Every correction then has ``sum m x_start x dx = 0``, so angular momentum is
    conserved exactly (with the current direction it is kept only to first order in h). A unit
    gradient also bounds each correction's effect on C by C itself (``|n . n_now| <= 1``), so a
    link squeezed or turned within the substep cannot be overcorrected. Rayleigh damping is
    folded in (Macklin et al. 2016 eq. 26): ``gamma = beta / h`` for a stiffness-proportional
    damping time beta, ``dlambda = (-C - alpha~ lambda - gamma n . (dx_p - dx_q)) / ((1 +
    gamma) w_sum + alpha~)``, with ``n . (dx_p - dx_q) = n . (x_p - x_q) - |s|`` for the start
    difference ``s``; rigid motion is not damped.

    A link that has turned by more than 60 degrees within the substep (``n . n_now < 1/2``: a
    short link of a small sphere moving fast) is corrected along its current direction instead.
    Along the start direction such a correction shrinks C by only ``n . n_now`` of what it
    should, and for a link turned past 90 degrees it grows C, which the next sweeps feed back.
    """
    for e in range(start, stop):
        inverse_denominator = link_work[e, LINK_INVERSE]
        if inverse_denominator == 0.0:
            continue
        p = link_points[e, 0]
        q = link_points[e, 1]
        if first:
            sx = x_start[p, 0] - x_start[q, 0]
            sy = x_start[p, 1] - x_start[q, 1]
            sz = x_start[p, 2] - x_start[q, 2]
            start_length = np.sqrt(sx * sx + sy * sy + sz * sz)
            inv = 1.0 / start_length if start_length > 1e-15 else 0.0
            nx = sx * inv
            ny = sy * inv
            nz = sz * inv
            link_work[e, LINK_NX] = nx
            link_work[e, LINK_NY] = ny
            link_work[e, LINK_NZ] = nz
            link_work[e, LINK_START] = start_length
            lam = 0.0
        else:
            nx = link_work[e, LINK_NX]
            ny = link_work[e, LINK_NY]
            nz = link_work[e, LINK_NZ]
            start_length = link_work[e, LINK_START]
            lam = link_work[e, LINK_LAMBDA]
        dx = x[p, 0] - x[q, 0]
        dy = x[p, 1] - x[q, 1]
        dz = x[p, 2] - x[q, 2]
        d = np.sqrt(dx * dx + dy * dy + dz * dz)
        along = dx * nx + dy * ny + dz * nz
        rate = along - start_length
        if along < 0.5 * d:
            nx = dx / d
            ny = dy / d
            nz = dz / d
        dl = (
            link_work[e, LINK_REST] - d - link_work[e, LINK_ALPHA] * lam - gamma * rate
        ) * inverse_denominator
        link_work[e, LINK_LAMBDA] = lam + dl
        x[p, 0] += w[p] * dl * nx
        x[p, 1] += w[p] * dl * ny
        x[p, 2] += w[p] * dl * nz
        x[q, 0] -= w[q] * dl * nx
        x[q, 1] -= w[q] * dl * ny
        x[q, 2] -= w[q] * dl * nz


@njit(cache=True, **INTERNAL)
def cluster_gradient(x, cluster_points, cluster_shape, start, stop):
    """``F = sum_p x_p D_p^T`` over one cluster, as nine scalars (row major)."""
    f00 = f01 = f02 = f10 = f11 = f12 = f20 = f21 = f22 = 0.0
    for c in range(start, stop):
        p = cluster_points[c]
        x0, x1, x2 = x[p, 0], x[p, 1], x[p, 2]
        d0, d1, d2 = cluster_shape[c, 0], cluster_shape[c, 1], cluster_shape[c, 2]
        f00 += x0 * d0
        f01 += x0 * d1
        f02 += x0 * d2
        f10 += x1 * d0
        f11 += x1 * d1
        f12 += x1 * d2
        f20 += x2 * d0
        f21 += x2 * d1
        f22 += x2 * d2
    return f00, f01, f02, f10, f11, f12, f20, f21, f22


@njit(cache=True, **INTERNAL)
def volume_terms(f00, f01, f02, f10, f11, f12, f20, f21, f22):
    """``det F`` and the cofactor matrix ``d det F / dF`` (nine scalars, row major)."""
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
    return det, c00, c01, c02, c10, c11, c12, c20, c21, c22


class PartPass(IntEnum):
    """The passes :func:`parts_side_by_side` runs on each solver part."""

    SUBSTEP_START = 0
    SWEEP = 1
    SPHERE_FRAMES = 2


# Reference counting stays on here, for numba's parallel launch.
@njit(cache=True, parallel=prange_only(), no_cpython_wrapper=True, no_cfunc_wrapper=True)
def parts_side_by_side(kind, body, state, work, flag, inv_h2, gamma, first):
    """Run the pass ``kind`` (PartPass) on the solver parts side by side, one thread each.

    One loop for the three passes: numba outlines a ``prange`` body into a gufunc that takes
    every array of the bundles it sees as a parameter, about 2 s of cold compile per loop.
    ``flag`` is the pass's switch: ``use_shell_volumes`` for SUBSTEP_START, ``laplacian`` for
    SWEEP (which also reads ``inv_h2``, ``gamma`` and ``first``), ``bulge`` for SPHERE_FRAMES. The
    other passes give ``flag`` again for ``first``: every call must pass the same types, and a
    literal ``False`` would type (and compile) the loop a second time. Bundles are read in the
    functions the loop calls, never indexed in the loop itself (numba#7135: writes there can
    be lost).
    """
    for part in prange(SOLVER_PARTS):
        _part_pass(kind, body, state, work, flag, inv_h2, gamma, first, np.int64(part))


@njit(cache=True, **INTERNAL)
def _part_pass(kind, body, state, work, flag, inv_h2, gamma, first, part):
    if kind == PartPass.SUBSTEP_START:
        _substep_start_group(
            body,
            work,
            flag,
            body.cluster_part_offsets[part],
            body.cluster_part_offsets[part + 1],
        )
    elif kind == PartPass.SWEEP:
        _sweep_group(body, state, work, inv_h2, gamma, first, flag, part)
    else:
        count = body.cluster_offsets.shape[0] - 1
        _sphere_frames(
            body,
            state,
            flag,
            work.frame_scratch[part, 0],
            part * count // SOLVER_PARTS,
            (part + 1) * count // SOLVER_PARTS,
        )


@njit(cache=True, **INTERNAL)
def substep_start(body, state, work, use_shell_volumes):
    """The gradients the sweeps of a substep share, from the positions at its start
    (``work.x_prev``).

    Per cluster: ``cof(F)`` (S, 9) and ``sum_p w_p |cof D_p|^2`` (S,) for the volume
    constraints; the Laplacian group's frame (S, 12): the start Laplacian ``c_m - mean_j c_j``,
    the group's centre of mass and its inverse inertia (six entries) about it; and, when
    ``use_shell_volumes``, the shells' volume gradient ``sum_i V_i cof_i D_p`` (P, 3). Start
    gradients keep angular momentum exactly (like the links' start directions) and save a pass
    per sweep.
    The parts run side by side (each scatters into its own points), then the clusters between.
    The per-cluster rows (here, and the multipliers of the sweeps) are indexed by the cluster's
    place ``k`` in ``cluster_order``, not by its sphere, so each part's rows are contiguous and
    the two threads never write the same cache line (indexed by sphere, a frame took about 3 % longer).
    """
    work.gradient[:, :] = 0.0
    parts_side_by_side(
        PartPass.SUBSTEP_START, body, state, work, use_shell_volumes, 0.0, 0.0, use_shell_volumes
    )
    _substep_start_group(
        body,
        work,
        use_shell_volumes,
        body.cluster_part_offsets[SOLVER_PARTS],
        body.cluster_part_offsets[SOLVER_PARTS + 1],
    )


@njit(cache=True, **INTERNAL)
def _substep_start_group(body, work, use_shell_volumes, first, last):
    x_start = work.x_prev
    w = work.w
    cluster_offsets = body.cluster_offsets
    cluster_points = body.cluster_points
    cluster_shape = body.cluster_shape
    cluster_volumes = body.cluster_volumes
    cluster_order = body.cluster_order
    cofactors = work.cofactors
    norms = work.cofactor_norms
    gradient = work.gradient
    for k in range(first, last):
        i = cluster_order[k]
        start = cluster_offsets[i]
        stop = cluster_offsets[i + 1]
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = cluster_gradient(
            x_start, cluster_points, cluster_shape, start, stop
        )
        _, c00, c01, c02, c10, c11, c12, c20, c21, c22 = volume_terms(
            f00, f01, f02, f10, f11, f12, f20, f21, f22
        )
        cofactors[k, 0], cofactors[k, 1], cofactors[k, 2] = c00, c01, c02
        cofactors[k, 3], cofactors[k, 4], cofactors[k, 5] = c10, c11, c12
        cofactors[k, 6], cofactors[k, 7], cofactors[k, 8] = c20, c21, c22
        volume = cluster_volumes[i]
        total = 0.0
        for c in range(start, stop):
            p = cluster_points[c]
            d0, d1, d2 = cluster_shape[c, 0], cluster_shape[c, 1], cluster_shape[c, 2]
            g0 = c00 * d0 + c01 * d1 + c02 * d2
            g1 = c10 * d0 + c11 * d1 + c12 * d2
            g2 = c20 * d0 + c21 * d1 + c22 * d2
            total += w[p] * (g0 * g0 + g1 * g1 + g2 * g2)
            if use_shell_volumes:
                gradient[p, 0] += volume * g0
                gradient[p, 1] += volume * g1
                gradient[p, 2] += volume * g2
        norms[k] = total
        _laplacian_frame(
            x_start,
            body.point_masses,
            body.sphere_centre_points,
            body.sphere_neighbor_offsets,
            body.sphere_neighbor_indices,
            i,
            k,
            work.laplacian_frames,
        )


@njit(cache=True, **INTERNAL)
def _laplacian_frame(x, masses, centre_points, neighbor_offsets, neighbor_indices, m, slot, frames):
    """Sphere m's Laplacian group (its centre and its neighbours' centres) at ``x``: the
    Laplacian ``c_m - mean_j c_j``, the centre of mass, and the inverse inertia about it
    (second moments taken about ``c_m`` first, which keeps the subtraction well conditioned)."""
    start = neighbor_offsets[m]
    stop = neighbor_offsets[m + 1]
    pm = centre_points[m]
    ox, oy, oz = x[pm, 0], x[pm, 1], x[pm, 2]
    total = masses[pm]
    sx = sy = sz = 0.0
    mx = my = mz = 0.0
    sxx = sxy = sxz = syy = syz = szz = 0.0
    for k in range(start, stop):
        q = centre_points[neighbor_indices[k]]
        m_q = masses[q]
        rx, ry, rz = x[q, 0] - ox, x[q, 1] - oy, x[q, 2] - oz
        sx += rx
        sy += ry
        sz += rz
        total += m_q
        mx += m_q * rx
        my += m_q * ry
        mz += m_q * rz
        sxx += m_q * rx * rx
        sxy += m_q * rx * ry
        sxz += m_q * rx * rz
        syy += m_q * ry * ry
        syz += m_q * ry * rz
        szz += m_q * rz * rz
    n = stop - start
    inv_n = 1.0 / n if n > 0 else 0.0
    frames[slot, 0] = -sx * inv_n
    frames[slot, 1] = -sy * inv_n
    frames[slot, 2] = -sz * inv_n
    if total > 0.0:
        cx, cy, cz = mx / total, my / total, mz / total
    else:
        cx, cy, cz = 0.0, 0.0, 0.0
    frames[slot, 3] = ox + cx
    frames[slot, 4] = oy + cy
    frames[slot, 5] = oz + cz
    # Second moments about the centre of mass, then the inertia tensor r^2 I - r r^T.
    xx = sxx - total * cx * cx
    xy = sxy - total * cx * cy
    xz = sxz - total * cx * cz
    yy = syy - total * cy * cy
    yz = syz - total * cy * cz
    zz = szz - total * cz * cz
    a00, a01, a02, a11, a12, a22 = inverse_inertia(yy + zz, -xy, -xz, xx + zz, -yz, xx + yy)
    frames[slot, 6] = a00
    frames[slot, 7] = a01
    frames[slot, 8] = a02
    frames[slot, 9] = a11
    frames[slot, 10] = a12
    frames[slot, 11] = a22


@njit(cache=True, **INTERNAL)
def solve_cluster_volumes(body, state, work, inv_h2, first, last):
    """Volume constraints ``C_i = det F_i - 1`` on clusters ``cluster_order[first:last]`` (one
    sweep).

    ``grad_p C = cof(F) D_p`` with ``cof`` from :func:`substep_start`; ``work.cofactors``,
    ``work.cofactor_norms`` and ``work.lam_volumes`` are indexed by place ``k`` in the order.
    """
    x = state.point_positions
    w = work.w
    cluster_offsets = body.cluster_offsets
    cluster_points = body.cluster_points
    cluster_shape = body.cluster_shape
    rest_dets = body.cluster_rest_dets
    compliances = body.volume_compliances
    cofactors = work.cofactors
    norms = work.cofactor_norms
    lam = work.lam_volumes
    order = body.cluster_order
    for k in range(first, last):
        i = order[k]
        if not np.isfinite(compliances[i]):
            continue
        start = cluster_offsets[i]
        stop = cluster_offsets[i + 1]
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = cluster_gradient(
            x, cluster_points, cluster_shape, start, stop
        )
        det = determinant9(f00, f01, f02, f10, f11, f12, f20, f21, f22)
        alpha_tilde = compliances[i] * inv_h2
        dl = xpbd_delta_lambda(det - rest_dets[i], lam[k], norms[k], alpha_tilde)
        lam[k] += dl
        c00, c01, c02 = cofactors[k, 0], cofactors[k, 1], cofactors[k, 2]
        c10, c11, c12 = cofactors[k, 3], cofactors[k, 4], cofactors[k, 5]
        c20, c21, c22 = cofactors[k, 6], cofactors[k, 7], cofactors[k, 8]
        for c in range(start, stop):
            p = cluster_points[c]
            s = w[p] * dl
            d0, d1, d2 = cluster_shape[c, 0], cluster_shape[c, 1], cluster_shape[c, 2]
            x[p, 0] += s * (c00 * d0 + c01 * d1 + c02 * d2)
            x[p, 1] += s * (c10 * d0 + c11 * d1 + c12 * d2)
            x[p, 2] += s * (c20 * d0 + c21 * d1 + c22 * d2)


@njit(cache=True, **INTERNAL)
def solve_shell_volumes(body, state, work, compliance, inv_h2):
    """One constraint per shell (connected piece) on its summed cluster volume,
    ``C_s = sum_{i in s} V_i (det F_i - 1)``, of compliance ``compliance sum_{i in s} V_i``,
    with the gradient ``sum_i V_i cof_i D_p`` (P, 3) from :func:`substep_start` (a cluster's
    points are all of its sphere's shell) and the multipliers ``work.lam_shell_volumes`` (shells,);
    ``work.shell_volume_sums`` (shells, 4) holds each shell's C, gradient norm, volume and
    multiplier increment.
    One constraint over all pieces let a bad cluster in one move every other (a settle that
    diverged in one piece took every point to 1e42 m), and let one piece's loss of volume
    pass for another's gain. Serial: it runs once per substep, and a parallel loop here cost
    more compile time than it saved."""
    x = state.point_positions
    w = work.w
    cluster_offsets = body.cluster_offsets
    cluster_points = body.cluster_points
    cluster_shape = body.cluster_shape
    rest_dets = body.cluster_rest_dets
    cluster_volumes = body.cluster_volumes
    point_shells = body.point_shells
    centre_points = body.sphere_centre_points
    gradient = work.gradient
    lam = work.lam_shell_volumes
    sums = work.shell_volume_sums
    sums[:, :] = 0.0
    for i in range(cluster_offsets.shape[0] - 1):
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = cluster_gradient(
            x, cluster_points, cluster_shape, cluster_offsets[i], cluster_offsets[i + 1]
        )
        det = determinant9(f00, f01, f02, f10, f11, f12, f20, f21, f22)
        s = point_shells[centre_points[i]]
        sums[s, 0] += cluster_volumes[i] * (det - rest_dets[i])
        sums[s, 2] += cluster_volumes[i]
    for p in range(x.shape[0]):
        s = point_shells[p]
        sums[s, 1] += w[p] * (gradient[p, 0] ** 2 + gradient[p, 1] ** 2 + gradient[p, 2] ** 2)
    for s in range(sums.shape[0]):
        dl = xpbd_delta_lambda(sums[s, 0], lam[s], sums[s, 1], compliance * sums[s, 2] * inv_h2)
        lam[s] += dl
        sums[s, 3] = dl
    for p in range(x.shape[0]):
        dl = sums[point_shells[p], 3]
        for a in range(3):
            x[p, a] += w[p] * gradient[p, a] * dl


@njit(cache=True)
def sphere_frames(body, state, work, bulge):
    """Each sphere's rotation (polar part of its cluster's deformation gradient, warm-started)
    and, when ``bulge``, its radius by Pan's local volume rule (eq. 12): ``r = r0 (d / d')^(1/2)``
    with ``d = sum_j |c_j - c_s|`` over its neighbours at rest and now, so compressed
    neighbourhoods bulge and stretched ones thin.

    Halves of the spheres run side by side; ``work.frame_scratch`` is a (SOLVER_PARTS, 4, 3, 3)
    work array, of which each half uses ``[part, 0]`` (the padding keeps the halves' scratch on
    separate cache lines).
    """
    parts_side_by_side(PartPass.SPHERE_FRAMES, body, state, work, bulge, 0.0, 0.0, bulge)


@njit(cache=True, **INTERNAL)
def _sphere_frames(body, state, bulge, f, first, last):
    x = state.point_positions
    cluster_offsets = body.cluster_offsets
    cluster_points = body.cluster_points
    cluster_shape = body.cluster_shape
    centre_points = body.sphere_centre_points
    neighbor_offsets = body.sphere_neighbor_offsets
    neighbor_indices = body.sphere_neighbor_indices
    rest_radii = body.sphere_rest_radii
    rest_spans = body.sphere_rest_spans
    quaternions = state.sphere_quaternions
    rotations = state.sphere_rotations
    radii = state.sphere_radii
    for i in range(first, last):
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = cluster_gradient(
            x, cluster_points, cluster_shape, cluster_offsets[i], cluster_offsets[i + 1]
        )
        f[0, 0], f[0, 1], f[0, 2] = f00, f01, f02
        f[1, 0], f[1, 1], f[1, 2] = f10, f11, f12
        f[2, 0], f[2, 1], f[2, 2] = f20, f21, f22
        extract_rotation(f, quaternions[i], rotations[i], 20)
        if not bulge:
            continue
        radii[i] = rest_radii[i]
        ps = centre_points[i]
        span = 0.0
        for k in range(neighbor_offsets[i], neighbor_offsets[i + 1]):
            q = centre_points[neighbor_indices[k]]
            span += np.sqrt(
                (x[q, 0] - x[ps, 0]) ** 2 + (x[q, 1] - x[ps, 1]) ** 2 + (x[q, 2] - x[ps, 2]) ** 2
            )
        if span > 0.0 and rest_spans[i] > 0.0:
            radii[i] = rest_radii[i] * np.sqrt(rest_spans[i] / span)


@njit(cache=True, **INTERNAL)
def solve_laplacian(body, state, work, inv_h2, first, last):
    """Rotation-aware Laplacian constraints on the centres of spheres
    ``cluster_order[first:last]`` (Pan eq. 9-11); ``work.lam_laplacian`` and
    ``work.laplacian_frames`` rows are indexed by place in the order.

    ``C_m = c_m - mean_j c_j - R_m L_m`` with gradient I on sphere m and -I/n on each neighbour.
    The goal ``R_m L_m`` turns with the neighbourhood, whose rotation depends on the positions;
    the rotational part of each correction (about the group's centre of mass) is removed, which
    is what that dependence contributes to first order, so the constraint exerts no net torque
    and angular momentum is kept. With the moves ``w_m d`` and ``-w_j d / n`` the correction's
    angular momentum is ``(c_m - mean_j c_j) x d`` at the substep's start; the group's inverse
    inertia and centre come from :func:`substep_start` (``laplacian_frames``).
    """
    x = state.point_positions
    x_start = work.x_prev
    w = work.w
    centre_points = body.sphere_centre_points
    neighbor_offsets = body.sphere_neighbor_offsets
    neighbor_indices = body.sphere_neighbor_indices
    laplacian_rest = body.laplacian_rest
    compliances = body.laplacian_compliances
    rotations = state.sphere_rotations
    laplacian_frames = work.laplacian_frames
    lam = work.lam_laplacian
    order = body.cluster_order
    for index in range(first, last):
        m = order[index]
        start = neighbor_offsets[m]
        stop = neighbor_offsets[m + 1]
        n = stop - start
        if n == 0 or not np.isfinite(compliances[m]):
            continue
        pm = centre_points[m]
        inv_n = 1.0 / n
        gradient_norm = w[pm]
        pinned = w[pm] == 0.0
        mx = my = mz = 0.0
        for k in range(start, stop):
            q = centre_points[neighbor_indices[k]]
            wq = w[q]
            gradient_norm += wq * inv_n * inv_n
            pinned = pinned or wq == 0.0
            mx += x[q, 0]
            my += x[q, 1]
            mz += x[q, 2]
        alpha_tilde = compliances[m] * inv_h2
        lx, ly, lz = laplacian_rest[m, 0], laplacian_rest[m, 1], laplacian_rest[m, 2]
        r = rotations[m]
        cx = x[pm, 0] - mx * inv_n - (r[0, 0] * lx + r[0, 1] * ly + r[0, 2] * lz)
        cy = x[pm, 1] - my * inv_n - (r[1, 0] * lx + r[1, 1] * ly + r[1, 2] * lz)
        cz = x[pm, 2] - mz * inv_n - (r[2, 0] * lx + r[2, 1] * ly + r[2, 2] * lz)
        dx = xpbd_delta_lambda(cx, lam[index, 0], gradient_norm, alpha_tilde)
        dy = xpbd_delta_lambda(cy, lam[index, 1], gradient_norm, alpha_tilde)
        dz = xpbd_delta_lambda(cz, lam[index, 2], gradient_norm, alpha_tilde)
        lam[index, 0] += dx
        lam[index, 1] += dy
        lam[index, 2] += dz
        ox = oy = oz = 0.0
        gx = gy = gz = 0.0
        if not pinned:
            frame = laplacian_frames[index]
            sx, sy, sz = frame[0], frame[1], frame[2]
            tx = sy * dz - sz * dy
            ty = sz * dx - sx * dz
            tz = sx * dy - sy * dx
            ox = frame[6] * tx + frame[7] * ty + frame[8] * tz
            oy = frame[7] * tx + frame[9] * ty + frame[10] * tz
            oz = frame[8] * tx + frame[10] * ty + frame[11] * tz
            gx, gy, gz = frame[3], frame[4], frame[5]
        _move_spun(x, x_start, pm, w[pm] * dx, w[pm] * dy, w[pm] * dz, ox, oy, oz, gx, gy, gz)
        for k in range(start, stop):
            q = centre_points[neighbor_indices[k]]
            s = -w[q] * inv_n
            _move_spun(x, x_start, q, s * dx, s * dy, s * dz, ox, oy, oz, gx, gy, gz)


@njit(cache=True, **INTERNAL)
def _move_spun(x, x_start, q, mx, my, mz, ox, oy, oz, gx, gy, gz):
    """``x_q += m - omega x (x_start_q - g)``: a move less the rigid spin ``omega`` about g."""
    rx, ry, rz = x_start[q, 0] - gx, x_start[q, 1] - gy, x_start[q, 2] - gz
    x[q, 0] += mx - (oy * rz - oz * ry)
    x[q, 1] += my - (oz * rx - ox * rz)
    x[q, 2] += mz - (ox * ry - oy * rx)


@njit(cache=True, **INTERNAL)
def sweep(body, state, work, inv_h2, gamma, first, laplacian):
    """One Gauss-Seidel sweep of links, cluster volumes and (when ``laplacian``) Laplacian
    coordinates: the parts side by side, then the constraints between them. The group index
    goes over as int64 both times, so ``_sweep_group`` compiles once (not also for the loop's
    uint64 and the literal 2: 1.4 s of cold compile)."""
    parts_side_by_side(PartPass.SWEEP, body, state, work, laplacian, inv_h2, gamma, first)
    _sweep_group(body, state, work, inv_h2, gamma, first, laplacian, np.int64(SOLVER_PARTS))


@njit(cache=True, **INTERNAL)
def _sweep_group(body, state, work, inv_h2, gamma, first, laplacian, group):
    """Links, volumes and Laplacian coordinates of one group (a part, or those between)."""
    solve_links(
        state.point_positions,
        work.x_prev,
        work.w,
        body.link_points,
        work.link_work,
        gamma,
        first,
        body.link_part_offsets[group],
        body.link_part_offsets[group + 1],
    )
    start = body.cluster_part_offsets[group]
    stop = body.cluster_part_offsets[group + 1]
    solve_cluster_volumes(body, state, work, inv_h2, start, stop)
    if laplacian:
        solve_laplacian(body, state, work, inv_h2, start, stop)


@njit(cache=True, **INTERNAL)
def solve_attachments(x, w, points, targets, compliances, lam, inv_h2):
    """Zero-length attachments of points to targets, per axis (soft pins and grasps)."""
    for g in range(points.shape[0]):
        p = points[g]
        if w[p] == 0.0:
            continue
        alpha_tilde = compliances[g] * inv_h2
        for a in range(3):
            dl = xpbd_delta_lambda(x[p, a] - targets[g, a], lam[g, a], w[p], alpha_tilde)
            lam[g, a] += dl
            x[p, a] += w[p] * dl


@njit(cache=True, **INTERNAL)
def solve_contacts(body, state, control, work):
    """Non-penetration of points with the table plane and probe capsules (hard, PBD).

    Records per point the contact it last met (tool index, TABLE_CONTACT or NO_CONTACT), the
    contact normal and the summed normal correction (m) for friction and reaction forces.
    """
    x = state.point_positions
    w = work.w
    point_radii = body.point_radii
    table_on = control.table_on
    table_height = control.table_height
    tool_kinds = control.tool_kinds
    tool_tips = work.tool_tips
    tool_axes = work.tool_axes
    tool_radii = control.tool_radii
    tool_lengths = control.tool_lengths
    contact_tools = work.contact_tools
    contact_normals = work.contact_normals
    contact_depths = work.contact_depths
    for p in range(x.shape[0]):
        if w[p] == 0.0:
            continue
        r = point_radii[p]
        if table_on:
            depth = table_height + r - x[p, 1]
            if depth > 0.0:
                x[p, 1] += depth
                contact_tools[p] = TABLE_CONTACT
                contact_normals[p, 0] = 0.0
                contact_normals[p, 1] = 1.0
                contact_normals[p, 2] = 0.0
                contact_depths[p] += depth
        for t in range(tool_kinds.shape[0]):
            if tool_kinds[t] != PROBE:
                continue
            cx, cy, cz = closest_on_segment(
                x[p, 0], x[p, 1], x[p, 2], tool_tips[t], tool_axes[t], tool_lengths[t]
            )
            dx = x[p, 0] - cx
            dy = x[p, 1] - cy
            dz = x[p, 2] - cz
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            reach = tool_radii[t] + r
            if d >= reach or d < 1e-12:
                continue
            depth = reach - d
            nx, ny, nz = dx / d, dy / d, dz / d
            x[p, 0] += depth * nx
            x[p, 1] += depth * ny
            x[p, 2] += depth * nz
            contact_tools[p] = t
            contact_normals[p, 0] = nx
            contact_normals[p, 1] = ny
            contact_normals[p, 2] = nz
            contact_depths[p] += depth


@njit(cache=True, **INTERNAL)
def apply_friction(body, state, control, work, inv_h2):
    """Coulomb friction on contacts (Macklin et al. 2014, position level) and the reaction.

    The tangential slip relative to the contact is cancelled when below ``mu depth`` (static)
    and shortened by ``mu depth`` otherwise. Adds the normal and friction reaction on each tool
    to ``state.tool_forces`` / ``state.tool_torques`` (N, N m; summed over the substeps).
    """
    x = state.point_positions
    x_prev = work.x_prev
    masses = body.point_masses
    contact_tools = work.contact_tools
    contact_normals = work.contact_normals
    contact_depths = work.contact_depths
    tool_moves = work.tool_moves
    tool_friction = control.tool_friction
    table_friction = control.table_friction
    tool_tips = work.tool_tips
    force_sum = state.tool_forces
    torque_sum = state.tool_torques
    for p in range(x.shape[0]):
        t = contact_tools[p]
        if t == NO_CONTACT:
            continue
        mu = table_friction
        mx = 0.0
        my = 0.0
        mz = 0.0
        if t >= 0:
            mu = tool_friction[t]
            mx, my, mz = tool_moves[t, 0], tool_moves[t, 1], tool_moves[t, 2]
        nx, ny, nz = contact_normals[p, 0], contact_normals[p, 1], contact_normals[p, 2]
        sx = x[p, 0] - x_prev[p, 0] - mx
        sy = x[p, 1] - x_prev[p, 1] - my
        sz = x[p, 2] - x_prev[p, 2] - mz
        sn = sx * nx + sy * ny + sz * nz
        tx, ty, tz = sx - sn * nx, sy - sn * ny, sz - sn * nz
        slip = np.sqrt(tx * tx + ty * ty + tz * tz)
        limit = mu * contact_depths[p]
        scale = 1.0
        if slip > limit and slip > 0.0:
            scale = limit / slip
        fx, fy, fz = -scale * tx, -scale * ty, -scale * tz
        x[p, 0] += fx
        x[p, 1] += fy
        x[p, 2] += fz
        if t >= 0:
            k = masses[p] * inv_h2
            ex = -k * (fx + contact_depths[p] * nx)
            ey = -k * (fy + contact_depths[p] * ny)
            ez = -k * (fz + contact_depths[p] * nz)
            force_sum[t, 0] += ex
            force_sum[t, 1] += ey
            force_sum[t, 2] += ez
            rx = x[p, 0] - tool_tips[t, 0]
            ry = x[p, 1] - tool_tips[t, 1]
            rz = x[p, 2] - tool_tips[t, 2]
            torque_sum[t, 0] += ry * ez - rz * ey
            torque_sum[t, 1] += rz * ex - rx * ez
            torque_sum[t, 2] += rx * ey - ry * ex


@njit(cache=True, **INTERNAL)
def update_velocities(x, x_prev, v, inv_h):
    """``v = (x - x_start) / h`` for every point (pinned ones included: moving pins move)."""
    for p in range(x.shape[0]):
        for k in range(3):
            v[p, k] = (x[p, k] - x_prev[p, k]) * inv_h


@njit(cache=True, **INTERNAL)
def damp_deformation(body, state, control, work, factor):
    """Damp each shell's velocities toward its rigid motion: ``v <- v_r + factor (v - v_r)``.

    ``v_r = v_cm + omega x (x - x_cm)`` with ``omega = I^-1 L``, fitted (mass-weighted) over the
    shell's points, or over its hard-pinned points only when it has any (a pinned body's only
    rigid motion is that of its pins: a body hanging still is damped toward rest, not toward a
    swing). A shell held by soft pins only (pins with ``w > 0``) is damped toward rest
    (``v_r = 0``): its swing on the pins' springs is their deformation. A free shell keeps its
    linear and angular momentum and its rigid motion exactly. ``work.shell_sums`` is a
    (shells, 22) work array, one row per shell.
    """
    x = state.point_positions
    v = state.point_velocities
    masses = body.point_masses
    w = work.w
    point_shells = body.point_shells
    pin_points = control.pin_points
    shell_sums = work.shell_sums
    shell_count = shell_sums.shape[0]
    shell_sums[:, :] = 0.0
    for p in range(x.shape[0]):
        # A held point: no inverse mass, yet mass (points without mass are empty slots).
        if w[p] == 0.0 and masses[p] > 0.0:
            shell_sums[point_shells[p], 19] = 1.0
    for k in range(pin_points.shape[0]):
        shell_sums[point_shells[pin_points[k]], 20] = 1.0
    for p in range(x.shape[0]):
        s = point_shells[p]
        if shell_sums[s, 19] > 0.0 and w[p] != 0.0:
            continue
        m = masses[p]
        if m == 0.0:
            continue
        shell_sums[s, 0] += m
        for a in range(3):
            shell_sums[s, 1 + a] += m * x[p, a]
            shell_sums[s, 4 + a] += m * v[p, a]
    for s in range(shell_count):
        total = shell_sums[s, 0]
        if total == 0.0:
            continue
        for a in range(6):
            shell_sums[s, 1 + a] /= total
    for p in range(x.shape[0]):
        s = point_shells[p]
        if shell_sums[s, 19] > 0.0 and w[p] != 0.0:
            continue
        m = masses[p]
        rx = x[p, 0] - shell_sums[s, 1]
        ry = x[p, 1] - shell_sums[s, 2]
        rz = x[p, 2] - shell_sums[s, 3]
        ux = v[p, 0] - shell_sums[s, 4]
        uy = v[p, 1] - shell_sums[s, 5]
        uz = v[p, 2] - shell_sums[s, 6]
        shell_sums[s, 7] += m * (ry * uz - rz * uy)
        shell_sums[s, 8] += m * (rz * ux - rx * uz)
        shell_sums[s, 9] += m * (rx * uy - ry * ux)
        r2 = rx * rx + ry * ry + rz * rz
        shell_sums[s, 10] += m * (r2 - rx * rx)
        shell_sums[s, 11] -= m * rx * ry
        shell_sums[s, 12] -= m * rx * rz
        shell_sums[s, 13] += m * (r2 - ry * ry)
        shell_sums[s, 14] -= m * ry * rz
        shell_sums[s, 15] += m * (r2 - rz * rz)
    for s in range(shell_count):
        i00, i01, i02 = shell_sums[s, 10], shell_sums[s, 11], shell_sums[s, 12]
        i11, i12, i22 = shell_sums[s, 13], shell_sums[s, 14], shell_sums[s, 15]
        lx, ly, lz = shell_sums[s, 7], shell_sums[s, 8], shell_sums[s, 9]
        ox, oy, oz = solve_symmetric3(i00, i01, i02, i11, i12, i22, lx, ly, lz)
        shell_sums[s, 16] = ox
        shell_sums[s, 17] = oy
        shell_sums[s, 18] = oz
        if shell_sums[s, 20] > 0.0 and shell_sums[s, 19] == 0.0:
            for a in range(3):
                shell_sums[s, 4 + a] = 0.0
                shell_sums[s, 16 + a] = 0.0
    for p in range(x.shape[0]):
        if w[p] == 0.0:
            continue
        s = point_shells[p]
        rx = x[p, 0] - shell_sums[s, 1]
        ry = x[p, 1] - shell_sums[s, 2]
        rz = x[p, 2] - shell_sums[s, 3]
        ox, oy, oz = shell_sums[s, 16], shell_sums[s, 17], shell_sums[s, 18]
        vx = shell_sums[s, 4] + oy * rz - oz * ry
        vy = shell_sums[s, 5] + oz * rx - ox * rz
        vz = shell_sums[s, 6] + ox * ry - oy * rx
        v[p, 0] = vx + factor * (v[p, 0] - vx)
        v[p, 1] = vy + factor * (v[p, 1] - vy)
        v[p, 2] = vz + factor * (v[p, 2] - vz)


@njit(cache=True, **INTERNAL)
def attachment_reaction(x, points, tools, lam, inv_h2, tool_tips, force_sum, torque_sum):
    """Reaction of grasped points on their tools: ``f_tool = -lambda / h^2`` per attachment."""
    for g in range(points.shape[0]):
        t = tools[g]
        p = points[g]
        ex = -lam[g, 0] * inv_h2
        ey = -lam[g, 1] * inv_h2
        ez = -lam[g, 2] * inv_h2
        force_sum[t, 0] += ex
        force_sum[t, 1] += ey
        force_sum[t, 2] += ez
        rx = x[p, 0] - tool_tips[t, 0]
        ry = x[p, 1] - tool_tips[t, 1]
        rz = x[p, 2] - tool_tips[t, 2]
        torque_sum[t, 0] += ry * ez - rz * ey
        torque_sum[t, 1] += rz * ex - rx * ez
        torque_sum[t, 2] += rx * ey - ry * ex


@njit(cache=True)
def advance_frame(body, nodes, state, control, work, settings):
    """Advance ``state`` by one frame of ``settings.dt`` s in ``settings.substeps`` XPBD
    substeps of ``settings.iterations`` sweeps (bundles: ``metacut.sim.xpbd.bundles``).

    The sphere rotations (and quaternions) on entry must be those of the positions (the
    Laplacian goals turn with them); they are updated for the new positions on exit.

    Tools and moving pins travel linearly from their start to their end pose over the frame.
    ``state.tool_forces`` / ``state.tool_torques`` receive the mean reaction on each tool over
    the substeps. ``nodes`` (``NodeArrays``, meshfree nodes of a cut) are swept serially after
    the sphere sweep in every iteration (``metacut.sim.mls.kernels.solve_nodes``).
    """
    x = state.point_positions
    v = state.point_velocities
    w = work.w
    x_prev = work.x_prev
    force_sum = state.tool_forces
    torque_sum = state.tool_torques
    pin_points = control.pin_points
    pin_compliances = control.pin_compliances
    pin_start = control.pin_start
    pin_end = control.pin_end
    grasp_points = control.grasp_points
    grasp_tools = control.grasp_tools
    grasp_offsets = control.grasp_offsets
    tool_kinds = control.tool_kinds
    tool_start = control.tool_start
    tool_end = control.tool_end
    tool_rotations = control.tool_rotations
    tool_tips = work.tool_tips
    tool_axes = work.tool_axes
    tool_moves = work.tool_moves
    pin_targets = work.pin_targets
    grasp_targets = work.grasp_targets
    dt = settings.dt
    substeps = settings.substeps
    iterations = settings.iterations
    damping_rate = settings.damping_rate
    h = dt / substeps
    inv_h = 1.0 / h
    inv_h2 = inv_h * inv_h
    inv_masses = body.point_inv_masses
    for p in range(w.shape[0]):
        w[p] = inv_masses[p]
    for k in range(pin_points.shape[0]):
        if pin_compliances[k] == 0.0:
            w[pin_points[k]] = 0.0
    force_sum[:, :] = 0.0
    torque_sum[:, :] = 0.0
    use_shell_volumes = np.isfinite(settings.shell_volume_compliance)
    # Contacts need the table or a probe; graspers only hold points.
    contacts = control.table_on
    for t in range(tool_kinds.shape[0]):
        contacts = contacts or tool_kinds[t] == PROBE
    gamma = settings.link_damping * inv_h
    decay = np.exp(-damping_rate * dt)
    has_nodes = nodes.node_points.shape[0] > 0
    link_frame_start(
        w,
        body.link_points,
        body.link_rest_lengths,
        body.link_compliances,
        inv_h2,
        gamma,
        work.link_work,
    )
    for s in range(substeps):
        alpha = (s + 1.0) / substeps
        for t in range(tool_kinds.shape[0]):
            for a in range(3):
                tip = (1.0 - alpha) * tool_start[t, a] + alpha * tool_end[t, a]
                previous = tool_start[t, a] if s == 0 else tool_tips[t, a]
                tool_moves[t, a] = tip - previous
                tool_tips[t, a] = tip
                tool_axes[t, a] = tool_rotations[t, a, 1]
        for k in range(pin_points.shape[0]):
            for a in range(3):
                pin_targets[k, a] = (1.0 - alpha) * pin_start[k, a] + alpha * pin_end[k, a]
        for g in range(grasp_points.shape[0]):
            t = grasp_tools[g]
            for a in range(3):
                grasp_targets[g, a] = tool_tips[t, a] + (
                    tool_rotations[t, a, 0] * grasp_offsets[g, 0]
                    + tool_rotations[t, a, 1] * grasp_offsets[g, 1]
                    + tool_rotations[t, a, 2] * grasp_offsets[g, 2]
                )
        predict(x, v, x_prev, w, control.gravity, control.point_forces, h)
        for k in range(pin_points.shape[0]):
            if pin_compliances[k] == 0.0:
                for a in range(3):
                    x[pin_points[k], a] = pin_targets[k, a]
        work.lam_volumes[:] = 0.0
        work.lam_laplacian[:, :] = 0.0
        work.lam_shell_volumes[:] = 0.0
        work.lam_pins[:, :] = 0.0
        work.lam_grasps[:, :] = 0.0
        work.contact_depths[:] = 0.0
        work.contact_tools[:] = NO_CONTACT
        substep_start(body, state, work, use_shell_volumes)
        if has_nodes:
            nodes.multipliers[:, :] = 0.0
            nodes.residual_multipliers[:, :, :] = 0.0
        for iteration in range(iterations):
            sweep(body, state, work, inv_h2, gamma, iteration == 0, iteration == 0)
            if has_nodes:
                solve_nodes(
                    x,
                    x_prev,
                    w,
                    nodes.rest_positions,
                    nodes.node_points,
                    nodes.node_active,
                    nodes.neighbors,
                    nodes.shape,
                    nodes.self_shape,
                    nodes.rest_gradient,
                    nodes.residual_weight,
                    nodes.volumes,
                    nodes.mu[()],
                    nodes.lam[()],
                    nodes.kv[()],
                    nodes.ks[()],
                    0.0,
                    inv_h2,
                    nodes.multipliers,
                    nodes.residual_multipliers,
                )
            solve_attachments(x, w, pin_points, pin_targets, pin_compliances, work.lam_pins, inv_h2)
            solve_attachments(
                x,
                w,
                grasp_points,
                grasp_targets,
                control.grasp_compliances,
                work.lam_grasps,
                inv_h2,
            )
            if use_shell_volumes and iteration == iterations - 1:
                solve_shell_volumes(body, state, work, settings.shell_volume_compliance, inv_h2)
            if contacts:
                solve_contacts(body, state, control, work)
        if contacts:
            apply_friction(body, state, control, work, inv_h2)
        attachment_reaction(
            x, grasp_points, grasp_tools, work.lam_grasps, inv_h2, tool_tips, force_sum, torque_sum
        )
        update_velocities(x, x_prev, v, inv_h)
    if damping_rate > 0.0:
        damp_deformation(body, state, control, work, decay)
    sphere_frames(body, state, work, settings.radius_rule)
    for t in range(force_sum.shape[0]):
        for a in range(3):
            force_sum[t, a] /= substeps
            torque_sum[t, a] /= substeps


@njit(cache=True)
def rest_measures(x, body):
    """``det F`` of every cluster and the Laplacian offsets at ``x`` into
    ``body.cluster_rest_dets`` and ``body.laplacian_rest``, with the very arithmetic of the
    constraint kernels, so that the rest state is an exact equilibrium (no drift)."""
    cluster_offsets = body.cluster_offsets
    cluster_points = body.cluster_points
    cluster_shape = body.cluster_shape
    centre_points = body.sphere_centre_points
    neighbor_offsets = body.sphere_neighbor_offsets
    neighbor_indices = body.sphere_neighbor_indices
    rest_dets = body.cluster_rest_dets
    laplacian_rest = body.laplacian_rest
    for i in range(cluster_offsets.shape[0] - 1):
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = cluster_gradient(
            x, cluster_points, cluster_shape, cluster_offsets[i], cluster_offsets[i + 1]
        )
        rest_dets[i] = determinant9(f00, f01, f02, f10, f11, f12, f20, f21, f22)
    for m in range(centre_points.shape[0]):
        start = neighbor_offsets[m]
        stop = neighbor_offsets[m + 1]
        for a in range(3):
            laplacian_rest[m, a] = 0.0
            if stop == start:
                continue
            mean = 0.0
            for k in range(start, stop):
                mean += x[centre_points[neighbor_indices[k]], a]
            laplacian_rest[m, a] = x[centre_points[m], a] - mean * (1.0 / (stop - start))


@njit(cache=True)
def scan_state(x, v):
    """The guard's look at a state in one pass: the first point with a non-finite position
    (-1 if none), the first with a non-finite velocity (-1 if none), the fastest point and its
    squared speed (m^2/s^2)."""
    bad_position = -1
    bad_velocity = -1
    fastest = 0
    top = 0.0
    for p in range(x.shape[0]):
        if bad_position < 0 and not (
            np.isfinite(x[p, 0]) and np.isfinite(x[p, 1]) and np.isfinite(x[p, 2])
        ):
            bad_position = p
        speed = v[p, 0] * v[p, 0] + v[p, 1] * v[p, 1] + v[p, 2] * v[p, 2]
        if not np.isfinite(speed):
            if bad_velocity < 0:
                bad_velocity = p
        elif speed > top:
            top = speed
            fastest = p
    return bad_position, bad_velocity, fastest, top
