"""Skin weights: partition of unity, exact rest and rigid reproduction, no binding across gaps."""

from __future__ import annotations

import numpy as np
import trimesh

from metacut.geometry.skin_binding import bind_skin, blend_skin
from metacut.geometry.surface_query import SurfaceQuery


def capsule_setup():
    mesh = trimesh.creation.capsule(height=0.1, radius=0.02, count=[24, 24])
    vertices = np.asarray(mesh.vertices)
    query = SurfaceQuery(vertices, np.asarray(mesh.faces, dtype=np.int64))
    z = np.linspace(-0.05, 0.05, 9)
    centers = np.column_stack([np.zeros(9), np.zeros(9), z])
    return vertices, centers, np.full(9, 0.02), query


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_weights_are_a_partition_of_unity():
    vertices, centers, radii, query = capsule_setup()
    idx, w = bind_skin(vertices, centers, radii, query)
    assert idx.shape == w.shape == (len(vertices), 4)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-15)
    assert np.all(w >= 0.0)
    assert idx.min() >= 0 and idx.max() < 9


def test_rest_pose_is_reproduced_exactly():
    vertices, centers, radii, query = capsule_setup()
    idx, w = bind_skin(vertices, centers, radii, query)
    np.testing.assert_allclose(blend_skin(idx, w, vertices, centers, centers), vertices, atol=1e-15)


def test_rigid_motion_is_reproduced():
    vertices, centers, radii, query = capsule_setup()
    idx, w = bind_skin(vertices, centers, radii, query)
    rot = rotation(np.array([1.0, 2.0, 0.5]), 0.7)
    shift = np.array([0.3, -0.1, 0.2])
    moved = centers @ rot.T + shift
    rotations = np.broadcast_to(rot, (len(centers), 3, 3))
    skinned = blend_skin(idx, w, vertices, centers, moved, rotations)
    np.testing.assert_allclose(skinned, vertices @ rot.T + shift, rtol=0, atol=1e-9 * 0.14)


def u_shaped_mesh() -> trimesh.Trimesh:
    """Two 20 mm-thick prongs (x in [-22, -2] and [2, 22] mm, y up to 60 mm) joined below y = -40 mm,
    z in [-10, 10] mm, by marching cubes on a 1 mm grid (so faces lie at the half-cell offsets)."""
    from skimage.measure import marching_cubes

    h = 0.001
    x = np.arange(-0.03, 0.0301, h)
    y = np.arange(-0.07, 0.0701, h)
    z = np.arange(-0.02, 0.0201, h)
    X, Y, Z = np.meshgrid(x, y, z, indexing="ij")
    prongs = (np.abs(X) > 0.002) & (np.abs(X) < 0.022) & (Y > -0.06) & (Y < 0.06)
    base = (np.abs(X) < 0.022) & (Y > -0.06) & (Y < -0.04)
    solid = ((prongs | base) & (np.abs(Z) < 0.01)).astype(np.float64)
    verts, faces, _, _ = marching_cubes(solid, 0.5, spacing=(h, h, h))
    mesh = trimesh.Trimesh(verts + np.array([x[0], y[0], z[0]]), faces[:, ::-1], process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def test_vertices_do_not_bind_across_a_thin_gap():
    # A U shape: two 0.1 m prongs separated by a 4 mm slot, joined at the bottom. A vertex on the
    # inner face of the left prong is 4 mm from the right prong's sphere surface, but the segment
    # to that sphere crosses the slot (outside the organ), so it must not bind to it.
    u_shape = u_shaped_mesh()
    query = SurfaceQuery(np.asarray(u_shape.vertices), np.asarray(u_shape.faces, dtype=np.int64))
    centers = np.array(
        [[-0.012, 0.03, 0.0], [0.012, 0.03, 0.0], [-0.012, -0.03, 0.0], [0.012, -0.03, 0.0]]
    )
    radii = np.full(4, 0.0095)
    vertex = np.array([[-0.00255, 0.0303, 0.0007]])  # on the left prong's inner face (x = -2.5 mm)
    idx, w = bind_skin(vertex, centers, radii, query, max_spheres=4)
    bound = set(idx[0][w[0] > 0].tolist())
    assert 0 in bound
    assert 1 not in bound and 3 not in bound
