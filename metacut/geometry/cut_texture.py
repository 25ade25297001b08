"""The cut faces' texture: liver parenchyma that takes on the capsule's colour at the rim.

A cut face is a flat triangulated domain in the blade's sweep parameters (u, v), metres (u along
the blade's path, v along the blade); its rim vertices lie on the organ's skin, where the capsule
texture gives their colour. :func:`bake_cut_texture` bakes one image for all cut faces (tiles)
and per-corner UVs into it (OBJ convention, v up; row 0 of the image at the top):

- *Parenchyma* (:func:`parenchyma_colour`): a smooth, deterministic function of the metric
  position, so a face is continuous across its triangles and the same parameters always give the
  same colour: gradient-noise fBm mottling (12, 6 and 3 mm cells) between a dark and a light
  reddish brown and a fine grain (0.6 mm), hepatic lobules from cellular (Worley) noise on 1.5 mm
  cells (faint paler septa between lobules, a darker central vein in each). The lattice values
  are hashes of the integer cell coordinates keyed by per-layer values drawn from
  ``numpy.random.default_rng(seed)``, so nothing is periodic and nothing is stored.
- *Rim blend*: colour = parenchyma + w (rim colour - parenchyma), w = exp(-(d / blend_width)^2),
  d the distance in parameters to the nearest rim point. The rim colour is interpolated from the
  ``RIM_NEIGHBOURS`` nearest rim points with Franke-Little inverse-distance weights
  ((R - d_i)_+ / (R d_i))^2, R the distance to the next nearest rim point (capped at the cut-off
  below): a rim point's weight falls to zero before it leaves the set, so the colour is
  continuous; at a rim point it is that point's colour. Beyond ``RIM_CUTOFF`` blend widths
  (w < 1e-4, under 0.03 of a colour unit) a pixel is pure parenchyma. The distance is to rim
  *points*, not to the rim polyline, so between two rim points s apart the rim itself gets
  w = exp(-(s / 2 blend_width)^2) of their colour (0.94 for s = blend_width / 2, 0.78 for
  s = blend_width): rim points should be well under a blend width apart.
- *Atlas*: each tile is its triangles' parameter bounding box at ``pixel_size`` metres per pixel,
  pixel centres on the box's corners, plus ``padding`` pixels on every side; tiles are packed in
  shelves (tallest first) into an image at most ``MAX_ATLAS_SIZE`` pixels on a side. Only the pixels
  within sqrt(2) pixel_size of a triangle (every pixel a bilinear lookup inside a triangle reads)
  are computed; every other pixel of the tile takes the colour of the nearest computed one
  (dilation), so bilinear filtering never bleeds across tiles. Unused atlas pixels are a mid
  parenchyma brown.

When ``pixel_size`` nears ``blend_width`` (a huge bake whose pixel size was raised) the blend is
no longer resolved: a rim point then reads pixels up to a pixel away, mostly parenchyma.

Bad input raises :class:`metacut.errors.BuildError` (a ``ValueError``) naming the parameter.

Speed: one 10 cm x 3 cm face (300 triangles, 100 rim points; 205 x 65 px, 10 000 of them
computed) bakes in 3.9 ms (best of 300; median 4.4 ms) at 0.5 mm per pixel on a shared, loaded 2-core
AMD EPYC container: coverage 0.4 ms, parenchyma 1.7 ms, rim blend 1.0 ms, dilation 0.5 ms, the
rest validation, packing and UVs. The kernels are serial: a face is ~10^4 pixels, and numba's
parallel pool on a busy machine cost more than it saved (8-16 ms against 2.6 ms). A fresh process
loads the cached kernels in about 0.4 s on its first call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy.ndimage import distance_transform_edt

from metacut.errors import BuildError
from metacut.geometry.procedural_texture import _is_integer

# sRGB colours, 0-255, of freshly cut parenchyma: deeper and redder than the capsule's brown
# (the default organ's capsule averages (117, 45, 35)), so that a cut reads as a cut.
_PARENCHYMA_DARK = np.array([72.0, 12.0, 18.0], np.float32)
_PARENCHYMA_LIGHT = np.array([142.0, 30.0, 36.0], np.float32)
_SEPTUM = np.array([164.0, 72.0, 62.0], np.float32)
_CENTRAL_VEIN = np.array([56.0, 8.0, 20.0], np.float32)

#: Largest atlas side, pixels; :func:`bake_cut_texture` raises ``pixel_size`` to stay within it.
MAX_ATLAS_SIZE = 4096

#: Rim points whose colours are interpolated at a pixel.
RIM_NEIGHBOURS = 4

#: Rim distance, in blend widths, beyond which a pixel is pure parenchyma (w < 1e-4).
RIM_CUTOFF = math.sqrt(-math.log(1e-4))

#: Largest |parameter| accepted, m (keeps the noise lattice indices far from overflow).
MAX_PARAMETER = 1e6

_ZERO_TILE_PIXELS = 16  # side of the image returned for zero tiles
_BLOCK = 8  # tile pixels per side of a block sharing one list of candidate rim points
_DARK = tuple(float(c) for c in _PARENCHYMA_DARK)  # sRGB 0-255, as scalars for the kernels
_LIGHT = tuple(float(c) for c in _PARENCHYMA_LIGHT)
_SEPTUM_RGB = tuple(float(c) for c in _SEPTUM)
_VEIN_RGB = tuple(float(c) for c in _CENTRAL_VEIN)

# Parenchyma pattern, metres.
_MOTTLE_CELL = 12e-3  # coarsest mottling octave; then 6 and 3 mm
_MOTTLE_OCTAVES = 3
_GRAIN_CELL = 0.6e-3
_LOBULE_CELL = 1.5e-3
_SEPTUM_WIDTH = 0.22  # in lobule cells
_VEIN_RADIUS = 0.25  # in lobule cells
_SEPTUM_OPACITY = 0.22
_VEIN_OPACITY = 0.25
_LAYER_COUNT = _MOTTLE_OCTAVES + 2  # mottle octaves, grain, lobules
_BACKGROUND = np.rint(0.5 * (_PARENCHYMA_DARK + _PARENCHYMA_LIGHT)).astype(np.uint8)

_MASK32 = 0xFFFFFFFF
_JITTER_SCALE = 0.8 / 65535.0  # 16 hash bits -> a feature point's jitter in [0, 0.8] cells
# 16 unit gradients at 22.5 degree steps, for gradient noise.
_GRADIENTS = np.stack(
    [np.cos(np.arange(16) * np.pi / 8.0), np.sin(np.arange(16) * np.pi / 8.0)], axis=1
)


class CutTile(NamedTuple):
    """One cut face, in the blade's sweep parameters (u, v), metres.

    Attributes:
        corner_params: (T, 3, 2) float64, m: sweep parameters of each triangle's corners.
        rim_params: (R, 2) float64, m: rim points (on the skin) in the same parameters.
        rim_colours: (R, 3) uint8 sRGB: the capsule colour at each rim point.
    """

    corner_params: np.ndarray
    rim_params: np.ndarray
    rim_colours: np.ndarray


# ---------------------------------------------------------------------------------------------
# Parenchyma


def parenchyma_colour(params: np.ndarray, *, seed: int = 0) -> np.ndarray:
    """Procedural liver-parenchyma colour at metric positions (module docstring).

    Dark red-brown with lobule-scale variation (1.5 mm cells) and mottling (3-12 mm); a
    continuous deterministic function of the position, the same for the same parameters and seed.

    Args:
        params: (N, 2) float64, m: positions in a cut face's sweep parameters, |value| <= 1e6 m.
        seed: non-negative integer choosing the pattern.

    Returns:
        (N, 3) float64 sRGB in [0, 1].
    """
    params = _parameter_array(params, "params", (None, 2))
    _check_seed(seed)
    out = np.empty((params.shape[0], 3))
    _parenchyma_kernel(params, _layer_keys(seed), out)
    return out


def _layer_keys(seed: int) -> np.ndarray:
    """(_LAYER_COUNT,) int64 hash keys, one per noise layer, drawn from ``default_rng(seed)``."""
    return np.random.default_rng(seed).integers(0, 2**32, _LAYER_COUNT, dtype=np.int64)


@njit(cache=True)
def _cell_hash(ix: int, iy: int, key: int) -> int:
    """A 32-bit hash in [0, 2^32) of the integer cell (ix, iy) (any sign) under a 32-bit key.

    The low 32 bits of each coordinate times an odd multiplier, xor the key, then one
    xorshift-multiply-xorshift round. Multipliers below 2^31 keep every product below 2^63, so
    int64 arithmetic never overflows and the pure-Python run (NUMBA_DISABLE_JIT=1) gives the same
    bits.
    """
    h = (((ix & _MASK32) * 0x5BD1E995) & _MASK32) + (((iy & _MASK32) * 0x27D4EB2F) & _MASK32)
    h &= _MASK32
    h ^= key
    h ^= h >> 16
    h = (h * 0x7FEB352D) & _MASK32
    h ^= h >> 15
    h = (h * 0x2C1B3C6D) & _MASK32
    h ^= h >> 16
    return h


@njit(cache=True)
def _gradient_noise(x: float, y: float, key: int) -> float:
    """2-D gradient (Perlin) noise at (x, y) in cells, quintic fade (C2), about [-1, 1]."""
    ix = math.floor(x)
    iy = math.floor(y)
    fx = x - ix
    fy = y - iy
    g = _cell_hash(ix, iy, key) & 15
    n00 = _GRADIENTS[g, 0] * fx + _GRADIENTS[g, 1] * fy
    g = _cell_hash(ix + 1, iy, key) & 15
    n10 = _GRADIENTS[g, 0] * (fx - 1.0) + _GRADIENTS[g, 1] * fy
    g = _cell_hash(ix, iy + 1, key) & 15
    n01 = _GRADIENTS[g, 0] * fx + _GRADIENTS[g, 1] * (fy - 1.0)
    g = _cell_hash(ix + 1, iy + 1, key) & 15
    n11 = _GRADIENTS[g, 0] * (fx - 1.0) + _GRADIENTS[g, 1] * (fy - 1.0)
    sx = fx * fx * fx * (fx * (6.0 * fx - 15.0) + 10.0)
    sy = fy * fy * fy * (fy * (6.0 * fy - 15.0) + 10.0)
    low = n00 + sx * (n10 - n00)
    high = n01 + sx * (n11 - n01)
    return 1.4 * (low + sy * (high - low))


@njit(cache=True)
def _worley(x: float, y: float, key: int) -> tuple[float, float]:
    """Distances (cells) from (x, y) to the nearest and second-nearest feature point, one per
    cell jittered within [0.1, 0.9]^2 of it, searched over the 3 x 3 cells around."""
    ix = math.floor(x)
    iy = math.floor(y)
    fx = x - ix
    fy = y - iy
    first = np.inf
    second = np.inf
    for dy in range(-1, 2):
        for dx in range(-1, 2):
            h = _cell_hash(ix + dx, iy + dy, key)
            ox = dx + 0.1 + (h & 0xFFFF) * _JITTER_SCALE - fx
            oy = dy + 0.1 + (h >> 16) * _JITTER_SCALE - fy
            d2 = ox * ox + oy * oy
            if d2 < first:
                second = first
                first = d2
            elif d2 < second:
                second = d2
    return math.sqrt(first), math.sqrt(second)


@njit(cache=True)
def _smoothstep(t: float) -> float:
    """3t^2 - 2t^3 on t clipped to [0, 1]."""
    t = min(max(t, 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


@njit(cache=True)
def _parenchyma_rgb(u: float, v: float, keys: np.ndarray) -> tuple[float, float, float]:
    """Parenchyma colour, sRGB in [0, 1], at the position (u, v) m (module docstring)."""
    mottle = 0.0
    norm = 0.0
    cell = _MOTTLE_CELL
    for k in range(_MOTTLE_OCTAVES):
        mottle += 0.5**k * _gradient_noise(u / cell, v / cell, keys[k])
        norm += 0.5**k
        cell *= 0.5
    mottle /= norm
    grain = _gradient_noise(u / _GRAIN_CELL, v / _GRAIN_CELL, keys[_MOTTLE_OCTAVES])
    first, second = _worley(u / _LOBULE_CELL, v / _LOBULE_CELL, keys[_MOTTLE_OCTAVES + 1])
    t = _smoothstep(0.42 + 0.45 * mottle + 0.08 * grain)
    septum = _SEPTUM_OPACITY * math.exp(-(((second - first) / _SEPTUM_WIDTH) ** 2))
    vein = _VEIN_OPACITY * math.exp(-((first / _VEIN_RADIUS) ** 2))
    r = _layer(_DARK[0], _LIGHT[0], _SEPTUM_RGB[0], _VEIN_RGB[0], t, septum, vein)
    g = _layer(_DARK[1], _LIGHT[1], _SEPTUM_RGB[1], _VEIN_RGB[1], t, septum, vein)
    b = _layer(_DARK[2], _LIGHT[2], _SEPTUM_RGB[2], _VEIN_RGB[2], t, septum, vein)
    return r, g, b


@njit(cache=True)
def _layer(
    dark: float,
    light: float,
    septum_rgb: float,
    vein_rgb: float,
    t: float,
    septum: float,
    vein: float,
) -> float:
    """One channel (0-255 inputs): dark-to-light by ``t``, septum and vein blended over, in [0, 1]."""
    value = dark + t * (light - dark)
    value += septum * (septum_rgb - value)
    value += vein * (vein_rgb - value)
    return min(max(value / 255.0, 0.0), 1.0)


@njit(cache=True)
def _parenchyma_kernel(params: np.ndarray, keys: np.ndarray, out: np.ndarray) -> None:
    """Write the parenchyma colour (N, 3) in [0, 1] of positions (N, 2) m into ``out``."""
    for i in range(params.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _parenchyma_rgb(params[i, 0], params[i, 1], keys)


# ---------------------------------------------------------------------------------------------
# Sampling


def sample_texture(texture: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """Bilinear colour of an image at UVs.

    Args:
        texture: (H, W, C) uint8 image, C >= 3 (the first three channels are read), row 0 at the
            top.
        uvs: (N, 2) float64 UVs, OBJ convention (v up); pixel (row i, column j) has its centre at
            ((j + 0.5) / W, 1 - (i + 0.5) / H); the image repeats outside [0, 1].

    Returns:
        (N, 3) uint8, rounded.
    """
    texture = np.asarray(texture)
    if texture.ndim != 3 or texture.shape[2] < 3 or min(texture.shape[:2]) < 1:
        raise BuildError(
            f"texture must be an (H, W, C) image with H, W >= 1 and C >= 3, got shape "
            f"{texture.shape}"
        )
    if texture.dtype != np.uint8:
        raise BuildError(f"texture must be uint8, got {texture.dtype}")
    uvs = _real_array(uvs, "uvs", (None, 2))
    height, width = texture.shape[:2]
    x = uvs[:, 0] * width - 0.5
    y = (1.0 - uvs[:, 1]) * height - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    col0 = np.mod(x0, width).astype(np.int64)
    row0 = np.mod(y0, height).astype(np.int64)
    col1 = (col0 + 1) % width
    row1 = (row0 + 1) % height
    rgb = texture[..., :3].astype(np.float64)
    top = rgb[row0, col0] + fx * (rgb[row0, col1] - rgb[row0, col0])
    bottom = rgb[row1, col0] + fx * (rgb[row1, col1] - rgb[row1, col0])
    return np.clip(np.rint(top + fy * (bottom - top)), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# Baking


def bake_cut_texture(
    tiles: Sequence[CutTile],
    *,
    pixel_size: float = 5e-4,
    blend_width: float = 3e-3,
    padding: int = 2,
    seed: int = 0,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Bake one texture atlas for the cut faces and each face's corner UVs into it.

    Each tile is its triangles' parameter bounding box at ``pixel_size`` metres per pixel plus
    ``padding`` pixels each side, packed in shelves. Pixel colour = :func:`parenchyma_colour`
    blended toward the rim colour with weight exp(-(d / blend_width)^2), d the distance (m) to the
    nearest rim point, the rim colour interpolated from the nearest rim points by inverse
    distance (module docstring). Pixels that no bilinear lookup inside a triangle reads take the
    colour of the nearest computed pixel (dilation), so filtering never bleeds.

    If the tiles do not fit in ``MAX_ATLAS_SIZE`` (4096) pixels on a side at ``pixel_size``,
    ``pixel_size`` is raised (the same for every tile) until they do; the effective pixel size is
    the tile's parameter extent over its UV extent times the image size.

    Args:
        tiles: the cut faces (:class:`CutTile`); a tile with no triangles gets no atlas space and
            (0, 3, 2) UVs; a tile with no rim points is pure parenchyma.
        pixel_size: m per pixel, > 0.
        blend_width: m, > 0: the distance over which the rim colour fades into parenchyma.
        padding: pixels, >= 0, around each tile.
        seed: non-negative integer choosing the parenchyma pattern.

    Returns:
        image: (H, W, 3) uint8 sRGB, row 0 at the top; H, W <= 4096. Zero tiles give a
            16 x 16 parenchyma image.
        uvs: per tile, (T, 3, 2) float64 corner UVs into ``image`` (OBJ convention, v up).
    """
    pixel_size = _positive(pixel_size, "pixel_size")
    blend_width = _positive(blend_width, "blend_width")
    if not (_is_integer(padding) and padding >= 0):
        raise BuildError(f"padding must be a non-negative integer of pixels, got {padding!r}")
    _check_seed(seed)
    tiles = _checked_tiles(tiles)
    keys = _layer_keys(seed)
    if not tiles:
        return _zero_tile_image(pixel_size, keys), []

    used = np.array([len(tile.corner_params) > 0 for tile in tiles])
    lows = np.zeros((len(tiles), 2))
    highs = np.zeros((len(tiles), 2))
    for i in np.flatnonzero(used):
        corners = tiles[i].corner_params.reshape(-1, 2)
        lows[i] = corners.min(axis=0)
        highs[i] = corners.max(axis=0)
    extents = highs - lows
    pixel_size, counts, origins, (width, height) = _fit_atlas(extents, used, pixel_size, padding)

    image = np.empty((height, width, 3), np.uint8)
    image[:] = _BACKGROUND
    uvs: list[np.ndarray] = []
    for i, tile in enumerate(tiles):
        if not used[i]:
            uvs.append(np.zeros((0, 3, 2)))
            continue
        cols, rows = counts[i]
        x0, y0 = origins[i]
        grid_origin = lows[i] - padding * pixel_size  # parameters of the tile's pixel (0, 0)
        pixels = _bake_tile(tile, grid_origin, pixel_size, rows, cols, blend_width, keys)
        image[y0 : y0 + rows, x0 : x0 + cols] = pixels[::-1]  # tile rows run up, image rows down
        grid = (tile.corner_params - grid_origin) / pixel_size  # (T, 3, 2) tile pixel coordinates
        corner_uvs = np.empty_like(grid)
        corner_uvs[..., 0] = (x0 + grid[..., 0] + 0.5) / width
        corner_uvs[..., 1] = 1.0 - (y0 + rows - 1 - grid[..., 1] + 0.5) / height
        uvs.append(corner_uvs)
    return image, uvs


