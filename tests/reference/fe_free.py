"""A clamp-free check of what E means: a free organ bent by a self-equilibrated body force.

The clamped sag (:mod:`tests.reference.fe_match`) mixes the material with how each model
represents the clamp: a point model holds points, a finite-element model holds a region, and
between the outermost held points and the region's boundary the point model is free. On the
default organ a 10 % larger clamp ball for the model changes its sag by a quarter. Here nothing
is held. The organ, floating free, carries the body force ``a (s / L)^2 e_2`` (s along its
longest principal axis from the centroid, L its half-length, e_2 the second axis): its ends are
pushed one way and its middle the other. Inertia relief makes it self-equilibrated: the rigid
acceleration it would cause (``a_0 + alpha x r``, from the total force and torque) is taken
off, as in a free-flying structure's frame. Both models then bend with no support; each answer
is compared after removing its best-fitting rigid motion.

Finite elements: TetGen + scikit-fem as in :mod:`tests.reference.fe_sag`, the rigid modes held
by a 3-2-1 support (six degrees of freedom on three vertices, which carry no reaction under a
self-equilibrated load). Sphere model: its linearised network (:mod:`tests.reference.
network_static`) with the six rigid modes removed the same way.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse.linalg as spla

import metacut as mc
from tests.reference.fe_sag import (
    _CHUNK,
    _orient_positive,
    assemble_elasticity,
    relative_l2,
    remove_rigid,
    tetrahedralize,
)
from tests.reference.network_static import free_displacement


def principal_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centroid (3,) m, principal axes (3, 3) as columns (longest first) and the half-length
    along the first, m, of (N, 3) points."""
    centre = points.mean(axis=0)
    offsets = points - centre
    _, vectors = np.linalg.eigh(offsets.T @ offsets)
    axes = vectors[:, ::-1]
    along = offsets @ axes[:, 0]
    return centre, axes, 0.5 * float(along.max() - along.min())


def bending_acceleration(
    x: np.ndarray, centre: np.ndarray, axes: np.ndarray, half_length: float, magnitude: float
) -> np.ndarray:
    """(N, 3) body acceleration ``magnitude (s / L)^2 e_2`` at (N, 3) positions x, m/s^2."""
    along = (x - centre) @ axes[:, 0] / half_length
    return magnitude * along[:, None] ** 2 * axes[:, 1][None, :]


