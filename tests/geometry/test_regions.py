"""Regions: which points, how much of each segment and how much of each sphere's material a box,
a union of balls or a surface spot holds."""

from __future__ import annotations

import numpy as np
import pytest

from metacut.errors import SimulationError
from metacut.geometry.regions import (
    HELD_GRID_RADII,
    SEGMENT_SAMPLES,
    Balls,
    Box,
    SurfaceSpot,
    held_fractions,
    held_material,
)

#: The midpoint rule over SEGMENT_SAMPLES samples is exact to half a sample at each crossing.
RESOLUTION = 1.0 / SEGMENT_SAMPLES


def test_box_holds_its_inside_and_its_faces():
    box = Box([0.0, 0.0, 0.0], [1.0, 2.0, 3.0])
    points = np.array([[0.5, 1.0, 1.5], [1.0, 2.0, 3.0], [1.0 + 1e-9, 1.0, 1.0], [0.5, -1e-9, 1.0]])
    assert box.contains(points).tolist() == [True, True, False, False]


def test_balls_hold_what_lies_within_any_radius():
    balls = Balls([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]], [0.25, 0.01])
    points = np.array(
        [
            [0.249, 0.0, 0.0],  # in the big ball
            [0.251, 0.0, 0.0],  # between the two
            [0.0, 0.0, -0.249],
            [0.295, 0.0, 0.0],  # in the small ball
            [0.3, 0.0, 0.0],  # at its centre (distance 0 is a distance)
            [0.311, 0.0, 0.0],
            # Nearer the small ball's centre, but only the big ball holds it.
            [0.2, 0.1, 0.0],
        ]
    )
    assert balls.contains(points).tolist() == [True, False, True, True, True, False, True]


def test_held_fraction_of_a_segment_is_its_length_inside():
    ball = Balls([[0.0, 0.0, 0.0]], [0.25])
    start = np.array([[-0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-1.0, 0.5, 0.0]])
    end = np.array([[0.5, 0.0, 0.0], [0.1, 0.1, 0.0], [0.5, 0.0, 0.0], [1.0, 0.5, 0.0]])
    # A diameter of a 1 m segment, fully inside, from the centre out, and a miss.
    expected = [0.5, 1.0, 0.5, 0.0]
    assert held_fractions(ball, start, end) == pytest.approx(expected, abs=RESOLUTION)
    box = Box([0.0, -1.0, -1.0], [1.0, 1.0, 1.0])
    slanted = held_fractions(box, np.array([[-0.3, 0.0, 0.0]]), np.array([[0.7, 0.2, 0.1]]))
    assert slanted == pytest.approx([0.7], abs=RESOLUTION)


