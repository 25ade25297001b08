"""Medial candidates: circumcentres, and the inscribed balls of shapes with known medial axes."""

from __future__ import annotations

import numpy as np
import trimesh

from metacut.geometry.medial_axis import medial_candidates, tetrahedron_circumcenters
from metacut.geometry.surface_query import SurfaceQuery


def test_circumcenter_of_the_unit_corner_tetrahedron():
    # vertices 0, e_x, e_y, e_z: circumcentre (1/2, 1/2, 1/2), radius sqrt(3)/2
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    centers, radii, kept = tetrahedron_circumcenters(points, np.array([[0, 1, 2, 3]]))
    np.testing.assert_allclose(centers, [[0.5, 0.5, 0.5]], atol=1e-15)
    np.testing.assert_allclose(radii, [np.sqrt(3) / 2])
    assert list(kept) == [0]


def test_flat_tetrahedra_are_skipped():
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=np.float64)
    centers, _, kept = tetrahedron_circumcenters(points, np.array([[0, 1, 2, 3]]))
    assert len(centers) == 0 and len(kept) == 0


def test_ball_candidates_peak_at_the_centre_with_the_ball_radius():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    query = SurfaceQuery(np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64))
    centers, radii = medial_candidates(
        query,
        sample_count=4000,
        min_radius=0.005,
        rng=np.random.default_rng(0),
        refine_tolerance=1e-4,
    )
    # the medial axis of a ball is its centre; the largest inscribed ball is the ball itself
    # (up to the faceting: the inscribed radius of this icosphere is 0.04985 m)
    assert np.linalg.norm(centers[0]) < 2e-3
    assert 0.0495 < radii[0] <= 0.05
    assert np.all(radii <= query.distance(centers) + 1e-12)  # no candidate protrudes


def test_box_candidates_lie_on_the_medial_sheet():
    # a 0.2 × 0.1 × 0.02 slab: medial balls have radius ≤ 0.01 and sit near the mid-plane z = 0
    mesh = trimesh.creation.box((0.2, 0.1, 0.02)).subdivide().subdivide()
    query = SurfaceQuery(np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64))
    centers, radii = medial_candidates(
        query,
        sample_count=6000,
        min_radius=0.008,
        rng=np.random.default_rng(0),
        refine_tolerance=1e-4,
    )
    assert len(radii) > 50
    assert radii.max() <= 0.01 + 1e-12
    np.testing.assert_allclose(centers[:, 2], 0.0, atol=0.002)
