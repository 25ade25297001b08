"""Midpoint subdivision: x4 faces per level, same closed surface, same volume, same texture map."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from metacut.geometry.subdivision import subdivide_once, subdivide_surface
from metacut.io.surface_mesh import SurfaceMesh, load_surface_mesh
from tests.conftest import edge_face_counts, make_box


def textured_box() -> SurfaceMesh:
    """The unit cube with random per-corner UVs (each face its own chart) and a tiny texture."""
    vertices, faces = make_box()
    uvs = np.random.default_rng(3).random((len(faces), 3, 2))
    texture = np.zeros((4, 4, 3), dtype=np.uint8)
    return SurfaceMesh(vertices, faces, corner_uvs=uvs, texture=texture, name="box")


def textured_sphere() -> SurfaceMesh:
    """A curved closed surface (icosphere, radius 0.05 m) with UVs from the vertex positions."""
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    faces = np.asarray(sphere.faces, dtype=np.int64)
    vertices = np.asarray(sphere.vertices, dtype=np.float64)
    uvs = 0.5 + 5.0 * vertices[faces][:, :, :2]
    return SurfaceMesh(vertices, faces, corner_uvs=uvs, texture=np.zeros((2, 2, 3), np.uint8))


@pytest.mark.parametrize("levels", [1, 2, 3])
def test_each_level_multiplies_the_face_count_by_four(levels):
    mesh = textured_box()
    # The smallest whole number of levels reaching the target: 12 -> 48 -> 192 -> 768.
    out = subdivide_surface(mesh, 12 * 4 ** (levels - 1) + 1)
    assert out.face_count == 12 * 4**levels
    assert out.notes[-1] == f"midpoint-subdivided {levels} time(s): 12 -> {out.face_count} faces"
    assert out.faces.dtype == np.int64 and out.vertices.dtype == np.float64


def test_exact_target_takes_no_extra_level_and_small_target_returns_the_mesh():
    mesh = textured_box()
    assert subdivide_surface(mesh, 48).face_count == 48
    assert subdivide_surface(mesh, 12) is mesh
    assert subdivide_surface(mesh, 1) is mesh


@pytest.mark.parametrize("make", [textured_box, textured_sphere])
def test_result_is_a_closed_manifold_with_the_same_topology(make):
    mesh = make()
    out = subdivide_surface(mesh, 16 * mesh.face_count)
    counts = edge_face_counts(out.faces)
    assert np.all(counts == 2)  # every edge shared by exactly two faces: closed, manifold
    # Euler characteristic V - E + F of a sphere-like surface stays 2.
    assert out.vertex_count - len(counts) + out.face_count == 2
    assert len(np.unique(out.faces)) == out.vertex_count  # no stray vertices
    assert np.all(out.faces[:, 0] != out.faces[:, 1]) and np.all(out.faces[:, 1] != out.faces[:, 2])


@pytest.mark.parametrize("make", [textured_box, textured_sphere])
def test_volume_shape_and_orientation_are_kept(make):
    mesh = make()
    out = subdivide_surface(mesh, 16 * mesh.face_count)
    # New vertices lie on the old flat triangles, so the enclosed volume is unchanged: only
    # rounding of the midpoints (a few ulps of the coordinates) separates the two.
    assert out.volume() == pytest.approx(mesh.volume(), rel=1e-12)
    np.testing.assert_array_equal(out.vertices[: mesh.vertex_count], mesh.vertices)
    # Every grandchild's normal points the way of its ancestor's (winding kept).
    parent = np.repeat(np.arange(mesh.face_count), 16)
    v = out.vertices[out.faces]
    child_n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    w = mesh.vertices[mesh.faces[parent]]
    parent_n = np.cross(w[:, 1] - w[:, 0], w[:, 2] - w[:, 0])
    cos = np.einsum("ij,ij->i", child_n, parent_n) / (
        np.linalg.norm(child_n, axis=1) * np.linalg.norm(parent_n, axis=1)
    )
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    # Surface area is unchanged too (the children tile the parent).
    assert out.face_areas().sum() == pytest.approx(mesh.face_areas().sum(), rel=1e-12)


def test_original_corner_uvs_are_kept_and_midpoints_interpolated():
    mesh = textured_box()
    vertices, faces, uvs = subdivide_once(mesh.vertices, mesh.faces, mesh.corner_uvs)
    parent = mesh.corner_uvs
    # Children 4f, 4f+1, 4f+2 hold the parent's corners 0, 1, 2 at the same corner slot.
    for k in range(3):
        np.testing.assert_array_equal(uvs[4 * np.arange(12) + k, k], parent[:, k])
        np.testing.assert_array_equal(faces[4 * np.arange(12) + k, k], mesh.faces[:, k])
    # The middle child's corners are the edge midpoints ab, bc, ca, in UV as in space.
    middle = uvs[4 * np.arange(12) + 3]
    np.testing.assert_allclose(middle[:, 0], 0.5 * (parent[:, 0] + parent[:, 1]), atol=1e-16)
    np.testing.assert_allclose(middle[:, 1], 0.5 * (parent[:, 1] + parent[:, 2]), atol=1e-16)
    np.testing.assert_allclose(middle[:, 2], 0.5 * (parent[:, 2] + parent[:, 0]), atol=1e-16)
    corners = mesh.vertices[mesh.faces]
    np.testing.assert_allclose(
        vertices[faces[4 * np.arange(12) + 3, 0]], 0.5 * (corners[:, 0] + corners[:, 1])
    )


def test_texture_name_and_missing_uvs_are_carried_through():
    mesh = textured_box()
    out = subdivide_surface(mesh, 100)
    assert out.texture is mesh.texture and out.name == "box"
    bare = SurfaceMesh(mesh.vertices, mesh.faces)
    assert subdivide_surface(bare, 100).corner_uvs is None


def test_a_shared_corner_gets_the_same_uv_on_both_sides_of_an_interior_edge():
    """Inside one chart (UVs from positions) the midpoint UV seen from either face agrees."""
    out = subdivide_surface(textured_sphere(), 10_000)
    expected = 0.5 + 5.0 * out.vertices[out.faces][:, :, :2]
    np.testing.assert_allclose(out.corner_uvs, expected, atol=1e-12)


@pytest.mark.parametrize("bad", [0, -5, 2.5, True, "100", 10**9])
def test_bad_target_is_refused_with_the_parameter_named(bad):
    with pytest.raises(ValueError, match="target_faces must be"):
        subdivide_surface(textured_box(), bad)


def test_sofa_liver_reaches_100k_faces_in_three_levels(shared_data):
    path = shared_data / "sofa" / "liver-smoothUV.obj"
    liver = load_surface_mesh(path, texture=path.with_name("liver-texture-square.png"))
    out = subdivide_surface(liver, 100_000)
    assert (liver.face_count, out.face_count) == (4384, 4384 * 64)
    assert np.all(edge_face_counts(out.faces) == 2)
    assert out.volume() == pytest.approx(liver.volume(), rel=1e-12)
    assert out.texture is liver.texture and out.corner_uvs.shape == (out.face_count, 3, 2)
