"""The cut surface (docs/cutting.md, "The cut surface"): after a stroke the skin is open along
the blade's path and every piece is closed by cut faces lying on the swept surface."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import trimesh

import metacut as mc
from metacut.io.surface_mesh import CUT_FACE, triangle_quality
from metacut.sim.cutting.pieces import PieceSurface
from tests.verification.conftest import (
    QUALITY_FLOOR,
    assert_pieces_closed,
    box_organ,
    cut_sofa_liver,
)
from tests.verification.test_cutting import CUT_X, HEIGHT, LENGTH, WIDTH, _through_cut


def cut_area(surface: PieceSurface) -> float:
    """m^2, of the piece's cut faces at rest."""
    v, f = surface.rest_vertices, surface.faces[surface.face_materials == CUT_FACE]
    return float(
        0.5
        * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum()
    )


@pytest.fixture(scope="module")
def box() -> mc.Organ:
    return box_organ(LENGTH, HEIGHT, WIDTH, spheres=120)


@pytest.fixture(scope="module")
def box_cut(box: mc.Organ) -> mc.Simulation:
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    _through_cut(sim)
    return sim


def test_a_planar_through_cut_of_a_box_closes_both_pieces(box_cut: mc.Simulation) -> None:
    surfaces = assert_pieces_closed(box_cut)
    assert len(surfaces) == 2
    for surface in surfaces:
        # the cross-section is HEIGHT x WIDTH; measured: equal to 1e-9
        assert cut_area(surface) == pytest.approx(HEIGHT * WIDTH, rel=0.02)
        on_cut = np.unique(surface.faces[surface.face_materials == CUT_FACE])
        assert np.abs(surface.rest_vertices[on_cut, 0] - CUT_X).max() < 1e-6


def test_every_cut_face_vertex_lies_on_the_swept_surface(box_cut: mc.Simulation) -> None:
    surface = box_cut.organ.surface
    cut = np.unique(surface.faces[surface.materials() == CUT_FACE])
    distance = box_cut._cutter.sweep.distance_to_surface(surface.vertices[cut])
    assert distance.max() < 0.005 * surface.bbox_diagonal()
    assert distance.max() < 1e-6  # measured: 2e-8 m (the blade mapped to rest)


def test_the_pieces_volumes_sum_to_the_box_and_split_at_the_cut(
    box_cut: mc.Simulation, box: mc.Organ
) -> None:
    volumes = sorted(
        trimesh.Trimesh(s.rest_vertices, s.faces, process=False).volume
        for s in assert_pieces_closed(box_cut)
    )
    expected = sorted([CUT_X * HEIGHT * WIDTH, (LENGTH - CUT_X) * HEIGHT * WIDTH])
    assert volumes == pytest.approx(expected, rel=1e-6)
    assert sum(volumes) == pytest.approx(box.surface.volume(), rel=1e-9)


def test_the_cut_surface_is_textured_as_interior_tissue(box_cut: mc.Simulation) -> None:
    capsule, interior = box_cut.surface_textures()
    assert interior is not None and interior.dtype == np.uint8 and interior.shape[2] == 3
    uvs = box_cut.surface_corner_uvs()
    cut = box_cut.surface_face_materials() == CUT_FACE
    assert np.isfinite(uvs).all() and uvs[cut].min() >= 0.0 and uvs[cut].max() <= 1.0
    from metacut.geometry.cut_texture import sample_texture

    colours = sample_texture(interior, uvs[cut].reshape(-1, 2)).astype(float)
    assert colours[:, 0].mean() > colours[:, 2].mean() + 20  # red-brown, not grey
    del capsule


