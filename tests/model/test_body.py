"""The body's batched set-up against the readable per-sphere loops it replaced, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from metacut import Organ, SurfaceMesh, build_organ
from metacut.errors import SimulationError
from metacut.geometry.edge_colouring import greedy_edge_colours
from metacut.model import body
from metacut.model.body import build_body
from metacut.model.material import Material


@pytest.fixture(scope="module")
def organ() -> Organ:
    mesh = trimesh.creation.capsule(height=0.08, radius=0.02, count=[24, 24])
    surface = SurfaceMesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        name="capsule",
    )
    return build_organ(surface, spheres=80, seed=2)


def reference_edge_colours(links: np.ndarray, point_count: int) -> np.ndarray:
    """Greedy edge colouring with a set of used colours per point."""
    used: list[set[int]] = [set() for _ in range(point_count)]
    colours = np.empty(len(links), dtype=np.int64)
    for e, (p, q) in enumerate(links.tolist()):
        taken = used[p] | used[q]
        c = 0
        while c in taken:
            c += 1
        colours[e] = c
        used[p].add(c)
        used[q].add(c)
    return colours


def reference_clusters(sphere_points, offsets, neighbors):
    members = [
        np.concatenate([sphere_points[i], sphere_points[neighbors[offsets[i] : offsets[i + 1]], 0]])
        for i in range(len(sphere_points))
    ]
    cluster_offsets = np.concatenate([[0], np.cumsum([len(m) for m in members])]).astype(np.int64)
    return cluster_offsets, np.concatenate(members).astype(np.int64)


def reference_cluster_shape(positions, masses, cluster_offsets, cluster_points):
    shape = np.empty((len(cluster_points), 3))
    rest_offsets = np.empty((len(cluster_points), 3))
    for i in range(len(cluster_offsets) - 1):
        members = cluster_points[cluster_offsets[i] : cluster_offsets[i + 1]]
        m = masses[members]
        mean = m @ positions[members] / m.sum()
        rel = positions[members] - mean
        moment = (rel * m[:, None]).T @ rel
        shape[cluster_offsets[i] : cluster_offsets[i + 1]] = np.linalg.solve(
            moment, (rel * m[:, None]).T
        ).T
        rest_offsets[cluster_offsets[i] : cluster_offsets[i + 1]] = rel
    return shape, rest_offsets


def reference_mean_neighbor_distance(centers, offsets, neighbors, radii):
    out = radii.copy()
    for i in range(len(radii)):
        ring = neighbors[offsets[i] : offsets[i + 1]]
        if len(ring):
            out[i] = np.linalg.norm(centers[ring] - centers[i], axis=1).mean()
    return out


def test_edge_colours_match_the_set_based_loop_and_no_colour_meets_twice_at_a_point():
    rng = np.random.default_rng(3)
    links = rng.integers(0, 60, size=(900, 2))
    links = links[links[:, 0] != links[:, 1]]
    colours = greedy_edge_colours(links, 60)
    assert colours.dtype == np.int64
    np.testing.assert_array_equal(colours, reference_edge_colours(links, 60))
    ends = np.concatenate([links[:, 0], links[:, 1]]) * (colours.max() + 1) + np.tile(colours, 2)
    assert len(np.unique(ends)) == len(ends)
    assert greedy_edge_colours(np.empty((0, 2), dtype=np.int64), 4).shape == (0,)


def test_batched_clusters_and_shapes_equal_the_per_sphere_loops(organ):
    model = build_body(organ, Material())
    offsets = organ.sphere_neighbor_offsets
    neighbors = organ.sphere_neighbor_indices
    expected = reference_clusters(model.sphere_points, offsets, neighbors)
    for got, want in zip(
        body._clusters(model.sphere_points, offsets, neighbors), expected, strict=True
    ):
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(model.cluster_offsets, expected[0])
    np.testing.assert_array_equal(model.cluster_points, expected[1])
    shape = reference_cluster_shape(model.point_rest_positions, model.point_masses, *expected)
    np.testing.assert_array_equal(model.cluster_shape, shape[0])
    np.testing.assert_array_equal(model.cluster_rest_offsets, shape[1])
    centers = np.asarray(organ.sphere_centers, dtype=np.float64)
    radii = np.asarray(organ.sphere_radii, dtype=np.float64)
    np.testing.assert_array_equal(
        body._mean_neighbor_distance(centers, offsets, neighbors, radii),
        reference_mean_neighbor_distance(centers, offsets, neighbors, radii),
    )


def test_link_groups_are_colour_sorted_and_no_colour_meets_twice_at_a_point(organ):
    model = build_body(organ, Material())
    bounds = model.link_part_offsets
    for g in range(len(bounds) - 1):
        links = model.link_points[bounds[g] : bounds[g + 1]]
        colours = reference_edge_colours(links, model.point_count)
        assert np.all(np.diff(colours) >= 0)
        ends = np.concatenate([links[:, 0], links[:, 1]]) * (colours.max() + 1)
        ends += np.tile(colours, 2)
        assert len(np.unique(ends)) == len(ends)


def test_a_degenerate_cluster_is_refused_naming_its_sphere():
    positions = np.zeros((10, 3))
    positions[:5, 0] = np.arange(5.0)
    positions[5:] = np.random.default_rng(0).random((5, 3))
    offsets = np.array([0, 5, 10], dtype=np.int64)
    with pytest.raises(SimulationError, match="sphere 0: its cluster of 5 points is degenerate"):
        body._cluster_shape(positions, np.ones(10), offsets, np.arange(10))
