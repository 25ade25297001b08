"""Link rule: capped, connected per shell, never across shells; CSR and Laplacian coordinates."""

from __future__ import annotations

import numpy as np

from metacut.geometry.sphere_graph import (
    adjacency_csr,
    build_links,
    component_count,
    laplacian_rest,
)


def chain(count: int, spacing: float, radius: float, offset: float = 0.0) -> np.ndarray:
    return np.column_stack([offset + spacing * np.arange(count), np.zeros(count), np.zeros(count)])


def test_a_chain_links_neighbours_only():
    centers = chain(5, 1.0, 0.6)
    links = build_links(centers, np.full(5, 0.6), np.zeros(5, dtype=np.int64))
    # overlaps only between neighbours (d = 1 < 1.2); the nearest-neighbour pairs at d = 2 do not
    # overlap and are only kept when needed for connectivity, which they are not
    np.testing.assert_array_equal(links, [[0, 1], [1, 2], [2, 3], [3, 4]])


def test_separated_spheres_of_one_shell_still_connect():
    # two clusters with a gap between them (no overlap across): the spanning forest bridges it
    centers = np.vstack([chain(3, 1.0, 0.6), chain(3, 1.0, 0.6, offset=10.0)])
    links = build_links(centers, np.full(6, 0.6), np.zeros(6, dtype=np.int64))
    assert component_count(links, 6) == 1
    assert [2, 3] in links.tolist()  # the closest pair across the gap


def test_one_component_per_shell_and_no_link_across_shells():
    centers = np.vstack([chain(4, 1.0, 0.6), chain(4, 1.0, 0.6, offset=3.5)])
    shells = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    links = build_links(centers, np.full(8, 0.6), shells)
    assert component_count(links, 8) == 2
    assert np.all(shells[links[:, 0]] == shells[links[:, 1]])


def test_dense_cluster_respects_the_cap_and_spreads_each_spheres_links_all_round():
    rng = np.random.default_rng(0)
    centers = rng.random((200, 3))
    radii = np.full(200, 0.3)  # every sphere overlaps dozens of others
    links = build_links(centers, radii, np.zeros(200, dtype=np.int64), max_links=9)
    degree = np.bincount(links.ravel(), minlength=200)
    assert degree.max() <= 9
    assert degree.min() >= 1
    assert component_count(links, 200) == 1
    linked = np.linalg.norm(centers[links[:, 0]] - centers[links[:, 1]], axis=1)
    assert linked.max() < 0.6  # every link is an overlap (r_i + r_j = 0.6)
    # Spread over directions: for the spheres away from the cube's faces, the mean of a sphere's
    # unit link directions is short. Measured 0.26 (widest first, the rule before: 0.50; nine
    # random directions: about 1/3).
    directions = (centers[links[:, 1]] - centers[links[:, 0]]) / linked[:, None]
    resultant = np.zeros((200, 3))
    np.add.at(resultant, links[:, 0], directions)
    np.add.at(resultant, links[:, 1], -directions)
    inner = np.all((centers > 0.3) & (centers < 0.7), axis=1)
    spread = np.linalg.norm(resultant[inner], axis=1) / degree[inner]
    assert spread.mean() < 0.33


def test_csr_and_laplacian_of_a_square():
    centers = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1.0]])
    links = np.array([[0, 1], [1, 2], [2, 3], [0, 3], [0, 4], [1, 4], [2, 4], [3, 4]])
    offsets, neighbors = adjacency_csr(links, 5)
    np.testing.assert_array_equal(offsets, [0, 3, 6, 9, 12, 16])
    np.testing.assert_array_equal(neighbors[12:], [0, 1, 2, 3])
    lap = laplacian_rest(centers.astype(np.float64), offsets, neighbors)
    # apex minus the mean of the square's corners (0.5, 0.5, 0)
    np.testing.assert_allclose(lap[4], [0.0, 0.0, 1.0])
    # corner 0: neighbours 1, 3, 4 -> mean (0.5, 0.5, 1/3)
    np.testing.assert_allclose(lap[0], [-0.5, -0.5, -1.0 / 3.0])


def test_far_apart_clusters_of_one_shell_are_bridged():
    # two tight clusters 1 m apart: every sphere's nearest neighbours are in its own cluster, so
    # only the bridging step can join them, with the closest pair across
    rng = np.random.default_rng(1)
    first = rng.random((12, 3)) * 0.1
    second = rng.random((12, 3)) * 0.1 + [1.0, 0.0, 0.0]
    centers = np.vstack([first, second])
    links = build_links(centers, np.full(24, 0.05), np.zeros(24, dtype=np.int64))
    assert component_count(links, 24) == 1
    across = links[(links[:, 0] < 12) & (links[:, 1] >= 12)]
    assert len(across) == 1
    a, b = across[0]
    assert a == np.argmax(first[:, 0]) and b == 12 + np.argmin(second[:, 0])