def test_a_cut_organ_reloads_with_its_cut_surface(box_cut: mc.Simulation, tmp_path) -> None:
    path = tmp_path / "cut.organ"
    box_cut.organ.save(path)
    organ = mc.load_organ(path)
    for name in ("vertices", "faces", "corner_uvs", "face_materials", "cut_texture"):
        np.testing.assert_array_equal(
            getattr(organ.surface, name), getattr(box_cut.organ.surface, name)
        )
    sim = mc.Simulation(organ, gravity=(0.0, 0.0, 0.0))
    assert len(assert_pieces_closed(sim)) == 2
    np.testing.assert_allclose(sim.surface_vertices(), organ.surface.vertices, atol=1e-12)


def test_after_the_cut_the_pieces_move_apart_with_their_own_surfaces(box: mc.Organ) -> None:
    """The free piece falls onto a table; its surface (cut face included) goes with it, and
    the pinned piece's stays: nothing is glued across the cut."""
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    sim.pin(region=mc.Box((-1.0, -1.0, -1.0), (0.02, 1.0, 1.0)))
    sim.set_table(-0.5 * HEIGHT - 0.05)
    _through_cut(sim)
    sim.control.gravity = np.array([0.0, -9.81, 0.0])
    sim.step(60)
    held, free = sorted(assert_pieces_closed(sim), key=lambda s: s.rest_vertices[:, 0].mean())
    drop_free = free.rest_vertices[:, 1] - free.vertices[:, 1]
    drop_held = held.rest_vertices[:, 1] - held.vertices[:, 1]
    assert drop_free.min() > 0.02  # every vertex of the free piece fell (cut face included)
    assert np.abs(drop_held).max() < 0.015  # the held one sags a little
    cut = np.unique(free.faces[free.face_materials == CUT_FACE])
    assert drop_free[cut].min() > 0.02


@dataclass
class Incision:
    closed_before: bool
    gap_before: float
    gap_after: float
    visible_before: int
    visible_after: int


def _lip_gap(sim: mc.Simulation) -> float:
    """m: the largest distance between two surface vertices that share a rest position on
    the lips (the two copies of a curve point)."""
    surface = sim.organ.surface
    rest = surface.vertices
    _, inverse, counts = np.unique(rest, axis=0, return_inverse=True, return_counts=True)
    twins = np.flatnonzero(counts[inverse] == 2)
    order = twins[np.argsort(inverse[twins], kind="stable")]
    x = sim.state.surface_vertices
    return float(np.linalg.norm(x[order[0::2]] - x[order[1::2]], axis=1).max(initial=0.0))


def _cut_faces_seen_from_above(sim: mc.Simulation) -> int:
    """Vertical rays on a 120 x 120 grid over the organ whose first hit from above is a cut
    face (the highest face over the ray's (x, z))."""
    x = sim.state.surface_vertices
    faces = sim.surface_faces()
    lower, upper = x.min(axis=0), x.max(axis=0)
    gx, gz = np.meshgrid(np.linspace(lower[0], upper[0], 120), np.linspace(lower[2], upper[2], 120))
    rays = np.stack([gx.ravel(), gz.ravel()], axis=1)
    a, b, c = (x[faces[:, k]][:, [0, 2]] for k in range(3))
    ya, yb, yc = (x[faces[:, k], 1] for k in range(3))
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    upright = np.abs(det) > 1e-14
    best_height = np.full(len(rays), -np.inf)
    best_face = np.full(len(rays), -1)
    for f in np.flatnonzero(upright):
        d = rays - a[f]
        s = (d[:, 0] * (c[f, 1] - a[f, 1]) - d[:, 1] * (c[f, 0] - a[f, 0])) / det[f]
        t = (d[:, 1] * (b[f, 0] - a[f, 0]) - d[:, 0] * (b[f, 1] - a[f, 1])) / det[f]
        inside = (s >= 0.0) & (t >= 0.0) & (s + t <= 1.0)
        height = ya[f] + s * (yb[f] - ya[f]) + t * (yc[f] - ya[f])
        higher = inside & (height > best_height)
        best_height[higher] = height[higher]
        best_face[higher] = f
    materials = sim.surface_face_materials()
    hit = best_face[best_face >= 0]
    return int(np.count_nonzero(materials[hit] == CUT_FACE))


