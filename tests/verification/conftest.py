"""Organs shared by the verification tests (built once per session)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import metacut as mc
from metacut.io.surface_mesh import SurfaceMesh, enclosed_volume
from metacut.sim.cutting.pieces import PieceSurface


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


def cut_sofa_liver(organ: mc.Organ, *, bend: float = 0.0) -> tuple[mc.Simulation, float]:
    """A through-cut of the SOFA liver, gravity off, no pins: a vertical blade taller than the
    liver sweeps across it along z in 30 frames at x = its middle + 1.3 mm, bowed ``bend`` m
    along x at its middle (a sine arc). Returns the simulation and the plane's x, m."""
    sim = mc.Simulation(organ, gravity=(0.0, 0.0, 0.0))
    vertices = organ.surface.vertices
    lower, upper = vertices.min(axis=0), vertices.max(axis=0)
    plane = 0.5 * (lower[0] + upper[0]) + 0.0013
    scalpel = sim.add_scalpel(length=upper[1] - lower[1] + 0.06)
    start = np.array([plane, lower[1] - 0.03, lower[2] - 0.01])
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    for frame in range(30):
        t = (frame + 1) / 30
        offset = np.array([bend * np.sin(np.pi * t), 0.0, (upper[2] - lower[2] + 0.02) * t])
        scalpel.move_to(start + offset)
        sim.step()
    scalpel.lift()
    return sim, plane


def largest_force_from_rest(sim: mc.Simulation) -> float:
    """N: the largest force that would move a point as far as one step from the model's rest
    positions (at rest velocity) moves it in a substep (0 for a stress-free rest state)."""
    rest = sim.model.point_rest_positions.copy()
    sim.set_point_positions(rest, np.zeros_like(rest))
    sim.step()
    h = sim.frame_dt / sim.solver.substeps
    moved = np.linalg.norm(sim.state.point_positions - rest, axis=1)
    return float((sim.model.point_masses * moved / h**2).max())


#: Worst triangle quality allowed anywhere on a cut surface (``triangle_quality``: 4 sqrt(3)
#: area / sum of squared edges, 1 equilateral); the worst over bench/cut_surface_fuzz.py's 100
#: strokes is 0.0026.
QUALITY_FLOOR = 1e-3


def assert_closed_manifold(
    vertices: np.ndarray, faces: np.ndarray, what: str, *, components: int | None = 1
) -> None:
    """A closed, consistently oriented 2-manifold with positive volume: every directed edge
    once, its reverse once. With ``components`` = 1, one surface of genus 0 (V - E + F = 2);
    None allows several components and any genus."""
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    _, counts = np.unique(directed, axis=0, return_counts=True)
    assert counts.max() == 1, f"{what}: an edge used twice in one direction (winding)"
    undirected, edge_counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert np.all(edge_counts == 2), f"{what}: {np.sum(edge_counts != 2)} edges not in 2 faces"
    if components == 1:
        used = len(np.unique(faces))
        assert used - len(undirected) + len(faces) == 2, f"{what}: Euler characteristic"
    assert enclosed_volume(vertices, faces) > 0.0, f"{what}: volume"


def assert_pieces_closed(sim: mc.Simulation, *, components: int | None = 1) -> list[PieceSurface]:
    """Every piece has a closed surface (``assert_closed_manifold``) and every face is in one."""
    surfaces = []
    for k, piece in enumerate(sim.pieces()):
        surface = piece.surface
        assert surface is not None, f"piece {k} has no surface"
        assert_closed_manifold(
            surface.rest_vertices, surface.faces, f"piece {k}", components=components
        )
        surfaces.append(surface)
    faces = sim.surface_faces()
    assert sum(len(s.faces) for s in surfaces) == len(faces)  # every face in one piece
    return surfaces


@pytest.fixture(scope="session")
def small_organ() -> mc.Organ:
    """The default liver with 150 spheres (fast to step)."""
    return mc.default_organ(spheres=150)
