"""The finite-element sag reference against closed-form answers (and its mesher's promises)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from tests.reference.fe_sag import (
    assemble_elasticity,
    cantilever_tip_deflection,
    relative_l2,
    repair_self_intersections,
    self_intersections,
    static_sag,
    tetrahedralize,
)

G = 9.81
"""Standard gravity, m/s²."""


def _box(extents, centre):
    """(8, 3) vertices, m, and (12, 3) outward faces of an axis-aligned box."""
    box = trimesh.creation.box(extents=extents)
    return np.asarray(box.vertices, dtype=np.float64) + np.asarray(centre), np.asarray(box.faces)


def _boundary_faces(tets: np.ndarray) -> np.ndarray:
    """(K, 3) sorted node triples of the faces that belong to one tetrahedron only."""
    faces = np.sort(tets[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    unique, counts = np.unique(faces, axis=0, return_counts=True)
    return unique[counts == 1]


def _volume(points: np.ndarray, tets: np.ndarray) -> float:
    p = points[tets]
    return float(
        np.einsum(
            "ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]
        ).sum()
        / 6.0
    )


def test_kept_surface_is_the_boundary():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    points, tets, ids = tetrahedralize(vertices, faces, target_edge=0.01)
    assert points.dtype == np.float64 and tets.dtype == np.int64 and ids.shape == (len(vertices),)
    np.testing.assert_array_equal(points[ids], vertices)
    boundary = _boundary_faces(tets)
    expected = np.sort(ids[faces], axis=1)
    np.testing.assert_array_equal(np.unique(boundary, axis=0), np.unique(expected, axis=0))
    assert np.unique(boundary).size == len(vertices)  # no extra boundary nodes
    assert _volume(points, tets) == pytest.approx(sphere.volume, rel=1e-12)
    assert len(points) > len(vertices)  # interior nodes were added


def test_refined_surface_keeps_the_input_vertices():
    vertices, faces = _box((0.1, 0.02, 0.02), (0.05, 0.0, 0.0))
    points, tets, ids = tetrahedralize(vertices, faces, target_edge=0.005, keep_surface=False)
    np.testing.assert_array_equal(points[ids], vertices)
    assert _volume(points, tets) == pytest.approx(0.1 * 0.02 * 0.02, rel=1e-12)
    assert np.unique(_boundary_faces(tets)).size > len(vertices)


def test_self_intersection_is_found_and_repaired():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    assert len(self_intersections(vertices, faces)[0]) == 0
    folded = vertices.copy()
    folded[0] *= -1.3  # a spike through the far side of the sphere
    edges, crossed = self_intersections(folded, faces)
    assert len(edges) > 0 and len(crossed) == len(edges)
    repaired = repair_self_intersections(folded, faces)
    assert len(self_intersections(repaired, faces)[0]) == 0
    moved = np.linalg.norm(repaired - folded, axis=1) > 0
    assert moved[0] and moved.sum() < 20
    with pytest.raises(ValueError, match="intersects itself"):
        tetrahedralize(folded, faces, target_edge=0.3, repair=False)
    with pytest.warns(UserWarning, match="self-intersections repaired"):
        points, _, ids = tetrahedralize(folded, faces, target_edge=0.3)
    np.testing.assert_array_equal(points[ids], repaired)


def test_assembly_matches_scikit_fem_form():
    from skfem import Basis, ElementTetP2, ElementVector, LinearForm, MeshTet, asm
    from skfem.assembly import Dofs
    from skfem.models.elasticity import lame_parameters, linear_elasticity

    mesh = MeshTet.init_tensor(*(np.linspace(0.0, 0.01, 3),) * 3)
    element = ElementVector(ElementTetP2())
    lam, mu = lame_parameters(2e4, 0.4)
    force = np.array([1.0, -2.0, 3.0]) * 1e3
    stiffness, load = assemble_elasticity(
        mesh, element, Dofs(mesh, element), lame_lambda=lam, lame_mu=mu, body_force=force
    )
    basis = Basis(mesh, element)

    @LinearForm
    def body(v, w):
        return force[0] * v[0] + force[1] * v[1] + force[2] * v[2]

    reference = asm(linear_elasticity(lam, mu), basis)
    assert abs(stiffness - reference).max() <= 1e-12 * abs(reference).max()
    np.testing.assert_allclose(load, asm(body, basis), rtol=0, atol=1e-12 * np.abs(load).max())


@pytest.fixture(scope="module")
def beam():
    """A 0.2 m × 0.02 m × 0.02 m beam along x, clamped at x = 0 (mesh, reference)."""
    length, side = 0.2, 0.02
    vertices, faces = _box((length, side, side), (length / 2, 0.0, 0.0))
    points, tets, _ = tetrahedralize(vertices, faces, target_edge=side / 3, keep_surface=False)
    return length, side, points, tets


def test_cantilever_tip_deflection_p2(beam):
    length, side, points, tets = beam
    E, nu, rho = 1e6, 0.3, 1000.0
    u = static_sag(
        points,
        tets,
        youngs_modulus=E,
        poisson_ratio=nu,
        density=rho,
        fixed=lambda x: x[:, 0] <= 1e-12,
    )
    assert u.shape == points.shape and u.dtype == np.float64
    expected = cantilever_tip_deflection(
        length, side, youngs_modulus=E, poisson_ratio=nu, load=rho * G * side**2
    )
    tip = points[:, 0] >= length - 1e-12
    assert -u[tip, 1].mean() == pytest.approx(expected, rel=0.05)
    np.testing.assert_array_equal(u[points[:, 0] <= 1e-12], 0.0)
    assert abs(u[tip, 2].mean()) < 1e-2 * expected  # no sideways sag (up to mesh asymmetry)
    # Linear: half the density, half the sag; the mask form of the clamp gives the same field.
    half = static_sag(
        points,
        tets,
        youngs_modulus=E,
        poisson_ratio=nu,
        density=rho / 2,
        fixed=points[:, 0] <= 1e-12,
    )
    np.testing.assert_allclose(half, u / 2, rtol=0, atol=1e-9 * expected)


def test_cantilever_p1_is_stiffer_than_p2(beam):
    length, side, points, tets = beam
    E, nu, rho = 1e6, 0.3, 1000.0
    expected = cantilever_tip_deflection(
        length, side, youngs_modulus=E, poisson_ratio=nu, load=rho * G * side**2
    )
    kwargs = dict(youngs_modulus=E, poisson_ratio=nu, density=rho, fixed=points[:, 0] <= 1e-12)
    tip = points[:, 0] >= length - 1e-12
    p1 = -static_sag(points, tets, order=1, **kwargs)[tip, 1].mean()
    assert 0.7 * expected < p1 < 0.95 * expected  # P1 locks in bending (0.87 at a/s = 3)


@pytest.mark.parametrize("nu", [0.3, 0.45])
def test_hanging_column_gives_poisson_ratio(nu):
    """A column hanging from a clamped top: σ_yy = ρ g y (y up from the free end), so
    u_x = -ν ρ g x y / E and u_y = ρ g (y² + ν (x² + z²)) / (2E) + c away from the clamp."""
    length, side = 0.1, 0.02
    E, rho = 1e4, 1000.0
    vertices, faces = _box((side, length, side), (0.0, length / 2, 0.0))
    points, tets, _ = tetrahedralize(vertices, faces, target_edge=side / 3, keep_surface=False)
    u = static_sag(
        points,
        tets,
        youngs_modulus=E,
        poisson_ratio=nu,
        density=rho,
        fixed=lambda x: x[:, 1] >= length - 1e-12,
    )
    x, y, z = points.T
    band = y <= length - 2 * side  # two sides from the clamp (Saint-Venant)
    # Lateral: u_x = a x y, u_z = a z y with a = -ν ρ g / E.
    lateral = np.concatenate([x[band] * y[band], z[band] * y[band]])
    a = lateral @ np.concatenate([u[band, 0], u[band, 2]]) / (lateral @ lateral)
    # Axial: u_y = b y²/2 + c r²/2 + d with b = ρ g / E and c = ν ρ g / E.
    design = np.column_stack(
        [0.5 * y[band] ** 2, 0.5 * (x[band] ** 2 + z[band] ** 2), np.ones(band.sum())]
    )
    (b, c, _), *_ = np.linalg.lstsq(design, u[band, 1], rcond=None)
    # P2 holds this quadratic field exactly; only the clamp perturbs it (measured: E within
    # 0.03 %, ν within 0.2 %).
    assert b == pytest.approx(rho * G / E, rel=0.005)  # the axial strain gives E
    assert -a / b == pytest.approx(nu, rel=0.01)  # the lateral contraction gives ν
    assert c / b == pytest.approx(nu, rel=0.02)


def test_bad_input_is_refused(beam):
    _, _, points, tets = beam
    kwargs = dict(youngs_modulus=1e3, density=1e3)
    with pytest.raises(ValueError, match="no node is clamped"):
        static_sag(points, tets, poisson_ratio=0.3, fixed=np.zeros(len(points), bool), **kwargs)
    with pytest.raises(ValueError, match="poisson_ratio"):
        static_sag(points, tets, poisson_ratio=0.5, fixed=lambda x: x[:, 0] < 1e-9, **kwargs)
    with pytest.raises(ValueError, match="bool mask"):
        static_sag(points, tets, poisson_ratio=0.3, fixed=np.zeros(3, bool), **kwargs)
    with pytest.raises(ValueError, match="order"):
        static_sag(
            points, tets, poisson_ratio=0.3, fixed=lambda x: x[:, 0] < 1e-9, order=3, **kwargs
        )


def test_relative_l2():
    reference = np.array([[3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    assert relative_l2(reference, reference) == 0.0
    assert relative_l2(reference * 1.1, reference) == pytest.approx(0.1)


@pytest.mark.slow
def test_sofa_liver_sag(shared_data):
    """The SOFA liver clamped within 1.5 cm of its top: P2 reference, and P1 close to it."""
    from metacut.io.surface_mesh import load_surface_mesh

    surface = load_surface_mesh(shared_data / "sofa" / "liver-smoothUV.obj", scale=0.03)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # its one small fold is repaired
        points, tets, ids = tetrahedralize(surface.vertices, surface.faces, target_edge=0.012)
    assert np.linalg.norm(points[ids] - surface.vertices, axis=1).max() < 1.5e-3
    y_top = surface.vertices[:, 1].max()
    kwargs = dict(
        youngs_modulus=5e3,
        poisson_ratio=0.45,
        density=1060.0,
        fixed=lambda x: x[:, 1] >= y_top - 0.015,
    )
    p2 = static_sag(points, tets, **kwargs)[ids]
    p1 = static_sag(points, tets, order=1, **kwargs)[ids]
    sag = np.linalg.norm(p2, axis=1)
    assert 0.070 < sag.max() < 0.090  # measured 80.7 mm (81.5 mm at target_edge 8 mm)
    assert 0.028 < np.sqrt(np.mean(sag**2)) < 0.036  # measured 32.2 mm
    assert relative_l2(p1, p2) < 0.10  # measured 5.9 %
