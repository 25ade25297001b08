"""The built-in default organ: a closed genus-0 liver of adult size and shape, a per-corner UV
atlas without folds, a reddish tileable tissue texture, all deterministic from the seed."""

from __future__ import annotations

import igl
import numpy as np
import pytest
import trimesh

from metacut.errors import BuildError
from metacut.geometry.procedural_organ import procedural_liver
from metacut.geometry.procedural_texture import procedural_tissue_texture


@pytest.fixture(scope="module")
def liver():
    return procedural_liver(0)


def _signed_uv_areas(corner_uvs: np.ndarray) -> np.ndarray:
    a, b, c = corner_uvs[:, 0], corner_uvs[:, 1], corner_uvs[:, 2]
    return 0.5 * (
        (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    )


def _first_hits(vertices, faces, origins, directions) -> np.ndarray:
    """(N,) distance to the first triangle along each ray, inf where it hits none."""
    tree = igl.AABB()
    tree.init(vertices, faces)
    hit, distance, _ = tree.intersect_ray_first(vertices, faces, origins, directions)
    return np.where(hit >= 0, distance, np.inf)


def _column_thickness(vertices, faces, step=0.002):
    """Thickness along y of vertical columns on an x-z grid: (x (N,), thickness (N,)), m."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    x, z = (a.ravel() for a in np.meshgrid(*(np.arange(lo[k], hi[k], step) for k in (0, 2))))
    height = hi[1] - lo[1] + 0.02
    down = _first_hits(
        vertices,
        faces,
        np.stack([x, np.full_like(x, hi[1] + 0.01), z], 1),
        np.tile([0, -1.0, 0], (len(x), 1)),
    )
    up = _first_hits(
        vertices,
        faces,
        np.stack([x, np.full_like(x, lo[1] - 0.01), z], 1),
        np.tile([0, 1.0, 0], (len(x), 1)),
    )
    return x, np.where(np.isfinite(down) & np.isfinite(up), height - down - up, 0.0)


def test_closed_genus_zero_single_shell_outward(liver):
    vertices, faces, _, _ = liver
    assert vertices.dtype == np.float64 and vertices.shape[1] == 3
    assert faces.dtype == np.int64 and faces.shape[1] == 3
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    assert np.all(uses == 2)  # every edge in exactly two faces
    assert len(vertices) - len(uses) + len(faces) == 2  # Euler characteristic of a sphere
    assert np.array_equal(np.unique(faces), np.arange(len(vertices)))  # no stray vertices
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert len(mesh.split(only_watertight=False)) == 1
    assert mesh.volume > 0.0  # counter-clockwise seen from outside


def test_no_degenerate_or_sliver_faces(liver):
    vertices, faces, _, _ = liver
    assert np.all(faces[:, 0] != faces[:, 1]) and np.all(faces[:, 1] != faces[:, 2])
    assert np.all(faces[:, 2] != faces[:, 0])
    corners = vertices[faces]
    area = 0.5 * np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    squared_edges = (np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2) ** 2).sum(axis=1)
    quality = 4.0 * np.sqrt(3.0) * area / squared_edges  # 1 equilateral, 0 degenerate
    assert quality.min() > 0.2


def test_adult_liver_size_lying_with_y_up(liver):
    vertices, faces, _, _ = liver
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    assert 0.15 <= extent.max() <= 0.20  # m across
    assert np.argmax(extent) == 0  # lobes side by side along x
    assert np.argmin(extent) == 1  # thickness along y, up
    volume = trimesh.Trimesh(vertices, faces, process=False).volume
    assert 1.0e-3 <= volume <= 1.8e-3  # m^3: 1.0 to 1.8 litres


def test_face_count_follows_the_target(liver):
    faces = liver[1]
    assert 10_000 <= len(faces) <= 20_000
    assert abs(len(faces) - 16_000) <= 160
    _, small_faces, _, _ = procedural_liver(0, target_faces=6000, texture_size=64)
    assert abs(len(small_faces) - 6000) <= 60


def test_thick_right_lobe_thin_left_lobe_never_under_a_centimetre(liver):
    vertices, faces, _, _ = liver
    # Chord along the inward vertex normal: the local thickness (2 x the rim radius on a rim).
    normals = trimesh.Trimesh(vertices, faces, process=False).vertex_normals
    chord = _first_hits(vertices, faces, vertices - 1e-6 * normals, -normals)
    assert np.isfinite(chord).mean() > 0.99  # a few rays slip between triangles at a vertex
    assert chord[np.isfinite(chord)].min() >= 0.010
    x, thickness = _column_thickness(vertices, faces)
    lo, hi = x.min(), x.max()
    assert 0.06 <= thickness[x > lo + 0.6 * (hi - lo)].max() <= 0.09  # right lobe
    assert 0.015 <= thickness[x < lo + 0.02].max() <= 0.03  # last 2 cm of the left lobe


def test_uvs_per_corner_in_range_unfolded_and_even(liver):
    vertices, faces, corner_uvs, _ = liver
    assert corner_uvs.shape == (len(faces), 3, 2) and corner_uvs.dtype == np.float64
    assert corner_uvs.min() >= 0.0 and corner_uvs.max() <= 1.0
    assert np.ptp(corner_uvs, axis=1).max() < 0.05  # no triangle spans a seam or the atlas
    uv_area = _signed_uv_areas(corner_uvs)
    assert uv_area.min() > 0.0  # counter-clockwise like the faces: no fold, no mirror
    corners = vertices[faces]
    area = 0.5 * np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    density = uv_area / area
    low, high = np.percentile(density, [1, 99]) / np.median(density)
    assert low > 0.5 and high < 2.0  # texel density even to within a factor of two


def test_uvs_form_two_continuous_charts_meeting_at_a_seam(liver):
    _, faces, corner_uvs, _ = liver
    upper = corner_uvs[:, :, 1].mean(axis=1) > 0.5
    assert corner_uvs[upper, :, 1].min() > 0.5 and corner_uvs[~upper, :, 1].max() < 0.5
    seam_vertices = np.intersect1d(faces[upper], faces[~upper])
    assert len(seam_vertices) > 100  # the seam runs around the rim
    for chart in (upper, ~upper):
        index = faces[chart].ravel()
        uv = corner_uvs[chart].reshape(-1, 2)
        first = np.zeros((index.max() + 1, 2))
        first[index] = uv
        assert np.array_equal(first[index], uv)  # one UV per vertex within a chart


def test_texture_is_reddish_tissue(liver):
    texture = liver[3]
    assert texture.shape == (1024, 1024, 3) and texture.dtype == np.uint8
    pixels = texture.reshape(-1, 3).astype(np.float64)
    assert pixels.std(axis=0).min() > 4.0  # not a flat colour
    red, green, blue = pixels.mean(axis=0)
    assert red > green and red > blue
    detail = np.abs(np.diff(texture[..., 0].astype(np.float64), axis=1)).mean()
    assert detail > 0.5  # fine structure (lobules, grain), not only smooth gradients


def test_texture_tiles_and_depends_on_the_seed():
    texture = procedural_tissue_texture(3, size=256).astype(np.float64)
    np.testing.assert_array_equal(procedural_tissue_texture(3, size=256), texture.astype(np.uint8))
    assert not np.array_equal(procedural_tissue_texture(4, size=256), texture.astype(np.uint8))
    inner = np.abs(np.diff(texture, axis=1)).mean()
    across_edge = np.abs(texture[:, 0] - texture[:, -1]).mean()
    assert across_edge < 1.5 * inner  # the right edge continues into the left one
    inner = np.abs(np.diff(texture, axis=0)).mean()
    assert np.abs(texture[0] - texture[-1]).mean() < 1.5 * inner


def test_deterministic_for_a_seed_and_slightly_varied_across_seeds(liver):
    for expected, got in zip(liver, procedural_liver(0), strict=True):
        np.testing.assert_array_equal(got, expected)
    vertices, faces = liver[0], liver[1]
    other_vertices, other_faces, _, _ = procedural_liver(1, texture_size=64)
    assert other_vertices.shape != vertices.shape or not np.array_equal(other_vertices, vertices)
    extent = np.ptp(vertices, axis=0)
    other_extent = np.ptp(other_vertices, axis=0)
    assert 0.0 < np.abs(other_extent - extent).max() < 0.015
    volume = trimesh.Trimesh(vertices, faces, process=False).volume
    other_volume = trimesh.Trimesh(other_vertices, other_faces, process=False).volume
    assert abs(other_volume / volume - 1.0) < 0.15


def test_bad_parameters_are_refused():
    with pytest.raises(
        BuildError, match=r"target_faces must be an integer from 2000 to 40000, got 100"
    ):
        procedural_liver(0, target_faces=100)
    with pytest.raises(BuildError, match=r"target_faces must be an integer .*, got 16000\.5"):
        procedural_liver(0, target_faces=16000.5)
    with pytest.raises(BuildError, match=r"texture_size must be an integer from 64 to 8192, got 8"):
        procedural_liver(0, texture_size=8)
    with pytest.raises(BuildError, match=r"seed must be a non-negative integer, got -1"):
        procedural_liver(-1)
    with pytest.raises(BuildError, match=r"size must be an integer from 16 to 8192 pixels, got 4"):
        procedural_tissue_texture(0, size=4)
    with pytest.raises(BuildError, match=r"seed must be a non-negative integer, got 'a'"):
        procedural_tissue_texture("a")