def _bake_tile(
    tile: CutTile,
    grid_origin: np.ndarray,
    pixel_size: float,
    rows: int,
    cols: int,
    blend_width: float,
    keys: np.ndarray,
) -> np.ndarray:
    """(rows, cols, 3) uint8 tile image, pixel (k, j) at the parameters
    grid_origin + (j, k) pixel_size (rows run up, as v)."""
    covered = np.zeros((rows, cols), np.bool_)
    _cover_pixels(tile.corner_params, grid_origin, pixel_size, math.sqrt(2.0) * pixel_size, covered)
    pixels = np.zeros((rows, cols, 3), np.uint8)
    _shade_tile(
        covered,
        grid_origin,
        pixel_size,
        keys,
        tile.rim_params,
        tile.rim_colours,
        blend_width,
        pixels,
    )
    if not covered.all():
        nearest = distance_transform_edt(~covered, return_distances=False, return_indices=True)
        flat = (nearest[0] * cols + nearest[1]).ravel()
        pixels = np.take(pixels.reshape(-1, 3), flat, axis=0).reshape(rows, cols, 3)
    return pixels


@njit(cache=True)
def _shade_tile(
    covered: np.ndarray,
    grid_origin: np.ndarray,
    pixel_size: float,
    keys: np.ndarray,
    rim_params: np.ndarray,
    rim_colours: np.ndarray,
    blend_width: float,
    out: np.ndarray,
) -> None:
    """Write the colour of every covered pixel of a tile into ``out`` (module docstring).

    covered: (rows, cols) bool; pixel (k, j) at grid_origin + (j, k) pixel_size, m.
    keys: parenchyma layer keys. rim_params: (R, 2) m; rim_colours: (R, 3) uint8.
    out: (rows, cols, 3) uint8, written at covered pixels only.

    Pixels go in ``_BLOCK`` x ``_BLOCK`` blocks sharing one list of candidate rim points: for a
    block with centre c and half-diagonal h, those within min(d_(K+1)(c) + 2 h, cutoff + h) of c,
    d_(K+1) the distance to the (K + 1)-th nearest rim point, K = RIM_NEIGHBOURS. Every pixel's
    K + 1 nearest rim points within the cut-off are among them (triangle inequality).
    """
    rows, cols = covered.shape
    rim_count = rim_params.shape[0]
    cutoff = RIM_CUTOFF * blend_width
    tiny = 1e-9 * blend_width
    size = RIM_NEIGHBOURS + 1
    best_d2 = np.empty(size)  # the nearest candidates so far, ascending
    best = np.empty(size, np.int64)
    candidates = np.empty(rim_count, np.int64)
    for k0 in range(0, rows, _BLOCK):
        k1 = min(k0 + _BLOCK, rows)
        for j0 in range(0, cols, _BLOCK):
            j1 = min(j0 + _BLOCK, cols)
            if not covered[k0:k1, j0:j1].any():
                continue
            # The block's candidate rim points.
            cu = grid_origin[0] + 0.5 * (j0 + j1 - 1) * pixel_size
            cv = grid_origin[1] + 0.5 * (k0 + k1 - 1) * pixel_size
            half = 0.5 * pixel_size * math.hypot(j1 - 1 - j0, k1 - 1 - k0)
            found = 0
            for q in range(rim_count):
                found = _keep_nearest(
                    (rim_params[q, 0] - cu) ** 2 + (rim_params[q, 1] - cv) ** 2,
                    q,
                    best_d2,
                    best,
                    found,
                )
            reach = cutoff + half
            if found == size:
                reach = min(math.sqrt(best_d2[size - 1]) + 2.0 * half, reach)
            count = 0
            for q in range(rim_count):
                if (rim_params[q, 0] - cu) ** 2 + (rim_params[q, 1] - cv) ** 2 <= reach * reach:
                    candidates[count] = q
                    count += 1
            # Its pixels.
            for k in range(k0, k1):
                v = grid_origin[1] + k * pixel_size
                for j in range(j0, j1):
                    if not covered[k, j]:
                        continue
                    u = grid_origin[0] + j * pixel_size
                    red, green, blue = _parenchyma_rgb(u, v, keys)
                    found = 0
                    for e in range(count):
                        q = candidates[e]
                        found = _keep_nearest(
                            (rim_params[q, 0] - u) ** 2 + (rim_params[q, 1] - v) ** 2,
                            q,
                            best_d2,
                            best,
                            found,
                        )
                    nearest = math.sqrt(best_d2[0]) if found else np.inf
                    if nearest <= cutoff:
                        used = found
                        radius = cutoff
                        if found == size:
                            used = size - 1
                            radius = min(math.sqrt(best_d2[size - 1]), cutoff)
                        total = rim_r = rim_g = rim_b = 0.0
                        for n in range(used):
                            d = max(math.sqrt(best_d2[n]), tiny)
                            w = (max(radius - d, 0.0) / (radius * d)) ** 2
                            total += w
                            rim_r += w * rim_colours[best[n], 0]
                            rim_g += w * rim_colours[best[n], 1]
                            rim_b += w * rim_colours[best[n], 2]
                        if total <= 0.0:  # the nearest all at the radius: take the nearest
                            total = 1.0
                            rim_r = rim_colours[best[0], 0]
                            rim_g = rim_colours[best[0], 1]
                            rim_b = rim_colours[best[0], 2]
                        blend = math.exp(-((nearest / blend_width) ** 2))
                        scale = 1.0 / (255.0 * total)
                        red += blend * (rim_r * scale - red)
                        green += blend * (rim_g * scale - green)
                        blue += blend * (rim_b * scale - blue)
                    out[k, j, 0] = np.uint8(math.floor(red * 255.0 + 0.5))
                    out[k, j, 1] = np.uint8(math.floor(green * 255.0 + 0.5))
                    out[k, j, 2] = np.uint8(math.floor(blue * 255.0 + 0.5))


