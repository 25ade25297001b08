"""The cut faces' texture: rim colour kept at the rim, parenchyma inside, continuity, atlas
packing, bilinear sampling, the 4096 px limit, and bad input.

Faces are ellipses in sweep parameters (m), Delaunay-triangulated from rim points on the ellipse
and random interior points, with a capsule colour that varies smoothly around the rim. Baked
pixels are read at their centres (where bilinear sampling is exact) through the UVs, which are an
affine map of the parameters within a tile (fitted from the corners and checked exact).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import Delaunay, cKDTree

from metacut.geometry.cut_texture import (
    MAX_ATLAS_SIZE,
    RIM_CUTOFF,
    RIM_NEIGHBOURS,
    CutTile,
    _cover_pixels,
    bake_cut_texture,
    parenchyma_colour,
    sample_texture,
)

BLEND = 3e-3  # blend width, m (the default)


def capsule_colour(angle: np.ndarray, shift: float = 0.0) -> np.ndarray:
    """(R, 3) uint8 smooth colour around the rim, by polar angle (rad)."""
    return np.stack(
        [
            150 + 60 * np.cos(angle + shift),
            110 + 40 * np.sin(angle + shift),
            90 + 30 * np.cos(2 * angle),
        ],
        axis=1,
    ).astype(np.uint8)


def ellipse_face(
    size=(0.10, 0.03), centre=(0.05, 0.015), rim_count=120, interior=150, shift=0.0, seed=0
):
    """A CutTile: an ellipse of axes ``size`` (m) triangulated from its rim and interior points.

    Returns the tile and a test ``inside(params (N, 2)) -> (N,) bool`` for the ellipse (the faces
    are the polygon of the rim points; the sliver between it and the ellipse is < 0.02 mm wide,
    far within the sqrt(2) pixel of computed pixels around the triangles)."""
    rng = np.random.default_rng(seed)
    half = 0.5 * np.asarray(size)
    angle = 2 * np.pi * np.arange(rim_count) / rim_count
    rim = centre + half * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    radius = 0.9 * np.sqrt(rng.uniform(0, 1, interior))
    theta = rng.uniform(0, 2 * np.pi, interior)
    inner = centre + half * radius[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    points = np.vstack([rim, inner])
    tile = CutTile(points[Delaunay(points).simplices], rim, capsule_colour(angle, shift))
    return tile, lambda params: (((params - centre) / half) ** 2).sum(axis=1) < 1.0


def uv_map(tile: CutTile, uvs: np.ndarray) -> np.ndarray:
    """(3, 2) affine map A with [params, 1] @ A = uv, fitted on the tile's corners (exact)."""
    params = np.column_stack([tile.corner_params.reshape(-1, 2), np.ones(uvs.size // 2)])
    affine = np.linalg.lstsq(params, uvs.reshape(-1, 2), rcond=None)[0]
    np.testing.assert_allclose(params @ affine, uvs.reshape(-1, 2), rtol=0, atol=1e-12)
    return affine


def to_uv(affine: np.ndarray, params: np.ndarray) -> np.ndarray:
    """(N, 2) UVs of parameters (N, 2) m."""
    return params @ affine[:2] + affine[2]


def pixel_centres(image: np.ndarray, affine: np.ndarray, inside) -> tuple[np.ndarray, ...]:
    """Image pixels whose centres pass ``inside``: (rows, cols, params (N, 2) m, their UVs)."""
    height, width = image.shape[:2]
    rows, cols = np.mgrid[0:height, 0:width]
    uv = np.stack([(cols.ravel() + 0.5) / width, 1 - (rows.ravel() + 0.5) / height], axis=1)
    params = (uv - affine[2]) @ np.linalg.inv(affine[:2])
    keep = inside(params)
    return rows.ravel()[keep], cols.ravel()[keep], params[keep], uv[keep]


def reference_colour(points: np.ndarray, tile: CutTile, blend_width: float) -> np.ndarray:
    """(N, 3) in [0, 1]: the documented colour, a slow numpy transcription of the module docstring.

    parenchyma + w (rim - parenchyma), w = exp(-(d0 / blend_width)^2) for d0 <= cut-off, else 0;
    rim = sum_i w_i c_i / sum_i w_i over the K nearest rim points, w_i = ((R - d_i)_+ / (R d_i))^2,
    R = min(d_(K+1), cut-off) (the cut-off when there are at most K rim points).
    """
    colour = parenchyma_colour(points)
    count = len(tile.rim_params)
    if not count:
        return colour
    cutoff = RIM_CUTOFF * blend_width
    k = min(RIM_NEIGHBOURS + 1, count)
    distance, index = cKDTree(tile.rim_params).query(points, k=list(range(1, k + 1)))
    if count > RIM_NEIGHBOURS:
        radius = np.minimum(distance[:, -1:], cutoff)
        distance, index = distance[:, :-1], index[:, :-1]
    else:
        radius = cutoff
    safe = np.maximum(distance, 1e-9 * blend_width)
    weight = (np.maximum(radius - safe, 0.0) / (radius * safe)) ** 2
    lone = weight.sum(axis=1) <= 0
    weight[lone, 0] = 1.0
    rim = np.einsum("nk,nkc->nc", weight, tile.rim_colours[index] / 255.0)
    rim /= weight.sum(axis=1, keepdims=True)
    blend = np.where(distance[:, 0] <= cutoff, np.exp(-((distance[:, 0] / blend_width) ** 2)), 0.0)
    return colour + blend[:, None] * (rim - colour)


# ---------------------------------------------------------------------------------------------
# Colour


def test_rim_colour_is_reproduced_at_the_rim_points():
    tile, _ = ellipse_face()
    image, (uvs,) = bake_cut_texture([tile])
    sampled = sample_texture(image, to_uv(uv_map(tile, uvs), tile.rim_params)).astype(int)
    error = np.abs(sampled - tile.rim_colours)
    # A rim point reads four pixels at most 0.5 px (0.35 mm) away: exp(-(0.35/3)^2) = 0.986 of
    # the rim colour, the rest parenchyma (~80 units off) and the next rim points' colours.
    assert error.max() <= 3, error.max()
    assert error.mean() < 1.0


def test_pixels_follow_the_documented_formula():
    tile, inside = ellipse_face(seed=3)
    # Random rim colours, so that every weight shows (a smooth rim forgives wrong weights).
    tile = tile._replace(rim_colours=np.random.default_rng(3).integers(0, 256, (120, 3), np.uint8))
    image, (uvs,) = bake_cut_texture([tile])
    rows, cols, params, _ = pixel_centres(image, uv_map(tile, uvs), inside)
    assert len(rows) > 9000  # pi/4 of the 200 x 60 px box
    expected = np.rint(255 * reference_colour(params, tile, BLEND))
    difference = np.abs(image[rows, cols].astype(int) - expected)
    assert difference.max() <= 1  # rounding only


def test_far_from_the_rim_the_colour_is_parenchyma():
    tile, inside = ellipse_face(size=(0.08, 0.06), centre=(-0.02, 0.3), rim_count=160)
    image, (uvs,) = bake_cut_texture([tile])
    rim = cKDTree(tile.rim_params)
    rows, cols, params, uv = pixel_centres(
        image,
        uv_map(tile, uvs),
        lambda p: inside(p) & (rim.query(p)[0] > 4 * BLEND),
    )
    assert len(rows) > 4000
    expected = np.rint(255 * parenchyma_colour(params))
    assert np.abs(image[rows, cols] - expected).max() <= 1
    assert np.abs(sample_texture(image, uv) - expected).max() <= 1


def test_pixels_off_the_faces_copy_the_nearest_computed_pixel():
    tile, _ = ellipse_face(size=(0.04, 0.02), seed=2)
    pixel = 5e-4
    image, (uvs,) = bake_cut_texture([tile], pixel_size=pixel, padding=3)
    height, width = image.shape[:2]  # one tile: the image is the tile
    # The computed pixels: centres within sqrt(2) pixels of a triangle (tested below), on the
    # tile grid whose pixel (0, 0) is the bottom-left one.
    affine = uv_map(tile, uvs)
    lowest = (np.array([0.5 / width, 0.5 / height]) - affine[2]) @ np.linalg.inv(affine[:2])
    covered = np.zeros((height, width), bool)
    _cover_pixels(tile.corner_params, lowest, pixel, math.sqrt(2) * pixel, covered)
    covered = covered[::-1]  # rows from the top
    assert 0.5 < covered.mean() < 0.95
    done = np.argwhere(covered)
    distance, index = cKDTree(done).query(np.argwhere(~covered), k=16)
    for (row, col), d, i in zip(np.argwhere(~covered), distance, index, strict=True):
        nearest = done[i[d <= d[0] + 1e-9]]  # all the nearest computed pixels (ties)
        assert (image[nearest[:, 0], nearest[:, 1]] == image[row, col]).all(axis=1).any()


def test_a_tile_without_rim_points_is_pure_parenchyma():
    tile, inside = ellipse_face(size=(0.03, 0.02))
    bare = CutTile(tile.corner_params, np.zeros((0, 2)), np.zeros((0, 3), np.uint8))
    image, (uvs,) = bake_cut_texture([bare])
    rows, cols, params, _ = pixel_centres(image, uv_map(bare, uvs), inside)
    expected = np.rint(255 * parenchyma_colour(params))
    assert np.abs(image[rows, cols] - expected).max() <= 1


def test_the_texture_is_continuous_inside_a_face():
    tile, inside = ellipse_face(seed=5)
    image, (uvs,) = bake_cut_texture([tile])
    affine = uv_map(tile, uvs)
    rows, cols, _, _ = pixel_centres(image, affine, inside)
    inside = np.zeros(image.shape[:2], bool)
    inside[rows, cols] = True
    colour = image.astype(int)
    across = np.abs(colour[:, 1:] - colour[:, :-1])[inside[:, 1:] & inside[:, :-1]]
    down = np.abs(colour[1:] - colour[:-1])[inside[1:] & inside[:-1]]
    steps = np.concatenate([across, down])
    # Lobules (1.5 mm = 3 px) make the largest steps; uniform noise would give a mean of ~85.
    assert steps.mean() < 8 and steps.max() < 45, (steps.mean(), steps.max())
    # The same parameters get the same UV in every triangle that shares them.
    corners = tile.corner_params.reshape(-1, 2)
    _, first, which = np.unique(corners, axis=0, return_index=True, return_inverse=True)
    np.testing.assert_array_equal(uvs.reshape(-1, 2), uvs.reshape(-1, 2)[first][which.ravel()])
    # A point on a shared edge reads the same colour from either triangle's corner UVs.
    shared = (tile.corner_params[0, 0] + tile.corner_params[0, 1]) / 2
    np.testing.assert_allclose(to_uv(affine, shared[None]), (uvs[0, 0] + uvs[0, 1])[None] / 2)


def test_parenchyma_is_continuous_and_deterministic():
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.2, 0.2, (5000, 2))
    colour = parenchyma_colour(points)
    assert colour.shape == (5000, 3) and colour.dtype == np.float64
    assert colour.min() >= 0 and colour.max() <= 1
    np.testing.assert_array_equal(parenchyma_colour(points), colour)
    nudged = parenchyma_colour(points + rng.normal(0, 1e-6, points.shape))  # 1 um
    assert np.abs(nudged - colour).max() < 2e-3  # the steepest slope is ~0.2 unit per um
    other = parenchyma_colour(points, seed=1)
    assert np.abs(other - colour).mean() > 0.01  # a different pattern


def test_parenchyma_looks_like_liver():
    spacing = 2.5e-4
    j, k = np.meshgrid(np.arange(240), np.arange(240))
    grid = spacing * np.stack([j.ravel(), k.ravel()], axis=1)  # a 6 cm square
    colour = 255 * parenchyma_colour(grid).reshape(240, 240, 3)
    red, green, blue = colour.reshape(-1, 3).mean(axis=0)
    # deep red, redder than the default capsule's brown (117, 45, 35: red / green 2.6)
    assert 80 < red < 150 and red > 3.5 * green and blue > 0.9 * green
    # Lobules: pixels 0.75 mm apart (half a lobule) differ, pixels 0.25 mm apart less.
    half_lobule = np.abs(colour[:, 3:] - colour[:, :-3]).mean()
    fine = np.abs(colour[:, 1:] - colour[:, :-1]).mean()
    assert half_lobule > 5 and fine < 0.75 * half_lobule, (half_lobule, fine)
    # Mottling: 6 mm block means still vary.
    blocks = colour.reshape(10, 24, 10, 24, 3).mean(axis=(1, 3))
    assert blocks[..., 0].std() > 2.5


# ---------------------------------------------------------------------------------------------
# Atlas


def test_two_tiles_are_packed_without_overlap():
    first, _ = ellipse_face()
    second, _ = ellipse_face(size=(0.04, 0.04), centre=(0.05, 0.015), shift=2.0, seed=1)
    image, uvs = bake_cut_texture([first, second])
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    height, width = image.shape[:2]
    boxes = []
    for tile, corner_uvs in zip([first, second], uvs, strict=True):
        assert corner_uvs.shape == tile.corner_params.shape
        assert corner_uvs.min() >= 0 and corner_uvs.max() <= 1
        pixels = corner_uvs.reshape(-1, 2) * (width, height)
        boxes.append((pixels.min(axis=0) - 1, pixels.max(axis=0) + 1))  # bilinear footprint
        # Each tile's own rim colours come back through its own UVs.
        sampled = sample_texture(image, to_uv(uv_map(tile, corner_uvs), tile.rim_params))
        assert np.abs(sampled.astype(int) - tile.rim_colours).max() <= 3
    (low_a, high_a), (low_b, high_b) = boxes
    assert np.any((high_a <= low_b) | (high_b <= low_a))  # separated along u or v
    # Pixel size as asked: a 10 cm face spans 200 px.
    span = np.ptp(uvs[0][..., 0]) * width
    assert span == pytest.approx(0.10 / 5e-4, abs=1e-6)


def test_a_huge_tile_raises_the_pixel_size_to_fit():
    strip = np.array([[[0, 0], [20, 0], [20, 0.01]], [[0, 0], [20, 0.01], [0, 0.01]]], float)
    rim = np.array([[0, 0], [20, 0], [20, 0.01], [0, 0.01]], float)
    tile = CutTile(strip, rim, np.full((4, 3), 200, np.uint8))
    # 40 000 px long at 0.5 mm; a blend wide enough to show at the raised pixel size (~5 mm).
    image, (uvs,) = bake_cut_texture([tile], blend_width=0.1)
    assert max(image.shape[:2]) <= MAX_ATLAS_SIZE
    span = np.ptp(uvs[..., 0]) * image.shape[1]
    assert 3000 < span < MAX_ATLAS_SIZE  # raised no more than needed
    assert uvs.min() >= 0 and uvs.max() <= 1
    sampled = sample_texture(image, to_uv(uv_map(tile, uvs), rim))
    assert np.abs(sampled.astype(int) - 200).max() <= 3


def test_many_tiles_share_one_atlas_within_the_limit():
    tiles = [ellipse_face(size=(0.5, 0.01), rim_count=60, interior=10, seed=s)[0] for s in range(3)]
    image, uvs = bake_cut_texture(tiles, pixel_size=1e-4)  # 5000 px long each at 0.1 mm
    assert max(image.shape[:2]) <= MAX_ATLAS_SIZE
    height, width = image.shape[:2]
    boxes = [(u.reshape(-1, 2) * (width, height)).min(0) for u in uvs]
    assert len({tuple(np.round(b)) for b in boxes}) == 3


def test_zero_tiles_and_empty_tiles():
    image, uvs = bake_cut_texture([])
    assert uvs == [] and image.dtype == np.uint8 and image.shape == (16, 16, 3)
    red, green, blue = image.reshape(-1, 3).mean(axis=0)
    assert red > 3.5 * green and blue > 0.9 * green  # parenchyma
    tile, _ = ellipse_face(size=(0.02, 0.01))
    empty = CutTile(np.zeros((0, 3, 2)), np.zeros((0, 2)), np.zeros((0, 3), np.uint8))
    image, uvs = bake_cut_texture([empty, tile])
    assert uvs[0].shape == (0, 3, 2) and uvs[1].shape == tile.corner_params.shape
    assert max(image.shape[:2]) < 60  # 40 x 20 px plus padding: no space for the empty tile


def test_bake_is_deterministic():
    tile, _ = ellipse_face(size=(0.03, 0.02))
    first = bake_cut_texture([tile], seed=4)
    second = bake_cut_texture([tile], seed=4)
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1][0], second[1][0])


