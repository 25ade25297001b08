"""Diagonal choice per linked pair: twist-free gradients, and the kernel against eigvalsh."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from metacut import Organ, SurfaceMesh, build_organ
from metacut.geometry.pair_diagonals import (
    DIAGONAL_SUBSETS,
    SUBSET_MARGIN,
    pair_diagonals,
    pair_gradients,
)
from metacut.model.body import POINTS_PER_SPHERE, build_body
from metacut.model.material import Material


@pytest.fixture(scope="module")
def pairs() -> tuple[np.ndarray, ...]:
    """(positions, ci, cj, ei, ej) of the linked pairs of an 80-sphere capsule's body."""
    mesh = trimesh.creation.capsule(height=0.08, radius=0.02, count=[24, 24])
    surface = SurfaceMesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        name="capsule",
    )
    organ: Organ = build_organ(surface, spheres=80, seed=2)
    model = build_body(organ, Material())
    points = model.sphere_points
    links = organ.link_pairs
    assert points.shape[1] == POINTS_PER_SPHERE
    return (
        model.point_rest_positions,
        points[links[:, 0], 0],
        points[links[:, 1], 0],
        points[links[:, 0], 1:],
        points[links[:, 1], 1:],
    )


def six_motion_gradients(positions, ci, cj, ei, ej):
    """Gradients over (t, w), w about c_j scaled by the pair's mean extent: (P, 4, 6), (P, 8, 6)."""
    start = np.concatenate([np.repeat(ci[:, None], 4, axis=1), ei], axis=1)
    end = np.concatenate([ej, np.repeat(cj[:, None], 4, axis=1)], axis=1)
    centre_j = positions[cj]
    scale = 0.5 * (
        np.linalg.norm(positions[ei[:, 0]] - positions[ci], axis=1)
        + np.linalg.norm(positions[ej[:, 0]] - centre_j, axis=1)
    )

    def gradients(a, b):
        span = positions[b] - positions[a]
        length = np.maximum(np.linalg.norm(span, axis=-1), 1e-12)
        direction = span / length[..., None]
        arm = (positions[b] - centre_j[:, None, :]) / scale[:, None, None]
        return np.concatenate([direction, np.cross(arm, direction)], axis=-1) / length[..., None]

    return gradients(ei, ej), gradients(start, end)


def test_no_link_resists_the_twist_and_the_other_five_motions_keep_their_gradients(pairs):
    positions, ci, cj = pairs[:3]
    base6, candidates6 = six_motion_gradients(*pairs)
    axis = positions[cj] - positions[ci]
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    for g6 in (base6, candidates6):
        twist = np.einsum("pki,pi->pk", g6[..., 3:], axis)
        assert np.abs(twist).max() < 1e-12 * np.abs(g6).max()
    # so every choice of diagonals is singular over all six motions
    stiffness = np.einsum("pli,plj->pij", candidates6, candidates6)
    stiffness += np.einsum("pli,plj->pij", base6, base6)
    eigenvalues = np.linalg.eigvalsh(stiffness)
    assert np.all(np.abs(eigenvalues[:, 0]) < 1e-12 * eigenvalues[:, -1])
    # the five-motion gradients are the six-motion ones in an orthonormal basis of the rest
    base5, candidates5 = pair_gradients(*pairs)
    for g5, g6 in ((base5, base6), (candidates5, candidates6)):
        np.testing.assert_allclose(g5[..., :3], g6[..., :3], rtol=0, atol=1e-12 * np.abs(g6).max())
        np.testing.assert_allclose(
            np.linalg.norm(g5, axis=-1), np.linalg.norm(g6, axis=-1), rtol=1e-12
        )
        gram5 = np.einsum("pai,pbi->pab", g5, g5)
        gram6 = np.einsum("pai,pbi->pab", g6, g6)
        np.testing.assert_allclose(gram5, gram6, rtol=0, atol=1e-12 * np.abs(gram6).max())


def test_the_kernel_picks_what_exact_eigenvalues_pick(pairs):
    base, candidates = pair_gradients(*pairs)
    k_base = np.einsum("pli,plj->pij", base, base)
    weakest = np.stack(
        [
            np.linalg.eigvalsh(
                k_base + np.einsum("pli,plj->pij", candidates[:, s], candidates[:, s])
            )[:, 0]
            for s in DIAGONAL_SUBSETS
        ],
        axis=1,
    )
    scale = np.trace(k_base, axis1=1, axis2=2) + (candidates**2).sum(axis=(1, 2))
    tied = weakest >= weakest.max(axis=1)[:, None] - SUBSET_MARGIN * scale[:, None]
    expected = np.argmax(tied, axis=1)  # the earliest choice within the margin of the best
    got = pair_diagonals(*pairs)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, expected)
    assert np.all(weakest[np.arange(len(got)), got] > 0.0)


def test_a_symmetric_tie_keeps_the_earliest_choice():
    # two spheres of one radius along x: the problem is symmetric under swapping i and j
    from metacut.model.body import EXTENT_DISTANCE, TETRAHEDRON

    centres = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0]])
    extent = centres[:, None, :] + EXTENT_DISTANCE * TETRAHEDRON[None]
    positions = np.concatenate([centres, extent.reshape(-1, 3)])
    ci, cj = np.array([0]), np.array([1])
    ei, ej = np.array([[2, 3, 4, 5]]), np.array([[6, 7, 8, 9]])
    first = pair_diagonals(positions, ci, cj, ei, ej)
    base, candidates = pair_gradients(positions, ci, cj, ei, ej)
    k_base = base[0].T @ base[0]
    weakest = np.array(
        [
            np.linalg.eigvalsh(k_base + candidates[0, s].T @ candidates[0, s])[0]
            for s in DIAGONAL_SUBSETS
        ]
    )
    scale = np.trace(k_base) + (candidates**2).sum()
    assert first[0] == np.flatnonzero(weakest >= weakest.max() - SUBSET_MARGIN * scale)[0]
