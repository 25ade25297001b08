"""The inverse inertia that the Laplacian constraints take their spin correction from
(``constraints.inverse_inertia``): exact for a solid group, bounded for a collinear one."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from metacut.sim.xpbd.constraints import inverse_inertia


def _tensor(points: np.ndarray, masses: np.ndarray) -> np.ndarray:
    r = points - np.average(points, axis=0, weights=masses)
    squared = np.einsum("pk,pk->p", r, r)
    return np.einsum("p,ij->ij", masses * squared, np.eye(3)) - np.einsum(
        "p,pi,pj->ij", masses, r, r
    )


def _inverse(tensor: np.ndarray) -> np.ndarray:
    a00, a01, a02, a11, a12, a22 = inverse_inertia(
        tensor[0, 0], tensor[0, 1], tensor[0, 2], tensor[1, 1], tensor[1, 2], tensor[2, 2]
    )
    return np.array([[a00, a01, a02], [a01, a11, a12], [a02, a12, a22]])


def test_the_inverse_of_a_solid_groups_inertia_is_exact() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        tensor = _tensor(0.01 * rng.standard_normal((5, 3)), rng.uniform(1e-4, 1e-3, 5))
        np.testing.assert_allclose(_inverse(tensor) @ tensor, np.eye(3), atol=1e-7)


def test_a_collinear_groups_inverse_is_bounded_and_spins_it_about_its_normals() -> None:
    """A sphere with one neighbour: its Laplacian group's inertia is singular but for rounding.
    Unregularised, the inverse reached 1e19 / tr(I) (the spin that blew up stroke 201 of
    ``bench/cut_soak.py --seed 2``); now it stays below 1e10 / tr(I), and a torque normal to the
    line still gives the spin ``tau / (m r^2)`` (to 1e-5)."""
    rng = np.random.default_rng(4)
    worst = 0.0
    for _ in range(200):
        axis = Rotation.random(random_state=rng).apply([1.0, 0.0, 0.0])
        origin = rng.uniform(-0.1, 0.1, 3)
        spacing = rng.uniform(1e-3, 1e-2)
        points = origin + np.outer([0.0, spacing], axis)
        masses = rng.uniform(1e-5, 1e-3, 2)
        tensor = _tensor(points, masses)
        trace = np.trace(tensor)
        worst = max(worst, np.abs(_inverse(tensor)).max() * trace)
        normal = np.cross(axis, rng.standard_normal(3))
        spin = _inverse(tensor) @ normal
        reduced = masses.prod() / masses.sum() * spacing**2
        np.testing.assert_allclose(
            spin, normal / reduced, rtol=1e-5, atol=1e-5 * np.linalg.norm(normal / reduced)
        )
    assert worst < 1e10
