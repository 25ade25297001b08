"""Organs shared by the verification tests (built once per session)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import metacut as mc
from metacut.io.surface_mesh import SurfaceMesh


def box_organ(length: float, height: float, width: float, *, spheres: int) -> mc.Organ:
    """Organ of a box ``[0, length] x [-h/2, h/2] x [-w/2, w/2]`` (m), twice-subdivided faces."""
    mesh = trimesh.creation.box(extents=[length, height, width]).subdivide().subdivide()
    surface = SurfaceMesh(
        vertices=np.asarray(mesh.vertices) + np.array([length / 2.0, 0.0, 0.0]),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        name="box",
    )
    return mc.build_organ(surface, spheres=spheres, seed=1)


def assert_two_pieces_split_by_plane(sim: mc.Simulation, organ: mc.Organ, plane: float) -> None:
    """After a planar through-cut at x = ``plane``: exactly two pieces, each on one side, no
    live link across the plane, mass equal to 1e-12 and rest volumes summing to the organ's
    surface volume within 2 %."""
    pieces = sim.pieces()
    assert len(pieces) == 2
    model = sim.model
    rest = model.point_rest_positions
    live = model.link_points[np.isfinite(model.link_compliances)]
    side = rest[:, 0] >= plane
    assert np.count_nonzero(side[live[:, 0]] != side[live[:, 1]]) == 0
    centres = rest[model.sphere_centre_points]
    for piece in pieces:
        on = centres[piece.spheres, 0] >= plane
        assert on.all() or not on.any()
    mass = organ.sphere_masses.sum()
    assert abs(model.point_masses.sum() - mass) <= 1e-12 * mass
    assert sum(p.rest_volume for p in pieces) == pytest.approx(organ.surface.volume(), rel=0.02)


def largest_force_from_rest(sim: mc.Simulation) -> float:
    """N: the largest force that would move a point as far as one step from the model's rest
    positions (at rest velocity) moves it in a substep (0 for a stress-free rest state)."""
    rest = sim.model.point_rest_positions.copy()
    sim.set_point_positions(rest, np.zeros_like(rest))
    sim.step()
    h = sim.frame_dt / sim.solver.substeps
    moved = np.linalg.norm(sim.state.point_positions - rest, axis=1)
    return float((sim.model.point_masses * moved / h**2).max())


@pytest.fixture(scope="session")
def small_organ() -> mc.Organ:
    """The default liver with 150 spheres (fast to step)."""
    return mc.default_organ(spheres=150)
