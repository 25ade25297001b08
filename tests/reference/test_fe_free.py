"""The clamp-free bending reference against conservation laws and the free-free beam."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from tests.reference.fe_free import (
    bending_acceleration,
    free_bending_fe,
    principal_frame,
    relieve,
)
from tests.reference.fe_sag import remove_rigid, tetrahedralize


def test_relieved_load_has_no_net_force_or_torque():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(200, 3)) * [0.1, 0.05, 0.02]
    masses = rng.uniform(0.5, 2.0, size=200)
    relieved = relieve(x, masses, bending_acceleration(x, *principal_frame(x), 9.81))
    centre = (masses[:, None] * x).sum(axis=0) / masses.sum()
    force = (masses[:, None] * relieved).sum(axis=0)
    torque = (masses[:, None] * np.cross(x - centre, relieved)).sum(axis=0)
    assert np.abs(force).max() < 1e-12 * masses.sum() * 9.81
    assert np.abs(torque).max() < 1e-12 * masses.sum() * 9.81


def test_rigid_motion_is_removed_whatever_else_moves():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(100, 3))
    rigid = np.array([1e-3, -2e-3, 5e-4]) + np.cross([2e-3, 1e-3, -3e-3], x)
    bend = 1e-3 * np.stack([np.zeros(100), x[:, 0] ** 2, np.zeros(100)], axis=1)
    assert np.abs(remove_rigid(x, rigid)).max() < 1e-15
    np.testing.assert_allclose(remove_rigid(x, rigid + bend), remove_rigid(x, bend), atol=1e-15)
    # What is left has no rigid part: removing again changes nothing.
    np.testing.assert_allclose(
        remove_rigid(x, remove_rigid(x, bend)), remove_rigid(x, bend), atol=1e-15
    )


def test_free_beam_bends_as_timoshenko_predicts():
    """A free 0.2 m beam (section 0.02 m along the bending direction, 0.012 m across) under
    the relieved load ``q = rho A a ((s / L)^2 - 1/3)``: ``M = q0 (s^2 - L^2)^2 / (12 L^2)``,
    so the ends move ``q0 (11 L^4 / (360 E I) + L^2 / (12 kappa G A))`` from the middle."""
    length, height, width = 0.2, 0.02, 0.012
    box = trimesh.creation.box(extents=(length, height, width))
    points, tets, _ = tetrahedralize(
        np.asarray(box.vertices), np.asarray(box.faces), target_edge=width / 3, keep_surface=False
    )
    E, nu, rho, a = 1e6, 0.3, 1000.0, 9.81
    frame = principal_frame(points)
    _, axes, half = frame
    assert abs(axes[0, 0]) == pytest.approx(1.0, abs=1e-4)
    assert abs(axes[1, 1]) == pytest.approx(1.0, abs=1e-4)
    u = free_bending_fe(
        points, tets, youngs_modulus=E, poisson_ratio=nu, density=rho, magnitude=a, frame=frame
    )
    w = u[:, 1] * np.sign(axes[1, 1])
    ends = np.abs(points[:, 0]) >= length / 2 - 1e-9
    middle = np.abs(points[:, 0]) < 0.011
    q0 = rho * height * width * a
    inertia = width * height**3 / 12.0
    shear = E / (2.0 * (1.0 + nu)) * (5.0 / 6.0) * height * width
    expected = q0 * (11.0 * half**4 / (360.0 * E * inertia) + half**2 / (12.0 * shear))
    assert w[ends].mean() - w[middle].mean() == pytest.approx(expected, rel=0.05)