def cross(o: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """z of (p - o) x (q - o), broadcast over leading axes."""
    return (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - (p[..., 1] - o[..., 1]) * (
        q[..., 0] - o[..., 0]
    )


def segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points x to segments a-b (a point where a == b), broadcast."""
    d = b - a
    length2 = (d * d).sum(axis=-1)
    t = ((x - a) * d).sum(axis=-1) / np.where(length2 > 0, length2, 1.0)
    t = np.clip(t, 0.0, 1.0)[..., None]
    return np.linalg.norm(a + t * d - x, axis=-1)


def test_coverage_matches_brute_force_distances():
    rng = np.random.default_rng(2)
    corners = rng.uniform(0, 0.01, (30, 1, 2)) + rng.uniform(-0.001, 0.001, (30, 3, 2))
    corners[0] = [[0.002, 0.002], [0.004, 0.004], [0.008, 0.008]]  # degenerate (collinear)
    corners[1] = [[0.005, 0.001], [0.005, 0.001], [0.005, 0.001]]  # a point
    pixel, radius = 2.5e-4, math.sqrt(2) * 2.5e-4
    origin = np.array([-0.001, -0.001])
    covered = np.zeros((50, 48), bool)
    _cover_pixels(corners, origin, pixel, radius, covered)
    k, j = np.mgrid[0:50, 0:48]
    centres = origin + pixel * np.stack([j.ravel(), k.ravel()], axis=1)
    # Reference distance to a triangle: 0 inside, else to the nearest of its edges.
    x = centres[:, None]  # (N, 1, 2) against (T, 2) corners
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    signs = np.stack([cross(a, b, x), cross(b, c, x), cross(c, a, x)])
    inside = (np.all(signs >= 0, axis=0) | np.all(signs <= 0, axis=0)) & (cross(a, b, c) != 0)
    edge = np.min(
        [segment_distance(x, a, b), segment_distance(x, b, c), segment_distance(x, c, a)], 0
    )
    distance = np.where(inside, 0.0, edge).min(axis=1).reshape(50, 48)
    assert np.all(covered[distance <= radius * (1 - 1e-12)])
    assert not np.any(covered[distance > radius * (1 + 1e-12)])
    assert 0.2 < covered.mean() < 0.8  # a test of both sides


# ---------------------------------------------------------------------------------------------
# Sampling


def test_sample_texture_is_exact_at_pixel_centres_and_wraps():
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, (5, 7, 4), dtype=np.uint8)  # RGBA: alpha ignored
    rows, cols = np.mgrid[0:5, 0:7]
    uv = np.stack([(cols.ravel() + 0.5) / 7, 1 - (rows.ravel() + 0.5) / 5], axis=1)
    expected = texture[rows.ravel(), cols.ravel(), :3]
    np.testing.assert_array_equal(sample_texture(texture, uv), expected)
    np.testing.assert_array_equal(sample_texture(texture, uv + np.array([3.0, -2.0])), expected)
    # Halfway between columns 6 and 0 of the top row, across the wrap at u = 0 (= u = 1).
    edge = sample_texture(texture, [[0.0, 1 - 0.5 / 5], [1.0, 1 - 0.5 / 5]])
    mean = (texture[0, 6, :3].astype(float) + texture[0, 0, :3]) / 2
    np.testing.assert_array_equal(edge, np.rint([mean, mean]))
    # Bilinear: a quarter of the way from pixel (1, 2) to (2, 3) diagonally.
    quarter = sample_texture(texture, [[(2.5 + 0.25) / 7, 1 - (1.5 + 0.25) / 5]])
    f = texture[..., :3].astype(float)
    top = 0.75 * f[1, 2] + 0.25 * f[1, 3]
    bottom = 0.75 * f[2, 2] + 0.25 * f[2, 3]
    np.testing.assert_array_equal(quarter[0], np.rint(0.75 * top + 0.25 * bottom))


# ---------------------------------------------------------------------------------------------
# Bad input

TILE, _ = ellipse_face(size=(0.02, 0.01), rim_count=20, interior=5)
IMAGE = np.zeros((4, 4, 3), np.uint8)


def replace(**fields):
    """TILE with some fields replaced."""
    return [TILE._replace(**fields)]


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: parenchyma_colour(np.zeros((3, 3))), r"params must have shape \(N, 2\)"),
        (lambda: parenchyma_colour([[np.nan, 0.0]]), r"params must be finite, got nan"),
        (lambda: parenchyma_colour(np.zeros((2, 2), complex)), "params must be a real-valued"),
        (lambda: parenchyma_colour([[True, False]]), "params must be a real-valued"),
        (lambda: parenchyma_colour([[2e6, 0.0]]), r"params must lie within \+-1e\+06 m"),
        (lambda: parenchyma_colour([[0.0, 0.0]], seed=-1), "seed must be a non-negative"),
        (lambda: sample_texture(np.zeros((4, 4), np.uint8), [[0, 0]]), r"texture must be an \(H"),
        (lambda: sample_texture(np.zeros((4, 4, 2), np.uint8), [[0, 0]]), "C >= 3"),
        (lambda: sample_texture(IMAGE.astype(float), [[0, 0]]), "texture must be uint8"),
        (lambda: sample_texture(IMAGE, np.zeros((2, 3))), r"uvs must have shape \(N, 2\)"),
        (lambda: sample_texture(IMAGE, [[np.inf, 0]]), "uvs must be finite"),
        (lambda: bake_cut_texture([TILE], pixel_size=0.0), "pixel_size must be a positive"),
        (lambda: bake_cut_texture([TILE], pixel_size=-1e-3), "pixel_size must be a positive"),
        (lambda: bake_cut_texture([TILE], pixel_size=math.nan), "pixel_size must be a positive"),
        (lambda: bake_cut_texture([TILE], pixel_size="1"), "pixel_size must be a positive"),
        (lambda: bake_cut_texture([TILE], blend_width=0), "blend_width must be a positive"),
        (lambda: bake_cut_texture([TILE], blend_width=math.inf), "blend_width must be a posit"),
        (lambda: bake_cut_texture([TILE], padding=-1), "padding must be a non-negative integer"),
        (lambda: bake_cut_texture([TILE], padding=1.5), "padding must be a non-negative integer"),
        (lambda: bake_cut_texture([TILE], seed=1.0), "seed must be a non-negative integer"),
        (lambda: bake_cut_texture(TILE), "tiles must be a sequence of CutTile"),
        (lambda: bake_cut_texture([tuple(TILE)]), r"tiles\[0\] must be a CutTile, got tuple"),
        (
            lambda: bake_cut_texture(replace(corner_params=np.zeros((4, 2, 2)))),
            r"tiles\[0\]\.corner_params must have shape \(N, 3, 2\), got \(4, 2, 2\)",
        ),
        (
            lambda: bake_cut_texture(replace(corner_params=TILE.corner_params * np.inf)),
            r"tiles\[0\]\.corner_params must be finite",
        ),
        (
            lambda: bake_cut_texture(replace(rim_params=TILE.rim_params[:, :1])),
            r"tiles\[0\]\.rim_params must have shape \(N, 2\)",
        ),
        (
            lambda: bake_cut_texture(replace(rim_colours=TILE.rim_colours.astype(float))),
            r"tiles\[0\]\.rim_colours must be uint8, got float64",
        ),
        (
            lambda: bake_cut_texture(replace(rim_colours=TILE.rim_colours[:5])),
            r"tiles\[0\]\.rim_colours must have shape \(20, 3\) \(one per rim point\)",
        ),
        (
            lambda: bake_cut_texture([TILE] * 5000, padding=30),  # 61 x 61 px each at least
            "cannot fit in a 4096 px atlas",
        ),
    ],
)
def test_bad_input_raises_a_clear_value_error(call, message):
    with pytest.raises(ValueError, match=message):
        call()
