"""Slow, readable numpy reference of the MLS node elasticity (``metacut.sim.mls``), test-only.

Every function loops over the nodes with plain numpy and ``numpy.linalg``; the kernels are
compared with it. Also the point clouds the tests share (a jittered lattice, a cantilever) and
a Newton solve of a node model's static equilibrium (the oracle of the beam tests).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from scipy.spatial import cKDTree

from metacut.sim.mls import kernels

REGULARISE = 1e-6


def poly6(r2: np.ndarray, h: float) -> np.ndarray:
    """``315 / (64 pi h^9) (h^2 - r^2)^3`` inside the support, else 0."""
    return np.where(r2 < h * h, 315.0 / (64.0 * np.pi * h**9) * (h * h - r2) ** 3, 0.0)


def rest_shape(X, node_points, neighbors, support):
    """(shape (N, K, 3), self_shape (N, 3), rest_gradient (N, 3, 3), residual_weight (N, K),
    condition (N,)) for every node, with ``numpy.linalg.eigh`` and the same eigenvalue floor
    as the kernel."""
    n_nodes, k_slots = neighbors.shape
    shape = np.zeros((n_nodes, k_slots, 3))
    self_shape = np.zeros((n_nodes, 3))
    rest_gradient = np.zeros((n_nodes, 3, 3))
    residual_weight = np.zeros((n_nodes, k_slots))
    condition = np.full(n_nodes, np.inf)
    for n in range(n_nodes):
        slots = np.flatnonzero(neighbors[n] >= 0)
        r = X[neighbors[n, slots]] - X[node_points[n]]
        weight = poly6(np.sum(r * r, axis=1), support[n])
        A = (weight[:, None] * r).T @ r
        values, vectors = np.linalg.eigh(A)
        if values[-1] <= 0.0:
            continue
        condition[n] = values[-1] / values[0] if values[0] > 0.0 else np.inf
        inverse = vectors @ np.diag(1.0 / np.maximum(values, REGULARISE * values[-1])) @ vectors.T
        d = (weight[:, None] * r) @ inverse  # rows: d_j^T (A^-1 is symmetric)
        shape[n, slots] = d
        self_shape[n] = -d.sum(axis=0)
        rest_gradient[n] = r.T @ d
        if values[0] >= REGULARISE * values[-1]:  # no stabilisation on a regularised node
            residual_weight[n, slots] = weight / np.trace(A)
    return shape, self_shape, rest_gradient, residual_weight, condition


def gradient(x, node_points, neighbors, shape, n):
    """``F = sum_j (x_j - x_i) d_j^T`` of node ``n``."""
    slots = np.flatnonzero(neighbors[n] >= 0)
    return (x[neighbors[n, slots]] - x[node_points[n]]).T @ shape[n, slots]


def density_stress(F, F0, mu, lam, kv):
    """St-VK + volume term energy density and ``P = dPsi/dF`` of one node (algorithms.md 4.2)."""
    E = 0.5 * (F.T @ F - F0.T @ F0)
    S = 2.0 * mu * E + lam * np.trace(E) * np.eye(3)
    dj = np.linalg.det(F) - np.linalg.det(F0)
    cofactor = np.stack(
        [np.cross(F[1], F[2]), np.cross(F[2], F[0]), np.cross(F[0], F[1])]
    )  # rows (r2 x r3, r3 x r1, r1 x r2) for the rows r of F: det(F) F^-T
    psi = mu * np.sum(E * E) + 0.5 * lam * np.trace(E) ** 2 + 0.5 * kv * dj * dj
    return psi, F @ S + kv * dj * cofactor


def residuals(x, X, node_points, neighbors, F, n):
    """(slots, rows (J, 3) of r_ij = x_ij - F X_ij, rows (J, 3) of X_ij) of node ``n``."""
    slots = np.flatnonzero(neighbors[n] >= 0)
    i, j = node_points[n], neighbors[n, slots]
    rest = X[j] - X[i]
    return slots, x[j] - x[i] - rest @ F.T, rest


def energy(x, X, node_points, neighbors, shape, rest_gradient, weight, volumes, mu, lam, kv, ks):
    """``sum_i v_i (Psi_i + kv/2 (det F_i - det F0_i)^2 + ks/2 sum_j c_ij |r_ij|^2)`` (J)."""
    total = 0.0
    for n in range(node_points.shape[0]):
        F = gradient(x, node_points, neighbors, shape, n)
        slots, r, _ = residuals(x, X, node_points, neighbors, F, n)
        stabilisation = 0.5 * ks * np.sum(weight[n, slots] * np.sum(r * r, axis=1))
        total += volumes[n] * (density_stress(F, rest_gradient[n], mu, lam, kv)[0] + stabilisation)
    return total


def forces(x, X, node_points, neighbors, shape, self_shape, rest_gradient, weight, volumes, *law):
    """(P, 3) elastic forces; ``law`` is ``(mu, lam, kv, ks)``. The stabilisation's gradient
    by the chain rule through ``F``: ``dU/dx_j = ks v (c_j r_j - R d_j)``,
    ``dU/dx_i = -ks v (sum_j c_j r_j + R d_i)``, ``R = sum_j c_j r_j X_ij^T``."""
    mu, lam, kv, ks = law
    out = np.zeros_like(x)
    for n in range(node_points.shape[0]):
        F = gradient(x, node_points, neighbors, shape, n)
        slots, r, rest = residuals(x, X, node_points, neighbors, F, n)
        cr = weight[n, slots, None] * r
        P = density_stress(F, rest_gradient[n], mu, lam, kv)[1] - ks * cr.T @ rest
        j, v = neighbors[n, slots], volumes[n]
        np.add.at(out, j, -v * (shape[n, slots] @ P.T + ks * cr))
        out[node_points[n]] -= v * (P @ self_shape[n] - ks * cr.sum(axis=0))
    return out


def neighbor_slots(X, node_points, support, slots):
    """(N, slots) int64 point indices within each node's support (nearest first, -1 padded,
    the node itself left out); raises if a node has more neighbours than slots."""
    tree = cKDTree(X)
    out = np.full((node_points.shape[0], slots), -1, dtype=np.int64)
    for n, i in enumerate(node_points):
        found = [j for j in tree.query_ball_point(X[i], support[n] * (1.0 - 1e-12)) if j != i]
        found.sort(key=lambda j: np.sum((X[j] - X[i]) ** 2))
        if len(found) > slots:
            raise ValueError(f"node {n} has {len(found)} neighbours, more than {slots} slots")
        out[n, : len(found)] = found
    return out


class Nodes(NamedTuple):
    """A node model in the kernels' layout (``metacut.sim.mls.kernels``), every point a node
    unless ``node_points`` says otherwise."""

    X: np.ndarray  # (P, 3) m rest positions
    node_points: np.ndarray  # (N,) int64
    node_active: np.ndarray  # (N,) bool
    neighbors: np.ndarray  # (N, K) int64, -1 empty
    support: np.ndarray  # (N,) m
    shape: np.ndarray  # (N, K, 3) 1/m
    self_shape: np.ndarray  # (N, 3) 1/m
    rest_gradient: np.ndarray  # (N, 3, 3)
    residual_weight: np.ndarray  # (N, K) 1/m^2
    condition: np.ndarray  # (N,)
    volumes: np.ndarray  # (N,) m^3

    def geometry(self) -> tuple:
        """The arguments of ``node_energy`` / ``node_forces`` from ``X`` to ``volumes``
        (``self_shape`` included: drop it for ``node_energy`` with :meth:`energy_geometry`)."""
        return (
            self.X,
            self.node_points,
            self.node_active,
            self.neighbors,
            self.shape,
            self.self_shape,
            self.rest_gradient,
            self.residual_weight,
            self.volumes,
        )

    def energy_geometry(self) -> tuple:
        """The arguments of ``node_energy`` from ``X`` to ``volumes``."""
        g = self.geometry()
        return g[:5] + g[6:]


def build_nodes(X, node_points, support_radius, slots, volume):
    """:class:`Nodes` with neighbours within ``support_radius`` (m), ``slots`` per node, and
    the kernel's :func:`~metacut.sim.mls.kernels.rest_shape` for every node."""
    count = node_points.shape[0]
    support = np.full(count, support_radius)
    neighbors = neighbor_slots(X, node_points, support, slots)
    nodes = Nodes(
        X=X,
        node_points=node_points,
        node_active=np.ones(count, dtype=bool),
        neighbors=neighbors,
        support=support,
        shape=np.zeros((count, slots, 3)),
        self_shape=np.zeros((count, 3)),
        rest_gradient=np.zeros((count, 3, 3)),
        residual_weight=np.zeros((count, slots)),
        condition=np.zeros(count),
        volumes=np.full(count, volume),
    )
    update_shape(nodes, np.arange(count, dtype=np.int64))
    return nodes


