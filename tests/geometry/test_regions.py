"""Pin regions: which points and how much of each segment a box or a union of balls holds."""

from __future__ import annotations

import numpy as np
import pytest

from metacut.errors import SimulationError
from metacut.geometry.regions import SEGMENT_SAMPLES, Balls, Box, held_fractions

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
