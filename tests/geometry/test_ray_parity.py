"""The ray-parity inside test (``SurfaceQuery.contains``) against libigl's winding number,
including rays that run exactly through mesh edges and vertices."""

from __future__ import annotations

import numpy as np
import trimesh

from metacut.geometry.surface_query import SurfaceQuery


def query_of(mesh: trimesh.Trimesh) -> SurfaceQuery:
    return SurfaceQuery(np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64))


def test_random_points_agree_with_the_winding_number():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    query = query_of(mesh)
    points = np.random.default_rng(0).uniform(-0.06, 0.06, (20_000, 3))
    contains = query.contains(points)
    np.testing.assert_array_equal(contains, query.inside(points))
    radius = np.linalg.norm(points, axis=1)
    assert contains[radius < 0.049].all() and not contains[radius > 0.05].any()


def test_rays_through_edges_and_vertices_count_once():
    """On a capsule's symmetry planes (its +z rays run through the columns of vertices and the
    edges between them) and above the grid of a subdivided box's vertices, every point agrees
    with the winding number. Counting an edge for neither triangle beside it (strict
    inequalities) called every one of the capsule's plane points outside."""
    capsule = trimesh.creation.capsule(height=0.1, radius=0.02, count=[24, 24])
    query = query_of(capsule)
    s = np.linspace(-0.018, 0.018, 37)
    z = np.linspace(-0.065, 0.065, 27)
    plane_x = np.stack(np.meshgrid(np.zeros(1), s, z, indexing="ij"), -1).reshape(-1, 3)
    plane_y = np.stack(np.meshgrid(s, np.zeros(1), z, indexing="ij"), -1).reshape(-1, 3)
    points = np.concatenate([plane_x, plane_y])
    inside = query.inside(points)
    assert inside.sum() > 0.8 * len(points)
    np.testing.assert_array_equal(query.contains(points), inside)

    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04)).subdivide().subdivide()
    query = query_of(box)
    grid = np.linspace(-0.025, 0.025, 11)  # through the box's vertex grid at 0.01 spacing
    points = np.stack(np.meshgrid(grid, grid, np.linspace(-0.015, 0.015, 4)), -1).reshape(-1, 3)
    expected = np.all(np.abs(points) < 0.02, axis=1)
    np.testing.assert_array_equal(query.contains(points), expected)
