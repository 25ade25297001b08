"""The global node lattice: site counts against volumes, stable keys, the neighbour table against
brute force, and the pieces a swept surface leaves."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from metacut.errors import SimulationError
from metacut.geometry.node_lattice import (
    connected_pieces,
    lattice_neighbors,
    lattice_neighbors_visible,
    lattice_positions,
    lattice_sites,
    neighbor_pairs,
    neighbors_drop_crossing,
)
from metacut.geometry.swept_surface import SweptSurface
from tests.conftest import make_box

S = 0.002  # lattice spacing, m


def box_sites(shape=(10, 8, 6)):
    """Keys and positions of a full lattice box with keys 0..shape-1."""
    upper = (np.array(shape) - 1) * S
    return lattice_sites(lambda p: np.ones(len(p), dtype=bool), np.zeros(3), upper, S)


def planar_cut(x0, *, z_stop=None, extent=0.05):
    """A blade along +y at x = x0 swept along +z (front side +x), through the whole box or
    stopping at z_stop."""
    surface = SweptSurface()
    y = np.linspace(-0.01, extent, 9)
    stop = extent if z_stop is None else z_stop
    z_values = np.linspace(-0.01, stop, 12)
    blades = [np.stack([np.full(9, x0), y, np.full(9, z)], 1) for z in z_values]
    for previous, current in itertools.pairwise(blades):
        surface.append_ribbon(previous, current, 0)
    return surface


def test_site_count_in_a_cube_and_a_sphere_matches_the_volume():
    """Sites per volume = 1 / s^3: a 4 cm cube at s = 2 mm holds (40/2)^3 = 8000 sites within
    the box-face rounding (20 or 21 per axis); a 3 cm sphere (icosphere, its mesh volume)
    holds V / s^3 within 2 % (surface error ~ area * s / (2 V) ... averages out)."""
    vertices, faces = make_box()
    cube = (vertices * 0.04 + 0.0013, faces)
    keys, positions = lattice_sites(cube, np.full(3, -0.01), np.full(3, 0.06), S)
    assert len(keys) == 20**3  # sites at 0.002 k inside (0.0013, 0.0413): k = 1 .. 20
    np.testing.assert_array_equal(positions, keys * S)

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.03)
    mesh = (np.asarray(sphere.vertices), np.asarray(sphere.faces, dtype=np.int64))
    keys, positions = lattice_sites(mesh, np.full(3, -0.031), np.full(3, 0.031), S)
    assert abs(len(keys) / (sphere.volume / S**3) - 1.0) < 0.02
    assert np.linalg.norm(positions, axis=1).max() <= 0.03 + 1e-12  # sites on vertices count

    # a callable test gives the same sites
    inside = lambda p: np.linalg.norm(p, axis=1) < 0.03  # noqa: E731
    keys_ball, _ = lattice_sites(inside, np.full(3, -0.031), np.full(3, 0.031), S)
    assert abs(len(keys_ball) / (4 / 3 * np.pi * 0.03**3 / S**3) - 1.0) < 0.02


def test_keys_and_positions_are_stable_between_calls_with_different_bounds():
    inside = lambda p: np.linalg.norm(p - 0.01, axis=1) < 0.02  # noqa: E731
    origin = np.array([0.0003, -0.0007, 0.0011])
    keys_a, pos_a = lattice_sites(
        inside, [-0.01, -0.01, -0.01], [0.02, 0.02, 0.02], S, origin=origin
    )
    keys_b, pos_b = lattice_sites(
        inside, [0.005, -0.003, 0.0], [0.04, 0.03, 0.025], S, origin=origin
    )
    common, in_a, in_b = np.intersect1d(
        keys_a @ [1 << 40, 1 << 20, 1], keys_b @ [1 << 40, 1 << 20, 1], return_indices=True
    )
    assert len(common) > 500
    np.testing.assert_array_equal(pos_a[in_a], pos_b[in_b])  # bit for bit
    np.testing.assert_array_equal(pos_b, lattice_positions(keys_b, S, origin))
    assert (pos_b >= [0.005, -0.003, 0.0]).all() and (pos_b <= [0.04, 0.03, 0.025]).all()
    # every site of b inside a's box is in a
    in_box_a = np.all((pos_b >= -0.01) & (pos_b <= 0.02), axis=1)
    assert in_box_a.sum() == len(common)


def test_neighbors_are_the_nearest_within_the_radius_in_order():
    rng = np.random.default_rng(2)
    points = rng.uniform(0, 0.02, (400, 3))
    radius, k = 0.004, 12
    table = lattice_neighbors(points, radius, k)
    distance = np.linalg.norm(points[:, None] - points[None], axis=2)
    np.fill_diagonal(distance, np.inf)
    for i in range(len(points)):
        order = np.argsort(distance[i], kind="stable")
        expected = order[distance[i, order] <= radius][:k]
        row = table[i][table[i] >= 0]
        np.testing.assert_array_equal(row, expected)
        assert (table[i, len(row) :] == -1).all()
    assert (table >= 0).sum(axis=1).max() == k and (table >= 0).sum(axis=1).min() < k


def test_a_planar_through_cut_leaves_exactly_two_pieces():
    """Cut through the box at x0 between columns and exactly through a column of sites (these
    belong to the front side, +x): two pieces, split at x0; before the cut, one."""
    _, positions = box_sites()
    table = lattice_neighbors(positions, 1.8 * S, 26)
    assert (table >= 0).sum(axis=1).max() == 26
    assert connected_pieces(len(positions), neighbor_pairs(table))[1] == 1
    for x0 in (4.4 * S, 4 * S):
        surface = planar_cut(x0)
        visible = lattice_neighbors_visible(positions, 1.8 * S, 26, surface)
        labels, count = connected_pieces(len(positions), neighbor_pairs(visible))
        assert count == 2
        front = positions[:, 0] >= x0
        assert len(np.unique(labels[front])) == 1 and len(np.unique(labels[~front])) == 1
        assert labels[front][0] != labels[~front][0]


def test_a_stopped_cut_leaves_one_piece_and_frame_updates_match_a_rebuild():
    """A cut that stops half way (tissue ahead of the blade holds) leaves one piece. Dropping
    crossing links frame by frame from the uncut table (each frame's triangles only) gives the
    table rebuilt against the whole surface (K holds every candidate, so no refill differs)."""
    _, positions = box_sites()
    full = lattice_neighbors(positions, 1.8 * S, 26)
    surface = SweptSurface()
    y = np.linspace(-0.01, 0.05, 9)
    table = full
    blades = [
        np.stack([np.full(9, 4.4 * S), y, np.full(9, z)], 1) for z in np.linspace(-0.01, 0.005, 10)
    ]
    for previous, current in itertools.pairwise(blades):
        new = surface.append_ribbon(previous, current, 0)
        table = neighbors_drop_crossing(positions, table, surface, triangle_range=new)
    np.testing.assert_array_equal(table, lattice_neighbors_visible(positions, 1.8 * S, 26, surface))
    assert (table >= 0).sum() < (full >= 0).sum()
    assert connected_pieces(len(positions), neighbor_pairs(table))[1] == 1


def test_connected_pieces_counts_isolated_points_and_refuses_bad_indices():
    labels, count = connected_pieces(6, np.array([[0, 1], [1, 2], [4, 5]]))
    assert count == 3
    assert labels[0] == labels[1] == labels[2] != labels[3] and labels[4] == labels[5]
    assert connected_pieces(3, np.zeros((0, 2), dtype=np.int64))[1] == 3
    with pytest.raises(SimulationError, match=r"pairs must index points 0..2, got indices 0..3"):
        connected_pieces(3, np.array([[0, 3]]))


def test_bad_input_is_refused_with_the_parameter_named():
    inside = lambda p: np.ones(len(p), dtype=bool)  # noqa: E731
    with pytest.raises(SimulationError, match=r"spacing must be a positive number of m, got -1\.0"):
        lattice_sites(inside, np.zeros(3), np.ones(3), -1.0)
    with pytest.raises(SimulationError, match=r"more than 50000000: use a larger spacing"):
        lattice_sites(inside, np.zeros(3), np.ones(3), 1e-4)
    with pytest.raises(SimulationError, match=r"upper \[0.0, 0.0, 0.0\] is below lower"):
        lattice_sites(inside, np.ones(3), np.zeros(3), 0.1)
    with pytest.raises(SimulationError, match="inside must be a function"):
        lattice_sites("sphere", np.zeros(3), np.ones(3), 0.1)
    with pytest.raises(SimulationError, match="max_neighbors must be a positive integer, got 0"):
        lattice_neighbors(np.zeros((3, 3)), 1.0, 0)
    with pytest.raises(SimulationError, match=r"neighbors must be an \(2, K\) integer table"):
        neighbors_drop_crossing(np.zeros((2, 3)), np.array([[5]]), SweptSurface())