@pytest.mark.parametrize(
    ("centres", "radii", "message"),
    [
        ([[0.0, 0.0, 0.0]], [0.0], r"as many radii > 0 m as centres"),
        ([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [0.1], r"got 2 centres and 1 radii"),
        (np.zeros((0, 3)), [], r"at least one"),
        ([[0.0, np.nan, 0.0]], [0.1], r"Balls centres must be finite numbers of shape \(Nx3\)"),
        ([0.0, 0.0, 0.0], [0.1], r"Balls centres must be finite numbers of shape \(Nx3\)"),
        ([[0.0, 0.0, 0.0]], [[0.1]], r"Balls radii must be finite numbers of shape \(N\)"),
    ],
)
def test_bad_balls_are_refused_with_a_message(centres, radii, message):
    with pytest.raises(SimulationError, match=message):
        Balls(centres, radii)


def test_a_surface_spot_holds_what_lies_within_its_radius():
    spot = SurfaceSpot([0.1, 0.0, 0.0], 0.02)
    points = np.array([[0.1, 0.0, 0.0], [0.119, 0.0, 0.0], [0.1, 0.0201, 0.0], [0.0, 0.0, 0.0]])
    assert spot.contains(points).tolist() == [True, True, False, False]
    low, high = spot.bounds()
    assert low.tolist() == pytest.approx([0.08, -0.02, -0.02])
    assert high.tolist() == pytest.approx([0.12, 0.02, 0.02])


@pytest.mark.parametrize(
    ("center", "radius", "message"),
    [
        ([0.0, 0.0], 0.01, r"SurfaceSpot center must be finite numbers of shape \(3\)"),
        ([0.0, np.inf, 0.0], 0.01, r"SurfaceSpot center must be finite"),
        ([0.0, 0.0, 0.0], -0.01, r"SurfaceSpot radius must be a finite value > 0 m, got -0.01"),
        ([0.0, 0.0, 0.0], float("nan"), r"SurfaceSpot radius must be a finite value > 0 m"),
        ([0.0, 0.0, 0.0], "1 cm", r"SurfaceSpot radius must be a number of m"),
    ],
)
def test_bad_surface_spots_are_refused_with_a_message(center, radius, message):
    with pytest.raises(SimulationError, match=message):
        SurfaceSpot(center, radius)


def test_held_material_of_a_ball_cut_by_a_plane_is_its_cap():
    """A cap of height h of a ball of radius r: volume pi h^2 (3 r - h) / 3, centroid at
    3 (2 r - h)^2 / (4 (3 r - h)) from the centre. The grid's spacing (r / 4 here) is the
    resolution (r / 16 here): a few per cent on these sizes."""
    r, h = 0.02, 0.012
    box = Box([r - h, -1.0, -1.0], [1.0, 1.0, 1.0])
    volumes, centroids = held_material(box, np.zeros((1, 3)), np.array([r]))
    assert volumes[0] == pytest.approx(np.pi * h**2 * (3 * r - h) / 3, rel=0.03)
    expected = 3 * (2 * r - h) ** 2 / (4 * (3 * r - h))
    assert centroids[0] == pytest.approx([expected, 0.0, 0.0], abs=0.02 * r)
    assert HELD_GRID_RADII * r < 0.2 * h  # the grid resolves the cap


def test_held_material_splits_overlapping_balls_at_their_radical_plane():
    """Two balls of radii 2 and 1 (cm) with centres 2 cm apart: the power distances are equal
    on the plane x = (d^2 + r1^2 - r2^2) / (2 d) = 1.75 cm. A region holding everything gives
    each ball its own side of it: each ball less its cap beyond the plane (heights 0.25 cm and
    0.75 cm)."""
    r1, r2, d = 0.02, 0.01, 0.02
    plane = (d**2 + r1**2 - r2**2) / (2 * d)
    everything = Box([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])
    centres = np.array([[0.0, 0.0, 0.0], [d, 0.0, 0.0]])
    volumes, _ = held_material(everything, centres, np.array([r1, r2]))

    def cap(radius: float, height: float) -> float:
        return np.pi * height**2 * (3 * radius - height) / 3

    big = 4 / 3 * np.pi * r1**3 - cap(r1, r1 - plane)
    small = 4 / 3 * np.pi * r2**3 - cap(r2, r2 - (d - plane))
    assert volumes == pytest.approx([big, small], rel=0.03)
    outside = Box([1.0, 1.0, 1.0], [2.0, 2.0, 2.0])
    volumes, centroids = held_material(outside, centres, np.array([r1, r2]))
    assert volumes.tolist() == [0.0, 0.0]
    assert np.array_equal(centroids, centres)


def test_distances_to_regions_are_zero_inside_and_euclidean_outside():
    points = np.array([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5], [2.0, 3.0, 0.5], [-0.3, -0.4, 0.5]])
    assert Balls([[0.0, 0.0, 0.0]], [1.0]).distance(points[[0, 3]]).tolist() == [0.0, 0.0]
    box = Box([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    assert box.distance(points) == pytest.approx([0.0, 1.0, np.sqrt(5.0), 0.5])
    balls = Balls([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]], [0.5, 0.25])
    expected = [np.sqrt(0.75) - 0.5, np.sqrt(0.5) - 0.25, np.sqrt(9.25) - 0.25, np.sqrt(0.5) - 0.5]
    assert balls.distance(points) == pytest.approx(expected)
    spot = SurfaceSpot([0.0, 0.0, 0.0], 0.5)
    assert spot.distance(points) == pytest.approx(
        [np.sqrt(0.75) - 0.5, np.sqrt(4.5) - 0.5, np.sqrt(13.25) - 0.5, np.sqrt(0.5) - 0.5]
    )
