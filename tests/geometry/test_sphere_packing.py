"""Selection, filling, merging and attraction rules, on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from metacut.geometry import sphere_packing as sp
from metacut.geometry.ball_kernels import PointGrid, union_gap
from metacut.geometry.sampling import jittered_grid
from metacut.geometry.surface_query import SurfaceQuery


@pytest.fixture(scope="module")
def box_query() -> SurfaceQuery:
    """A 0.2 × 0.1 × 0.1 m box, finely triangulated."""
    mesh = trimesh.creation.box((0.2, 0.1, 0.1)).subdivide().subdivide()
    return SurfaceQuery(np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64))


def test_gap_midpoint_reproduces_pan_eq2():
    # c1 = 0, r1 = 1; c2 = (5, 0, 0), r2 = 2: the sphere surfaces are at x = 1 and x = 3,
    # so the gap midpoint is x = 2. Eq. 2: w1 = (d + r2 - r1)/(2d) = 0.6, w2 = 0.4 -> 0.4 * 5 = 2.
    mid = sp.gap_midpoint(np.zeros(3), np.float64(1.0), np.array([5.0, 0, 0]), np.float64(2.0))
    np.testing.assert_allclose(mid, [2.0, 0.0, 0.0], atol=1e-15)


def test_fill_puts_one_sphere_in_the_gap_between_two(box_query):
    # Two spheres on the box's long axis, far apart: the filler goes to the gap midpoint,
    # with the inscribed radius there (the box half-height 0.05 m is the binding distance).
    centers = np.array([[-0.06, 0.0, 0.0], [0.06, 0.0, 0.0]])
    radii = np.array([0.03, 0.03])
    fill_c, fill_r = sp.fill_vacancies(centers, radii, box_query, min_radius=0.005, rounds=1)
    assert fill_c.shape == (1, 3)
    np.testing.assert_allclose(fill_c[0], [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(fill_r[0], 0.05, rtol=1e-9)


def test_fill_rejects_gaps_inside_an_existing_sphere_and_tiny_fillers(box_query):
    overlapping = np.array([[-0.01, 0.0, 0.0], [0.01, 0.0, 0.0]])
    fill_c, _ = sp.fill_vacancies(overlapping, np.array([0.03, 0.03]), box_query, min_radius=0.005)
    assert len(fill_c) == 0
    # a gap right at the wall: the midpoint's inscribed radius 0.002 m is below r_min = 0.005 m
    near_wall = np.array([[-0.05, 0.048, 0.0], [0.05, 0.048, 0.0]])
    fill_c, _ = sp.fill_vacancies(near_wall, np.array([0.002, 0.002]), box_query, min_radius=0.005)
    assert len(fill_c) == 0


def test_merge_reproduces_pan_eq3(box_query):
    # |c1 - c2| = 0.004 < 0.5 * min(0.02, 0.03): merged at the midpoint (0.002, 0, 0) with
    # r = min(max(r1, r2), D(c_mid)) = min(0.03, 0.05) = 0.03.
    centers = np.array([[0.0, 0.0, 0.0], [0.004, 0.0, 0.0]])
    c, r = sp.merge_close(centers, np.array([0.02, 0.03]), box_query)
    np.testing.assert_allclose(c, [[0.002, 0.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(r, [0.03])
    # near the wall D(c_mid) binds: c_mid = (0.07, 0.03, 0), D = 0.02 < max(r) = 0.03
    c, r = sp.merge_close(
        np.array([[0.068, 0.03, 0.0], [0.072, 0.03, 0.0]]), np.array([0.02, 0.03]), box_query
    )
    np.testing.assert_allclose(r, [0.02], rtol=1e-9)


def test_merge_leaves_pairs_below_the_overlap_threshold(box_query):
    centers = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]])
    _, r = sp.merge_close(centers, np.array([0.03, 0.03]), box_query)  # d = 0.67 r > 0.5 r
    assert len(r) == 2
    _, r = sp.merge_close(centers, np.array([0.03, 0.03]), box_query, overlap=1.0)  # Pan's rule
    assert len(r) == 1


def test_select_cover_is_greedy_maximum_coverage():
    # points 0..9; ball A covers 0-5, B covers 4-9, C covers 0-2, D covers 6-9.
    lists = [np.arange(0, 6), np.arange(4, 10), np.arange(0, 3), np.arange(6, 10)]
    offsets = np.cumsum([0] + [len(x) for x in lists]).astype(np.int64)
    indices = np.concatenate(lists).astype(np.int64)
    covered = np.zeros(10, dtype=bool)
    chosen = sp.select_cover(offsets, indices, covered, 3)
    # A (6 new) ties B (6 new): lower index first; then B adds 4; then everything is covered.
    assert list(chosen) == [0, 1]
    assert covered.all()


def test_trim_drops_the_redundant_sphere_first():
    rng = np.random.default_rng(0)
    points = jittered_grid(np.zeros(3), np.ones(3), 20000, rng)
    grid = PointGrid(points, 0.1)
    centers = np.array([[0.3, 0.5, 0.5], [0.7, 0.5, 0.5], [0.5, 0.5, 0.5]])
    radii = np.array([0.3, 0.3, 0.1])  # the third lies inside the union of the first two
    _, r = sp.trim_to_count(centers, radii, grid, 2)
    np.testing.assert_array_equal(r, [0.3, 0.3])


def test_attraction_moves_a_sphere_toward_uncovered_interior(box_query):
    rng = np.random.default_rng(3)
    points = jittered_grid(np.array([-0.1, -0.05, -0.05]), np.array([0.1, 0.05, 0.05]), 40000, rng)
    grid = PointGrid(points, 0.01)
    centers = np.array([[-0.05, 0.0, 0.0]])
    radii = np.array([0.03])
    before = np.mean(union_gap(points, centers, radii) == 0.0)
    moved_c, moved_r = sp.attract(centers, radii, box_query, grid, step=0.005, reach=0.05, rounds=4)
    after = np.mean(union_gap(points, moved_c, moved_r) == 0.0)
    # it grows toward the box's inscribed radius 0.05 m and gains coverage
    assert after > before
    assert moved_r[0] > radii[0]
    assert moved_r[0] <= box_query.distance(moved_c)[0] + 1e-12