@njit(cache=True)
def _keep_nearest(d2: float, index: int, best_d2: np.ndarray, best: np.ndarray, found: int) -> int:
    """Insert (d2, index) into the ascending lists of the nearest so far, ``found`` of them
    (capacity len(best_d2)); returns the new count."""
    size = best_d2.shape[0]
    if found < size:
        slot = found
        found += 1
    elif d2 < best_d2[size - 1]:
        slot = size - 1
    else:
        return found
    while slot > 0 and best_d2[slot - 1] > d2:
        best_d2[slot] = best_d2[slot - 1]
        best[slot] = best[slot - 1]
        slot -= 1
    best_d2[slot] = d2
    best[slot] = index
    return found


@njit(cache=True)
def _point_triangle_distance2(
    px: float, py: float, ax: float, ay: float, bx: float, by: float, cx: float, cy: float
) -> float:
    """Squared distance from a point to a closed 2-D triangle (zero inside; any orientation,
    degenerate triangles as their edges)."""
    area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    if area2 != 0.0:
        c0 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
        c1 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
        c2 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
        if (c0 >= 0.0 and c1 >= 0.0 and c2 >= 0.0) or (c0 <= 0.0 and c1 <= 0.0 and c2 <= 0.0):
            return 0.0
    return min(
        _point_segment_distance2(px, py, ax, ay, bx, by),
        _point_segment_distance2(px, py, bx, by, cx, cy),
        _point_segment_distance2(px, py, cx, cy, ax, ay),
    )


