"""Static equilibrium of the linearised sphere model (test oracle; numpy/scipy, slow, exact).

The XPBD solver converges, as substeps shrink, to the equilibrium of the model's constraint
energies: links ``(1/2) k (|x_p - x_q| - l)^2`` and cluster volumes ``(1/2) K V (det F - 1)^2``.
Linearised at rest these are ``(1/2) k (n . (u_p - u_q))^2`` and ``(1/2) (1/alpha) (sum_p D_p .
u_p)^2`` (``d det F = tr dF = sum_p D_p . u_p``); this module assembles that stiffness and solves
``K u = f`` for gravity with clamped points, or for a whole Simulation's set-up
(:func:`equilibrium`: its gravity, loads and pins, soft ones as springs). It checks what the
*model* means (its Young's modulus and Poisson ratio, what its pins hold), independently of how
far the dynamic solver has converged. The Laplacian term is left out (compare with
``laplacian_weight=0``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from metacut.model.body import BodyModel
from tests.reference.fe_sag import remove_rigid


def stiffness_matrix(model: BodyModel, *, volume: bool = True) -> sp.csr_matrix:
    """(3P, 3P) stiffness of links (and cluster volumes) at rest, N/m."""
    x = model.point_rest_positions
    points = model.point_count
    p, q = model.link_points[:, 0], model.link_points[:, 1]
    d = x[q] - x[p]
    n = d / np.linalg.norm(d, axis=1)[:, None]
    k = 1.0 / model.link_compliances
    rows, cols, vals = [], [], []
    for a in range(3):
        for b in range(3):
            kab = k * n[:, a] * n[:, b]
            for i, j, sign in ((p, p, 1.0), (q, q, 1.0), (p, q, -1.0), (q, p, -1.0)):
                rows.append(3 * i + a)
                cols.append(3 * j + b)
                vals.append(sign * kab)
    if volume:
        for i in np.flatnonzero(np.isfinite(model.volume_compliances)):
            members = model.cluster_points[model.cluster_offsets[i] : model.cluster_offsets[i + 1]]
            shape = model.cluster_shape[model.cluster_offsets[i] : model.cluster_offsets[i + 1]]
            dofs = (3 * members[:, None] + np.arange(3)).ravel()
            g = shape.ravel()
            rows.append(np.repeat(dofs, len(dofs)))
            cols.append(np.tile(dofs, len(dofs)))
            vals.append(np.outer(g, g).ravel() / model.volume_compliances[i])
    matrix = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(3 * points, 3 * points),
    )
    return matrix.tocsr()


def static_displacement(
    model: BodyModel,
    fixed: np.ndarray,
    *,
    gravity: tuple[float, float, float] = (0.0, -9.81, 0.0),
    forces: np.ndarray | None = None,
    volume: bool = True,
) -> np.ndarray:
    """(P, 3) displacement of the material points, m, under gravity and optional point forces
    (P, 3) N, with the points ``fixed`` (P,) bool held at rest."""
    load = model.point_masses[:, None] * np.asarray(gravity, dtype=np.float64)[None, :]
    if forces is not None:
        load = load + forces
    free = np.repeat(~np.asarray(fixed, dtype=bool), 3)
    matrix = stiffness_matrix(model, volume=volume)
    u = np.zeros(3 * model.point_count)
    u[free] = sla.spsolve(matrix[free][:, free].tocsc(), load.ravel()[free])
    return u.reshape(-1, 3)


def equilibrium(sim, *, volume: bool = True) -> np.ndarray:
    """(P, 3) displacement, m, of a ``metacut.Simulation``'s material points at the linearised
    equilibrium of its set-up: gravity and the loads (``control.point_forces``), hard pins held
    at their targets, soft pins as springs ``1 / compliance`` (N/m per axis) to their targets."""
    model, control = sim.model, sim.control
    points = model.point_count
    load = model.point_masses[:, None] * np.asarray(control.gravity, dtype=np.float64)[None, :]
    if control.point_forces.shape[0]:
        load = load + control.point_forces
    matrix = stiffness_matrix(model, volume=volume)
    rest = model.point_rest_positions
    offsets = control.pin_targets - rest[control.pin_points]
    hard = control.pin_compliances == 0.0
    soft = ~hard & np.isfinite(control.pin_compliances)
    springs = np.zeros(points)
    np.add.at(springs, control.pin_points[soft], 1.0 / control.pin_compliances[soft])
    np.add.at(load, control.pin_points[soft], offsets[soft] / control.pin_compliances[soft, None])
    matrix = matrix + sp.diags(np.repeat(springs, 3))
    u = np.zeros((points, 3))
    fixed = np.zeros(points, dtype=bool)
    fixed[control.pin_points[hard]] = True
    u[control.pin_points[hard]] = offsets[hard]
    free = np.repeat(~fixed, 3)
    rhs = load.ravel()[free] - matrix[free][:, ~free] @ u.ravel()[~free]
    flat = u.ravel()
    flat[free] = sla.spsolve(matrix[free][:, free].tocsc(), rhs)
    return flat.reshape(-1, 3)


def free_displacement(model: BodyModel, forces: np.ndarray) -> np.ndarray:
    """(P, 3) displacement, m, of the unsupported network under self-equilibrated point forces
    (P, 3) N (no net force or torque), its rigid part removed.

    The stiffness has the six rigid modes as its null space; a mass-proportional shift of
    1e-9 of the mean stiffness makes it solvable without moving the answer measurably (the
    load has no component along those modes), and the rigid part left is projected out."""
    matrix = stiffness_matrix(model)
    masses = np.repeat(model.point_masses, 3)
    shift = 1e-9 * matrix.diagonal().mean() / masses.mean()
    u = sla.spsolve((matrix + sp.diags(shift * masses)).tocsc(), np.asarray(forces).ravel())
    return remove_rigid(model.point_rest_positions, u.reshape(-1, 3))
