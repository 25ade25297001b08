"""Node groups back to spheres: inside, radii = boundary distance, full cover, exact mass."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from metacut.errors import BuildError
from metacut.geometry import resphere
from metacut.geometry.resphere import (
    boundary_samples_from_nodes,
    boundary_samples_from_triangles,
    links_between,
    nodes_to_spheres,
)
from tests.conftest import make_box

SPACING = 2.5e-3  # m
BOX_CELLS = (16, 16, 4)  # 4 cm x 4 cm x 1 cm
MAX_RADIUS = 5e-3  # m, the slab's half-thickness


def lattice_box(cells: tuple[int, int, int], spacing: float) -> np.ndarray:
    """(N, 3) cell centres of a box of lattice cells with its corner at the origin, m."""
    ijk = np.stack(np.meshgrid(*(np.arange(n) for n in cells), indexing="ij"), -1)
    return (ijk.reshape(-1, 3) + 0.5) * spacing


def box_triangles(size: np.ndarray) -> np.ndarray:
    """(12, 3, 3) triangles of the box [0, size], m."""
    vertices, faces = make_box()
    return (vertices * size)[faces]


def power_owner_reference(nodes, centers, radii):
    """Slow reference: least |X - c|^2 - r^2 among the balls strictly containing X (first on
    ties), -1 if none."""
    d2 = ((nodes[:, None, :] - centers[None, :, :]) ** 2).sum(axis=2)
    power = np.where(d2 < radii[None, :] ** 2, d2 - radii[None, :] ** 2, np.inf)
    owner = np.argmin(power, axis=1)
    return np.where(np.isfinite(power[np.arange(len(nodes)), owner]), owner, -1)


def check_radii(centers, radii, boundary_points, min_radius, max_radius):
    """r = clip(D(c), min_radius, max_radius), D = distance to the nearest sample (cKDTree)."""
    distance = cKDTree(boundary_points).query(centers)[0]
    free = (radii > min_radius) & (radii < max_radius)
    np.testing.assert_allclose(radii[free], distance[free], rtol=0, atol=1e-12)
    assert np.all(distance[radii >= max_radius] >= max_radius - 1e-12)
    assert np.all(distance[radii <= min_radius] <= min_radius + 1e-12)
    return free


@pytest.fixture(scope="module")
def box():
    size = np.array(BOX_CELLS) * SPACING
    nodes = lattice_box(BOX_CELLS, SPACING)
    points, normals = boundary_samples_from_triangles(box_triangles(size), nodes, SPACING)
    masses = np.random.default_rng(0).uniform(0.5, 1.5, len(nodes)) * 1000.0 * SPACING**3
    result = nodes_to_spheres(nodes, masses, SPACING, points, normals, max_radius=MAX_RADIUS)
    return size, nodes, masses, points, normals, result


def test_box_spheres_lie_inside_and_radii_are_distances_to_the_boundary(box):
    size, _, _, points, _, result = box
    assert np.all((result.sphere_centers > 0.0) & (result.sphere_centers < size))
    free = check_radii(result.sphere_centers, result.sphere_radii, points, SPACING / 2, MAX_RADIUS)
    assert free.sum() > len(free) / 4  # the check is not vacuous: many radii are neither capped
    # nor floored. A radius is the distance to the nearest *sample*, so a ball may reach past
    # the face between samples, by sqrt(r^2 + g^2) - r with g <= (s / 2) / sqrt(2) the lateral
    # gap to the nearest sample: <= 0.28 mm = 0.11 s for r >= s / 2
    lower = (result.sphere_centers - result.sphere_radii[:, None]).min()
    upper = (result.sphere_centers + result.sphere_radii[:, None] - size).max()
    assert max(-lower, upper) <= 0.12 * SPACING


def test_box_every_node_is_inside_its_power_cell_sphere(box):
    _, nodes, _, _, _, result = box
    c, r, _, owner = result
    assert owner.dtype == np.int64 and owner.shape == (len(nodes),)
    assert np.all(np.linalg.norm(nodes - c[owner], axis=1) < r[owner])
    np.testing.assert_array_equal(owner, power_owner_reference(nodes, c, r))
    assert np.all(np.bincount(owner, minlength=len(r)) > 0)  # no sphere without a node


def test_box_mass_is_conserved_exactly(box):
    _, _, masses, _, _, result = box
    total = math.fsum(masses)
    assert abs(math.fsum(result.sphere_masses) - total) <= 1e-12 * total
    assert abs(float(np.sum(result.sphere_masses)) - total) <= 1e-12 * total
    for s in (0, len(result.sphere_masses) // 2, len(result.sphere_masses) - 1):
        own = math.fsum(masses[result.node_sphere == s])
        assert abs(result.sphere_masses[s] - own) <= 1e-12 * own


def test_box_sphere_count_and_volume_coverage(box):
    size, nodes, _, _, _, result = box
    # 1024 nodes -> about 200 spheres (5 nodes per sphere); bounds leave room for tuning
    assert len(nodes) / 10 <= len(result.sphere_radii) <= len(nodes) / 2
    # the union of the balls covers >= 80 % of the box (grid of 64 000 points, +-0.4 %)
    axes = [
        (np.arange(n) + 0.5) * (length / n) for n, length in zip((40, 40, 16), size, strict=True)
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    inside = np.zeros(len(grid), dtype=bool)
    for center, radius in zip(result.sphere_centers, result.sphere_radii, strict=True):
        inside |= ((grid - center) ** 2).sum(axis=1) < radius**2
    assert inside.mean() >= 0.8


def power_owner_within(nodes, centers, radii, margin):
    """Slow reference: least |X - c|^2 - r^2 among the balls grown by ``margin`` that
    strictly contain X (first on ties), -1 if none."""
    d2 = ((nodes[:, None, :] - centers[None, :, :]) ** 2).sum(axis=2)
    within = d2 < (radii[None, :] + margin) ** 2
    power = np.where(within, d2 - radii[None, :] ** 2, np.inf)
    owner = np.argmin(power, axis=1)
    return np.where(np.isfinite(power[np.arange(len(nodes)), owner]), owner, -1)


def test_a_cover_margin_gives_fewer_spheres_each_node_within_it_of_its_own(box):
    """With the stroke finish's settings (centres one radius apart, margin s / 2) the slab's
    1 024 nodes take 76 spheres instead of 173."""
    _, nodes, masses, points, normals, _ = box
    margin = 0.5 * SPACING
    settings = dict(max_radius=MAX_RADIUS, center_spacing=1.0)
    plain = nodes_to_spheres(nodes, masses, SPACING, points, normals, **settings)
    result = nodes_to_spheres(
        nodes, masses, SPACING, points, normals, cover_margin=margin, **settings
    )
    c, r, m, owner = result
    assert len(r) < 0.6 * len(plain.sphere_radii)
    assert np.all(np.linalg.norm(nodes - c[owner], axis=1) < r[owner] + margin + 1e-12)
    assert np.any(np.linalg.norm(nodes - c[owner], axis=1) >= r[owner])  # the margin is used
    np.testing.assert_array_equal(owner, power_owner_within(nodes, c, r, margin))
    assert abs(math.fsum(m) - math.fsum(masses)) <= 1e-12 * math.fsum(masses)
    with pytest.raises(BuildError, match="cover_margin"):
        nodes_to_spheres(
            nodes, masses, SPACING, points, normals, max_radius=MAX_RADIUS, cover_margin=-1.0
        )


def test_half_ball_finds_its_largest_inscribed_ball():
    # half ball |x| < R, z > 0: the largest inscribed ball has radius R / 2 at (0, 0, R / 2)
    R = 15e-3
    cells = lattice_box((12, 12, 6), SPACING) - np.array([6, 6, 0]) * SPACING
    nodes = cells[np.linalg.norm(cells, axis=1) < R]
    count = int(4.0 * np.pi * R**2 / (SPACING / 2) ** 2)
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    phi = np.pi * (1.0 + 5**0.5) * k
    dome = np.column_stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z])
    dome = dome[dome[:, 2] > 0.0]
    axis = np.arange(-R, R + 1e-9, SPACING / 2)
    disc = np.stack(np.meshgrid(axis, axis, [0.0], indexing="ij"), -1).reshape(-1, 3)
    disc = disc[np.linalg.norm(disc, axis=1) < R]
    points = np.vstack([R * dome, disc])
    normals = np.vstack([-dome, np.tile([0.0, 0.0, 1.0], (len(disc), 1))])
    masses = np.full(len(nodes), 1e-3)
    c, r, m, owner = nodes_to_spheres(nodes, masses, SPACING, points, normals, max_radius=10e-3)
    assert np.all((np.linalg.norm(c, axis=1) < R) & (c[:, 2] > 0.0))
    check_radii(c, r, points, SPACING / 2, 10e-3)
    assert r.max() == pytest.approx(R / 2, rel=0.03)  # samples s / 2 apart
    np.testing.assert_allclose(c[np.argmax(r)], [0.0, 0.0, R / 2], atol=0.5 * SPACING)
    assert np.all(np.linalg.norm(nodes - c[owner], axis=1) < r[owner])
    assert abs(math.fsum(m) - math.fsum(masses)) <= 1e-12 * math.fsum(masses)


def test_a_single_node_becomes_one_sphere_in_its_cell():
    node = np.array([[0.5, 0.5, 0.5]]) * SPACING
    points, normals = boundary_samples_from_triangles(
        box_triangles(np.full(3, SPACING)), node, SPACING
    )
    c, r, m, owner = nodes_to_spheres(node, [2e-5], SPACING, points, normals, max_radius=MAX_RADIUS)
    assert c.shape == (1, 3) and owner.tolist() == [0]
    assert m.tolist() == [2e-5]
    assert np.linalg.norm(c[0] - node[0]) < r[0]
    assert r[0] == pytest.approx(SPACING / 2, rel=1e-9)  # the cell's inscribed ball


def test_bad_input_is_refused_with_the_parameter_named():
    node = np.zeros((1, 3))
    point, normal = np.array([[0.0, 0.0, -1e-3]]), np.array([[0.0, 0.0, 1.0]])
    args = dict(spacing=SPACING, boundary_points=point, boundary_normals=normal)
    with pytest.raises(BuildError, match=r"node_rest: expected at least one node, got an empty"):
        nodes_to_spheres(np.zeros((0, 3)), np.zeros(0), **args, max_radius=MAX_RADIUS)
    with pytest.raises(BuildError, match=r"boundary_points: expected at least one boundary"):
        nodes_to_spheres(
            node, [1.0], SPACING, np.zeros((0, 3)), np.zeros((0, 3)), max_radius=MAX_RADIUS
        )
    with pytest.raises(BuildError, match=r"boundary_normals: expected unit vectors, got one of"):
        nodes_to_spheres(node, [1.0], SPACING, point, 2.0 * normal, max_radius=MAX_RADIUS)
    with pytest.raises(BuildError, match=r"node_masses: expected shape \(1,\) like node_rest"):
        nodes_to_spheres(node, [1.0, 2.0], **args, max_radius=MAX_RADIUS)
    with pytest.raises(BuildError, match=r"min_radius: expected <= max_radius = 0.001 m"):
        nodes_to_spheres(node, [1.0], **args, max_radius=1e-3, min_radius=2e-3)
    with pytest.raises(BuildError, match=r"max_radius: expected a finite length > 0 m, got nan"):
        nodes_to_spheres(node, [1.0], **args, max_radius=float("nan"))


def test_same_input_gives_the_same_output(box):
    _, nodes, masses, points, normals, first = box
    again = nodes_to_spheres(nodes, masses, SPACING, points, normals, max_radius=MAX_RADIUS)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)


def test_samples_far_from_the_group_change_nothing(box):
    # a sample farther than 2 max_radius + s from every node touches no kept ball: adding the
    # far side of a large organ (here a sheet 3 cm above the slab) must give the same spheres
    _, nodes, masses, points, normals, first = box
    far = points[points[:, 2] == 0.0] + [0.0, 0.0, 0.04]
    more_points = np.vstack([far[: len(far) // 2], points, far[len(far) // 2 :]])
    more_normals = np.vstack([np.tile([0.0, 0.0, -1.0], (len(far), 1))[: len(far) // 2], normals])
    more_normals = np.vstack(
        [more_normals, np.tile([0.0, 0.0, -1.0], (len(far) - len(far) // 2, 1))]
    )
    again = nodes_to_spheres(
        nodes, masses, SPACING, more_points, more_normals, max_radius=MAX_RADIUS
    )
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(BuildError, match=r"boundary_points: expected samples within 2 max_radius"):
        nodes_to_spheres(nodes, masses, SPACING, far, more_normals[: len(far)], max_radius=2e-3)


def test_shrinking_balls_match_the_closed_form_maximal_tangent_ball(box):
    # Reference: the largest empty ball tangent at b with inward normal m has radius
    # min over samples q with m.(q - b) > 0 of |q - b|^2 / (2 m.(q - b)) (capped at the start
    # radius); the shrinking iteration must end on exactly that ball.
    _, _, _, points, normals, _ = box
    grid = resphere._point_grid(points, 2.0 * SPACING)
    sources = np.arange(0, len(points), 7, dtype=np.int64)
    centers, radii = np.empty((len(sources), 3)), np.empty(len(sources))
    skip = (resphere.COINCIDENT_FRACTION * SPACING) ** 2
    sorted_normals = normals[grid.order]
    resphere._shrink_all(grid, sorted_normals, sources, MAX_RADIUS, 0.0, skip, centers, radii)
    b, m = grid.points[sources], sorted_normals[sources]
    e = grid.points[None, :, :] - b[:, None, :]
    along = np.einsum("sqd,sd->sq", e, m)
    e2 = (e**2).sum(axis=2)
    f = np.where((along > 0.0) & (e2 > skip), e2 / np.maximum(2.0 * along, 1e-300), np.inf)
    expected = np.minimum(f.min(axis=1), MAX_RADIUS)
    np.testing.assert_allclose(radii, expected, rtol=1e-9)
    np.testing.assert_allclose(centers, b + expected[:, None] * m, rtol=0, atol=1e-12)
    assert np.ptp(expected) > SPACING  # balls of many sizes (edges, faces, the mid-plane)


def test_links_between_never_returns_a_blocked_pair(box):
    _, _, _, _, _, result = box
    cut_x = 0.02  # a cut along the plane x = 2 cm

    def crosses(starts, ends):
        return (starts[:, 0] - cut_x) * (ends[:, 0] - cut_x) < 0.0

    # old spheres first (beside the box, two of them overlapping each other), then the new ones
    old_c = np.array([[-1e-3, 0.02, 5e-3], [0.041, 0.02, 5e-3], [0.0195, -1e-3, 5e-3]])
    old_c = np.vstack([old_c, old_c[2] + [2e-3, 0.0, 0.0]])
    c = np.vstack([old_c, result.sphere_centers])
    r = np.concatenate([np.full(len(old_c), 4e-3), result.sphere_radii])
    new = np.arange(len(old_c), len(r))
    free = links_between(c, r, new, None)
    pairs = links_between(c, r, new, crosses)
    # brute force: every overlapping pair with a new end (old-old pairs are not candidates)
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    overlap = np.triu(d < r[:, None] + r[None], k=1)
    overlap[: len(old_c), : len(old_c)] = False
    np.testing.assert_array_equal(free, np.column_stack(np.nonzero(overlap)))
    # without the test some links cross the plane (new-new and new-old), so there is something
    # to remove; with it none does, and nothing else is removed
    across = crosses(c[free[:, 0]], c[free[:, 1]])
    assert across[free[:, 0] >= len(old_c)].any() and across[free[:, 0] < len(old_c)].any()
    assert not crosses(c[pairs[:, 0]], c[pairs[:, 1]]).any()
    np.testing.assert_array_equal(pairs, free[~across])
    with pytest.raises(BuildError, match=r"blocked: expected a \(\d+,\) bool array, got float64"):
        links_between(c, r, new, lambda s, e: np.zeros(len(s)))
    with pytest.raises(BuildError, match=r"new_spheres: expected indices in \[0, \d+\)"):
        links_between(c, r, new + 1, None)


def test_boundary_nodes_are_the_outer_layer_with_face_normals():
    nodes = lattice_box(BOX_CELLS, SPACING)
    points, normals, index = boundary_samples_from_nodes(nodes, SPACING)
    ijk = np.round(nodes / SPACING - 0.5).astype(int)
    outer = np.any((ijk == 0) | (ijk == np.array(BOX_CELLS) - 1), axis=1)
    np.testing.assert_array_equal(index, np.flatnonzero(outer))
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=1e-12)
    # a node on the bottom face only (not on an edge): normal +z, sample on the face z = 0
    face = np.flatnonzero(
        (ijk[index, 2] == 0) & np.all((ijk[index, :2] > 1) & (ijk[index, :2] < 14), 1)
    )
    np.testing.assert_allclose(normals[face], np.tile([0.0, 0.0, 1.0], (len(face), 1)), atol=1e-12)
    np.testing.assert_allclose(points[face, 2], 0.0, atol=1e-15)
    # the continuum threshold 0.5 would miss the flat faces of a lattice (ratio 0.33 there)
    assert len(boundary_samples_from_nodes(nodes, SPACING, threshold=0.5)[2]) < outer.sum() / 2


def test_triangle_samples_cover_the_box_faces_with_inward_normals():
    size = np.array(BOX_CELLS) * SPACING
    nodes = lattice_box(BOX_CELLS, SPACING)
    far = np.array([[[1.0, 1.0, 1.0], [1.1, 1.0, 1.0], [1.0, 1.1, 1.0]]])  # 1 m away: dropped
    points, normals = boundary_samples_from_triangles(
        np.vstack([box_triangles(size), far]), nodes, SPACING
    )
    on_face = np.isclose(points, 0.0, atol=1e-15) | np.isclose(points, size, atol=1e-15)
    assert np.all(on_face.any(axis=1))  # every sample on the box surface
    assert len(np.unique(np.round(points / 1e-9), axis=0)) == len(points)  # no duplicates
    # inward: a sample's normal points to the box's centre side
    assert np.all(np.einsum("kd,kd->k", normals, size / 2 - points) > 0.0)
    # the faces are covered: random surface points are within 0.5 * (s / 2) * sqrt(2) of a sample
    rng = np.random.default_rng(1)
    probe = rng.uniform(0.0, 1.0, (2000, 3)) * size
    axis = rng.integers(0, 3, 2000)
    probe[np.arange(2000), axis] = np.where(rng.random(2000) < 0.5, 0.0, size[axis])
    gap = cKDTree(points).query(probe)[0]
    assert gap.max() <= 0.5 * (SPACING / 2) * np.sqrt(2) + 1e-12