@njit(cache=True)
def _point_segment_distance2(
    px: float, py: float, ax: float, ay: float, bx: float, by: float
) -> float:
    """Squared distance from a point to the segment a-b (a point if a == b)."""
    dx = bx - ax
    dy = by - ay
    length2 = dx * dx + dy * dy
    t = 0.0
    if length2 > 0.0:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / length2, 0.0), 1.0)
    ex = ax + t * dx - px
    ey = ay + t * dy - py
    return ex * ex + ey * ey


@njit(cache=True)
def _cover_pixels(
    corners: np.ndarray, origin: np.ndarray, pixel_size: float, radius: float, covered: np.ndarray
) -> None:
    """Mark the pixels whose centres lie within ``radius`` (m) of any triangle.

    corners: (T, 3, 2) m; origin: (2,) m, the centre of pixel (0, 0); covered: (rows, cols) bool,
    pixel (k, j) centred at origin + (j, k) pixel_size, set in place.
    """
    rows, cols = covered.shape
    r2 = radius * radius
    for t in range(corners.shape[0]):
        ax, ay = corners[t, 0, 0], corners[t, 0, 1]
        bx, by = corners[t, 1, 0], corners[t, 1, 1]
        cx, cy = corners[t, 2, 0], corners[t, 2, 1]
        j0 = max(0, math.ceil((min(ax, bx, cx) - radius - origin[0]) / pixel_size))
        j1 = min(cols - 1, math.floor((max(ax, bx, cx) + radius - origin[0]) / pixel_size))
        k0 = max(0, math.ceil((min(ay, by, cy) - radius - origin[1]) / pixel_size))
        k1 = min(rows - 1, math.floor((max(ay, by, cy) + radius - origin[1]) / pixel_size))
        for k in range(k0, k1 + 1):
            py = origin[1] + k * pixel_size
            for j in range(j0, j1 + 1):
                if covered[k, j]:
                    continue
                px = origin[0] + j * pixel_size
                if _point_triangle_distance2(px, py, ax, ay, bx, by, cx, cy) <= r2:
                    covered[k, j] = True


