"""The skin near a hard pin: vertices inside follow the pin, those within the skin's reach blend
into it, and every row's weights still sum to 1 (metacut/sim/skinning/pin_skin.py)."""

from __future__ import annotations

import numpy as np
import pytest

from metacut.geometry.regions import Box
from metacut.sim.skinning.pin_skin import hold_skin


def test_vertices_in_and_near_a_pin_follow_it_in_proportion_to_their_distance():
    # Three spheres of radius 2 cm; vertices on the x axis at -1, 0.5, 1, 1.5 and 3 cm from a
    # box that ends at x = 0.
    radii = np.array([0.02, 0.02, 0.02])
    vertices = np.array([[x, 0.0, 0.0] for x in (-0.01, 0.005, 0.01, 0.015, 0.03)])
    indices = np.tile(np.array([[0, 1, 2]]), (5, 1))
    weights = np.tile(np.array([[0.5, 0.3, 0.2]]), (5, 1))
    box = Box([-1.0, -1.0, -1.0], [0.0, 1.0, 1.0])
    held, shares = hold_skin(indices, weights, vertices, radii, [box], 3)
    assert shares.sum(axis=1) == pytest.approx(np.ones(5), abs=1e-15)
    bone = np.where(held == 3, shares, 0.0).sum(axis=1)
    # Inside: the bone alone; then 1 - d / delta with delta = 2 cm (the spheres' mean radius).
    assert bone == pytest.approx([1.0, 0.75, 0.5, 0.25, 0.0])
    assert np.array_equal(held[0] == 3, [False, False, True])  # the lightest slot holds it
    assert np.all(shares[0][held[0] != 3] == 0.0)
    # Beyond the reach the binding is untouched; in the band the spheres keep their ratios.
    assert np.array_equal(held[4], indices[4]) and np.array_equal(shares[4], weights[4])
    assert shares[1, 0] / shares[1, 1] == pytest.approx(0.5 / 0.3)


def test_the_nearest_of_two_pins_takes_a_vertex():
    radii = np.array([0.02, 0.02])
    vertices = np.array([[0.004, 0.0, 0.0], [0.016, 0.0, 0.0]])
    indices = np.array([[0, 1], [0, 1]])
    weights = np.array([[0.6, 0.4], [0.6, 0.4]])
    left = Box([-1.0, -1.0, -1.0], [0.0, 1.0, 1.0])
    right = Box([0.02, -1.0, -1.0], [1.0, 1.0, 1.0])
    held, shares = hold_skin(indices, weights, vertices, radii, [left, right], 2)
    assert held[0].tolist() == [0, 2] and shares[0, 1] == pytest.approx(0.8)
    assert held[1].tolist() == [0, 3] and shares[1, 1] == pytest.approx(0.8)