@pytest.fixture(scope="module")
def incision(box: mc.Organ) -> Incision:
    """A slit into the top of the box (the blade 1.5 cm deep, along z across its middle); a
    grasper takes the top edge on the +x lip and pulls it away from the cut."""
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    sim.pin(region=mc.Box((-1.0, -1.0, -1.0), (0.01, 1.0, 1.0)))
    scalpel = sim.add_scalpel(length=0.05)
    start = np.array([CUT_X, 0.5 * HEIGHT - 0.015, -0.5 * WIDTH - 0.01])
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    for frame in range(12):
        scalpel.move_to(start + np.array([0.0, 0.0, (WIDTH + 0.02) * (frame + 1) / 12]))
        sim.step()
    scalpel.lift()
    surfaces = assert_pieces_closed(sim)
    gap_before = _lip_gap(sim)
    visible_before = _cut_faces_seen_from_above(sim)
    grasper = sim.add_grasper(jaw_radius=0.012)
    jaw = np.array([CUT_X + 0.012, 0.5 * HEIGHT, 0.0])
    grasper.move_to(jaw)
    grasper.close()
    for frame in range(30):
        grasper.move_to(jaw + np.array([0.015, 0.005, 0.0]) * (frame + 1) / 30)
        sim.step()
    return Incision(
        closed_before=len(surfaces) == 1,
        gap_before=gap_before,
        gap_after=_lip_gap(sim),
        visible_before=visible_before,
        visible_after=_cut_faces_seen_from_above(sim),
    )


def test_a_partial_incision_is_one_closed_surface_with_a_slit(incision: Incision) -> None:
    assert incision.closed_before
    assert incision.gap_before < 1e-4


def test_pulling_a_lip_opens_the_wound_and_shows_its_cut_faces(incision: Incision) -> None:
    assert incision.gap_after > 0.005  # the lips part by more than 5 mm
    assert incision.visible_after > 10 * max(incision.visible_before, 1)


def test_a_second_stroke_across_the_first_leaves_every_piece_closed(box: mc.Organ) -> None:
    """A through-cut at x = CUT_X, then a through-cut along x across it (z = 3.1 mm): four
    pieces, each closed; the second stroke splits the first's cut faces."""
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    _through_cut(sim)
    scalpel = sim.scalpel if hasattr(sim, "scalpel") else sim.tools[-1]
    start = np.array([-0.01, -0.5 * HEIGHT - 0.03, 0.0031])
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    for frame in range(24):
        scalpel.move_to(start + np.array([(LENGTH + 0.02) * (frame + 1) / 24, 0.0, 0.0]))
        sim.step()
    scalpel.lift()
    surfaces = assert_pieces_closed(sim)
    assert len(surfaces) == 4
    volumes = sum(trimesh.Trimesh(s.rest_vertices, s.faces, process=False).volume for s in surfaces)
    assert volumes == pytest.approx(LENGTH * HEIGHT * WIDTH, rel=1e-6)


@pytest.mark.parametrize("curved", [False, True], ids=["straight", "curved"])
def test_a_cut_through_the_sofa_liver_leaves_watertight_pieces(shared_data, curved) -> None:
    organ = mc.build_organ(
        shared_data / "sofa" / "liver-smoothUV.obj", scale=0.03, spheres=200, seed=1, quiet=True
    )
    sim, _ = cut_sofa_liver(organ, bend=0.04 if curved else 0.0)  # an arc 4 cm out
    surfaces = assert_pieces_closed(sim)
    assert len(surfaces) >= 2
    volumes = []
    for surface in surfaces:
        mesh = trimesh.Trimesh(surface.rest_vertices, surface.faces, process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent
        volumes.append(mesh.volume)
    assert sum(volumes) == pytest.approx(organ.surface.volume(), rel=0.02)
    quality = triangle_quality(sim.organ.surface.vertices, sim.organ.surface.faces)
    assert quality.min() > QUALITY_FLOOR