def _tile_pixel_counts(extents: np.ndarray, pixel_size: float, padding: int) -> np.ndarray:
    """(K, 2) int64 (cols, rows) of tiles with parameter extents (K, 2) m: pixel centres from the
    box's low corner to at least its high corner, plus ``padding`` each side."""
    core = np.ceil(extents / pixel_size - 1e-9).astype(np.int64) + 1
    return core + 2 * padding


def _pack_shelves(sizes: np.ndarray, width_limit: int) -> tuple[np.ndarray, tuple[int, int]]:
    """Shelf packing, tallest first: (K, 2) int64 top-left (x, y) of rectangles (K, 2)
    (width, height) in a strip ``width_limit`` wide, and the (width, height) used."""
    origins = np.zeros_like(sizes)
    x = y = shelf = used_width = 0
    for i in np.lexsort((-sizes[:, 0], -sizes[:, 1])):
        w, h = int(sizes[i, 0]), int(sizes[i, 1])
        if x > 0 and x + w > width_limit:
            y += shelf
            x = shelf = 0
        origins[i] = (x, y)
        x += w
        shelf = max(shelf, h)
        used_width = max(used_width, x)
    return origins, (used_width, y + shelf)


def _fit_atlas(
    extents: np.ndarray, used: np.ndarray, pixel_size: float, padding: int
) -> tuple[float, np.ndarray, np.ndarray, tuple[int, int]]:
    """Pixel size (raised if needed), (K, 2) tile pixel counts and origins, and the atlas
    (width, height), at most ``MAX_ATLAS_SIZE`` each, for the tiles flagged ``used``."""
    smallest = np.full((int(used.sum()), 2), 1 + 2 * padding)
    _, (w, h) = _pack_shelves(smallest, MAX_ATLAS_SIZE)
    if max(w, h) > MAX_ATLAS_SIZE:
        raise BuildError(
            f"tiles: {len(smallest)} tiles with padding {padding} px cannot fit in a "
            f"{MAX_ATLAS_SIZE} px atlas even at one pixel each; use fewer tiles or less padding"
        )
    for _ in range(200):
        counts = np.zeros((len(extents), 2), np.int64)
        counts[used] = _tile_pixel_counts(extents[used], pixel_size, padding)
        sizes = counts[used]
        area = float(np.prod(sizes, axis=1, dtype=np.float64).sum())
        limit = int(min(MAX_ATLAS_SIZE, max(sizes[:, 0].max(), math.ceil(math.sqrt(area)))))
        packed, (w, h) = _pack_shelves(sizes, limit)
        if h > MAX_ATLAS_SIZE and limit < MAX_ATLAS_SIZE:
            packed, (w, h) = _pack_shelves(sizes, MAX_ATLAS_SIZE)
        if max(w, h) <= MAX_ATLAS_SIZE:
            origins = np.zeros_like(counts)
            origins[used] = packed
            return pixel_size, counts, origins, (w, h)
        pixel_size *= max(1.02, max(w, h) / MAX_ATLAS_SIZE)
    raise BuildError(f"tiles: could not fit the tiles in a {MAX_ATLAS_SIZE} px atlas")