def relieve(x: np.ndarray, masses: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """``acceleration`` (N, 3) less the rigid acceleration ``a_0 + alpha x r`` it gives the
    masses (N,) kg at x (N, 3) m: what is left has no net force or torque."""
    total = masses.sum()
    centre = (masses[:, None] * x).sum(axis=0) / total
    r = x - centre
    force = (masses[:, None] * acceleration).sum(axis=0)
    torque = (masses[:, None] * np.cross(r, acceleration)).sum(axis=0)
    inertia = np.einsum("n,nab->ab", masses, (r * r).sum(axis=1)[:, None, None] * np.eye(3))
    inertia -= np.einsum("n,na,nb->ab", masses, r, r)
    spin = np.linalg.solve(inertia, torque)
    return acceleration - (force / total)[None, :] - np.cross(spin[None, :], r)


def free_bending_fe(
    points: np.ndarray,
    tets: np.ndarray,
    *,
    youngs_modulus: float,
    poisson_ratio: float,
    density: float,
    magnitude: float,
    frame: tuple[np.ndarray, np.ndarray, float],
    order: int = 2,
) -> np.ndarray:
    """(N, 3) displacement, m, at the mesh nodes of the free body under the relieved bending
    acceleration (defined up to a rigid motion)."""
    from skfem import ElementTetP1, ElementTetP2, ElementVector, MeshTet
    from skfem.assembly import CellBasis, Dofs

    tets = _orient_positive(points, np.asarray(tets, dtype=np.int64))
    lam = youngs_modulus * poisson_ratio / ((1.0 + poisson_ratio) * (1.0 - 2.0 * poisson_ratio))
    mu = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    mesh = MeshTet(points.T.copy(), tets.T.copy())
    element = ElementVector(ElementTetP2() if order == 2 else ElementTetP1())
    dofs = Dofs(mesh, element)
    stiffness, _ = assemble_elasticity(
        mesh, element, dofs, lame_lambda=lam, lame_mu=mu, body_force=np.zeros(3)
    )
    chunks = [
        np.arange(start, min(start + _CHUNK, mesh.t.shape[1]))
        for start in range(0, mesh.t.shape[1], _CHUNK)
    ]
    quadrature, weights = [], []
    for elements in chunks:
        basis = CellBasis(mesh, element, intorder=2, elements=elements, dofs=dofs)
        quadrature.append(np.asarray(basis.global_coordinates().value).reshape(3, -1).T)
        weights.append(density * basis.dx.ravel())
    x, m = np.concatenate(quadrature), np.concatenate(weights)
    force = density * relieve(x, m, bending_acceleration(x, *frame, magnitude))
    load = np.zeros(dofs.N)
    done = 0
    for elements in chunks:
        basis = CellBasis(mesh, element, intorder=2, elements=elements, dofs=dofs)
        value = np.stack([np.asarray(basis.basis[j][0]) for j in range(basis.Nbfun)])
        count = basis.dx.size
        per_point = force[done : done + count].T.reshape(3, *basis.dx.shape)
        done += count
        element_load = np.einsum("iatq,atq,tq->it", value, per_point, basis.dx, optimize=True)
        np.add.at(load, basis.element_dofs.ravel(), element_load.ravel())
    nodal = dofs.nodal_dofs
    a, b, c = np.argmin(points[:, 0]), np.argmax(points[:, 0]), np.argmax(points[:, 1])
    support = np.array(
        [nodal[0, a], nodal[1, a], nodal[2, a], nodal[1, b], nodal[2, b], nodal[2, c]]
    )
    free = np.setdiff1d(np.arange(dofs.N), support)
    factor = spla.splu(
        stiffness[free][:, free].tocsc(),
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )
    u = np.zeros(dofs.N)
    u[free] = factor.solve(load[free])
    return u[nodal].T.copy()


def compare_free_bending(
    organ: mc.Organ,
    material: mc.Material,
    *,
    magnitude: float = 1.0,
    order: int = 2,
    target_edge: float = 0.012,
) -> dict[str, float]:
    """Relative L2 (``rel_l2``) and magnitude ratio model / FE (``ratio``) of the free bending
    over the surface vertices, both with their rigid part removed; and the FE's largest
    displacement (m). Model: its equilibrium with the Laplacian term off."""
    surface = organ.surface
    frame = principal_frame(surface.vertices)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        points, tets, ids = tetrahedralize(surface.vertices, surface.faces, target_edge=target_edge)
    reference = free_bending_fe(
        points,
        tets,
        youngs_modulus=material.youngs_modulus,
        poisson_ratio=material.poisson_ratio,
        density=float(material.density),
        magnitude=magnitude,
        frame=frame,
        order=order,
    )[ids]
    sim = mc.Simulation(organ, material=material, gravity=(0.0, 0.0, 0.0), laplacian_weight=0.0)
    rest = sim.model.point_rest_positions
    masses = sim.model.point_masses
    forces = masses[:, None] * relieve(rest, masses, bending_acceleration(rest, *frame, magnitude))
    sim.set_point_positions(rest + free_displacement(sim.model, forces))
    model = remove_rigid(surface.vertices, sim.surface_vertices() - surface.vertices)
    reference = remove_rigid(surface.vertices, reference)
    return {
        "rel_l2": relative_l2(model, reference),
        "ratio": float(np.linalg.norm(model) / np.linalg.norm(reference)),
        "fe_max_m": float(np.abs(reference).max()),
    }