def update_shape(nodes: Nodes, listed: np.ndarray) -> None:
    """Kernel :func:`~metacut.sim.mls.kernels.rest_shape` of the ``listed`` nodes, in place."""
    kernels.rest_shape(
        nodes.X,
        nodes.node_points,
        nodes.node_active,
        nodes.neighbors,
        nodes.support,
        nodes.shape,
        nodes.self_shape,
        nodes.rest_gradient,
        nodes.residual_weight,
        nodes.condition,
        listed,
    )


def jittered_lattice(count: int, spacing: float, jitter: float, seed: int) -> np.ndarray:
    """(count^3, 3) points of a cubic lattice, each moved by up to ``jitter * spacing`` per axis."""
    rng = np.random.default_rng(seed)
    axis = np.arange(count) * spacing
    points = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    return points + rng.uniform(-jitter, jitter, points.shape) * spacing


def cantilever(length, side, spacing, walls=2):
    """Cell-centred lattice of a beam ``[0, length] x [-side/2, side/2]^2`` (nodes) and
    ``walls`` layers of clamp points at x < 0: (points (P, 3), node count); the nodes come
    first, the clamp points after them."""
    nx = round(length / spacing)
    ny = round(side / spacing)
    ix = np.arange(-walls, nx)
    iy = np.arange(ny)
    grid = np.stack(np.meshgrid(ix, iy, iy, indexing="ij"), axis=-1).reshape(-1, 3)
    points = (grid + 0.5) * spacing - np.array([0.0, side / 2.0, side / 2.0])
    beam = points[:, 0] > 0.0
    return np.concatenate([points[beam], points[~beam]]), int(beam.sum())


