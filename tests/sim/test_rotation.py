"""The polar rotation each sphere's frame comes from (``constraints.extract_rotation``),
checked against the SVD polar decomposition."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from metacut.sim.xpbd.constraints import extract_rotation


def polar_rotation(a: np.ndarray) -> np.ndarray:
    """The rotation of the polar decomposition ``a = R S`` (S symmetric), by SVD."""
    u, _, vt = np.linalg.svd(a)
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


def wxyz(rotation: Rotation) -> np.ndarray:
    x, y, z, w = rotation.as_quat()
    return np.array([w, x, y, z])


def stretched(rng: np.random.Generator, strain: float) -> tuple[np.ndarray, np.ndarray]:
    """A random rotation Q and ``Q S`` with S symmetric positive definite of the given strain."""
    q = Rotation.random(random_state=rng).as_matrix()
    s = np.eye(3) + strain * rng.standard_normal((3, 3))
    values, vectors = np.linalg.eigh(0.5 * (s + s.T))
    s = vectors @ np.diag(np.abs(values) + 0.05) @ vectors.T
    return q, q @ s


def test_a_warm_started_rotation_converges_in_four_iterations():
    """Newton steps: from 0.1 rad off, four iterations reach the SVD answer to 1e-12 at strains
    up to 100 % (the paper's step alone needed about 25)."""
    rng = np.random.default_rng(3)
    for strain in (0.01, 0.1, 0.3, 1.0):
        for _ in range(200):
            q, a = stretched(rng, strain)
            off = Rotation.from_rotvec(0.1 * rng.standard_normal(3) / np.sqrt(3.0))
            quaternion = wxyz(off * Rotation.from_matrix(q))
            r = np.empty((3, 3))
            extract_rotation(a, quaternion, r, 4)
            np.testing.assert_allclose(r, polar_rotation(a), rtol=0.0, atol=1e-12)
            assert abs(np.linalg.norm(quaternion) - 1.0) < 1e-14


def test_a_cold_start_far_from_the_answer_still_converges():
    rng = np.random.default_rng(4)
    for _ in range(200):
        _, a = stretched(rng, 0.3)
        quaternion = np.array([1.0, 0.0, 0.0, 0.0])
        r = np.empty((3, 3))
        extract_rotation(a, quaternion, r, 40)
        np.testing.assert_allclose(r, polar_rotation(a), rtol=0.0, atol=1e-10)


def test_a_rotation_is_its_own_rotation_part():
    rng = np.random.default_rng(5)
    q = Rotation.random(random_state=rng)
    quaternion = wxyz(Rotation.from_rotvec([0.02, -0.01, 0.03]) * q)
    r = np.empty((3, 3))
    extract_rotation(q.as_matrix(), quaternion, r, 3)
    np.testing.assert_allclose(r, q.as_matrix(), rtol=0.0, atol=1e-14)


def test_inverted_and_singular_matrices_give_a_proper_rotation():
    """No breakdown where the polar decomposition has none or is not unique."""
    rng = np.random.default_rng(6)
    cases = [np.diag([1.0, 1.0, -1.0]), np.diag([1.0, 0.0, 0.0]), np.zeros((3, 3))]
    cases += [-np.eye(3), rng.standard_normal((3, 3)) @ np.diag([1.0, 1.0, 0.0])]
    for a in cases:
        quaternion = wxyz(Rotation.random(random_state=rng))
        r = np.empty((3, 3))
        extract_rotation(a, quaternion, r, 20)
        assert np.isfinite(r).all()
        np.testing.assert_allclose(r @ r.T, np.eye(3), rtol=0.0, atol=1e-12)
        assert abs(np.linalg.det(r) - 1.0) < 1e-12