def _zero_tile_image(pixel_size: float, keys: np.ndarray) -> np.ndarray:
    """(16, 16, 3) uint8 parenchyma at ``pixel_size`` spacing, for a bake without tiles."""
    n = _ZERO_TILE_PIXELS
    rows, cols = np.mgrid[0:n, 0:n]
    points = pixel_size * np.stack([cols.ravel(), (n - 1 - rows).ravel()], axis=1)
    colour = np.empty((n * n, 3))
    _parenchyma_kernel(points.astype(np.float64), keys, colour)
    return np.rint(colour * 255.0).astype(np.uint8).reshape(n, n, 3)


# ---------------------------------------------------------------------------------------------
# Validation


def _real_array(value: object, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a C-contiguous float64 array of ``shape`` (None: any length), finite."""
    array = np.asarray(value)
    if array.dtype == np.bool_ or array.dtype.kind not in "fiu":
        raise BuildError(f"{name} must be a real-valued array, got dtype {array.dtype}")
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=False)
    ):
        expected = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise BuildError(f"{name} must have shape {expected}, got {array.shape}")
    array = np.ascontiguousarray(array, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(array))[0])
        raise BuildError(f"{name} must be finite, got {array[bad]} at index {bad}")
    return array


def _parameter_array(value: object, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """:func:`_real_array` of sweep parameters, m, each within +-``MAX_PARAMETER``."""
    array = _real_array(value, name, shape)
    if array.size and np.abs(array).max() > MAX_PARAMETER:
        raise BuildError(
            f"{name} must lie within +-{MAX_PARAMETER:g} m, got {np.abs(array).max():g} m"
        )
    return array


def _positive(value: object, name: str) -> float:
    """``value`` as a finite float > 0."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise BuildError(f"{name} must be a positive number of metres, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise BuildError(f"{name} must be a positive finite number of metres, got {value!r}")
    return float(value)


def _check_seed(seed: object) -> None:
    """A seed is a non-negative integer."""
    if not (_is_integer(seed) and seed >= 0):
        raise BuildError(f"seed must be a non-negative integer, got {seed!r}")


def _checked_tiles(tiles: object) -> list[CutTile]:
    """Validated tiles, arrays as C-contiguous float64 (params) and uint8 (colours)."""
    if isinstance(tiles, CutTile) or not isinstance(tiles, Sequence):
        raise BuildError(f"tiles must be a sequence of CutTile, got {type(tiles).__name__}")
    checked = []
    for i, tile in enumerate(tiles):
        if not isinstance(tile, CutTile):
            raise BuildError(f"tiles[{i}] must be a CutTile, got {type(tile).__name__}")
        corners = _parameter_array(tile.corner_params, f"tiles[{i}].corner_params", (None, 3, 2))
        rim = _parameter_array(tile.rim_params, f"tiles[{i}].rim_params", (None, 2))
        colours = np.asarray(tile.rim_colours)
        if colours.dtype != np.uint8:
            raise BuildError(f"tiles[{i}].rim_colours must be uint8, got {colours.dtype}")
        if colours.shape != (len(rim), 3):
            raise BuildError(
                f"tiles[{i}].rim_colours must have shape ({len(rim)}, 3) (one per rim point), "
                f"got {colours.shape}"
            )
        checked.append(CutTile(corners, rim, np.ascontiguousarray(colours)))
    return checked