def _influence(node_points, neighbors, count):
    """(P, P) sparse pattern of which points' forces each point's position enters: both in
    one node's stencil (its point and its neighbours)."""
    stencil = np.concatenate([node_points[:, None], neighbors], axis=1)
    rows = np.repeat(np.arange(stencil.shape[0]), stencil.shape[1])
    keep = stencil.ravel() >= 0
    incidence = scipy.sparse.csr_matrix(
        (np.ones(keep.sum()), (rows[keep], stencil.ravel()[keep])),
        shape=(stencil.shape[0], count),
    )
    influence = (incidence.T @ incidence).tocsr()
    influence.data[:] = 1.0
    return influence


def _colours(influence, points):
    """Greedy colouring of ``points`` such that no point's forces depend on two points of one
    colour (a distance-2 colouring of the influence graph): each colour is one finite
    difference of all its points at once."""
    conflict = (influence @ influence).tocsr()
    colour = np.full(influence.shape[0], -1)
    for p in points:
        used = set(colour[conflict.indices[conflict.indptr[p] : conflict.indptr[p + 1]]])
        c = 0
        while c in used:
            c += 1
        colour[p] = c
    return colour


def static_equilibrium(x0, w, model, external, *, tolerance=1e-6, iterations=20):
    """Positions where ``node_forces + external = 0`` on the free points (``w > 0``), by Newton
    iterations from ``x0``. The Jacobian is a sparse central difference of the kernel forces
    (points coloured so that one difference serves many columns), retaken at every iterate: the
    beam's rotation changes the geometric stiffness, and a Jacobian kept from the rest state
    diverges at a 3 % sag. ``model`` is the tuple of ``node_forces``' arguments between ``x``
    and ``forces_out``; ``model[1:3]`` must be ``node_points``, ``node_active`` and
    ``model[3]`` ``neighbors``. Converged when the largest residual is below ``tolerance``
    times the largest external force."""
    count = x0.shape[0]
    free_points = np.flatnonzero(w > 0.0)
    node_points, node_active, neighbors = model[1], model[2], model[3]
    influence = _influence(node_points[node_active], neighbors[node_active], count)
    colour = _colours(influence, free_points)
    dof = np.full((count, 3), -1)
    dof[free_points] = np.arange(3 * free_points.size).reshape(-1, 3)

    def residual(x):
        out = external.copy()
        kernels.node_forces(x, *model, out)
        return out

    step = 1e-7 * np.ptp(x0, axis=0).max()
    scale = np.abs(external[free_points]).max()
    x = x0.copy()
    for _ in range(iterations):
        r = residual(x)[free_points].reshape(-1)
        if np.abs(r).max() < tolerance * scale:
            return x
        rows, cols, values = [], [], []
        for c in range(colour.max() + 1):
            group = np.flatnonzero(colour == c)
            for a in range(3):
                x[group, a] += step
                plus = residual(x)
                x[group, a] -= 2.0 * step
                minus = residual(x)
                x[group, a] += step
                difference = (plus - minus) / (2.0 * step)
                for p in group:
                    touched = influence.indices[influence.indptr[p] : influence.indptr[p + 1]]
                    touched = touched[w[touched] > 0.0]
                    rows.append(dof[touched].reshape(-1))
                    cols.append(np.full(3 * touched.size, dof[p, a]))
                    values.append(difference[touched].reshape(-1))
        jacobian = scipy.sparse.csc_matrix(
            (np.concatenate(values), (np.concatenate(rows), np.concatenate(cols))),
            shape=(r.size, r.size),
        )
        x[free_points] -= scipy.sparse.linalg.spsolve(jacobian, r).reshape(-1, 3)
    raise RuntimeError(f"no equilibrium: residual {np.abs(residual(x)[free_points]).max():.3g} N")
