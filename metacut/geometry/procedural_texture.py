"""Procedural liver-tissue colour texture: tileable, deterministic from a seed, numpy only.

Layers, all periodic over the image so that it tiles in both directions: parenchyma (value-noise
fBm between a dark and a light reddish brown, plus a fine grain), hepatic lobules (a Worley
cellular pattern: faint paler septa between cells, fading in and out, and a darker central vein
in each), faint vessels (thin lines along the zero set of smooth noise) and a soft diffuse
relief shading from a height field (no specular highlight). Intermediate images are float32.
"""

from __future__ import annotations

import numpy as np

from metacut.errors import BuildError

# sRGB colours, 0-255.
_PARENCHYMA_DARK = np.array([88.0, 28.0, 24.0], np.float32)
_PARENCHYMA_LIGHT = np.array([152.0, 62.0, 46.0], np.float32)
_SEPTUM = np.array([172.0, 96.0, 72.0], np.float32)
_CENTRAL_VEIN = np.array([80.0, 22.0, 26.0], np.float32)
_VESSEL = np.array([72.0, 24.0, 44.0], np.float32)

_LOBULES_PER_SIDE = 48  # lobule cells across the texture (the pattern ignores resolution)
_SEPTUM_WIDTH = 0.12  # in lobule widths
_VESSEL_LAYERS = ((3, 0.030, 0.40), (6, 0.022, 0.22))  # (noise lattice cells, width, opacity)


def procedural_tissue_texture(seed: int = 0, *, size: int = 1024) -> np.ndarray:
    """Liver parenchyma texture, (size, size, 3) uint8 sRGB, row 0 at the top; tiles seamlessly.

    Args:
        seed: seeds ``numpy.random.default_rng``; the same seed gives the same image.
        size: width and height in pixels, 16 to 8192.
    """
    if not (_is_integer(seed) and seed >= 0):
        raise BuildError(f"seed must be a non-negative integer, got {seed!r}")
    if not (_is_integer(size) and 16 <= size <= 8192):
        raise BuildError(f"size must be an integer from 16 to 8192 pixels, got {size!r}")
    rng = np.random.default_rng(seed)
    mottle = _fractal_noise(rng, size, 4, 5)
    grain = _fractal_noise(rng, size, 64, 2)
    first, second = _worley(rng, size, _LOBULES_PER_SIDE)
    fade = _smoothstep(0.5 + 0.5 * _fractal_noise(rng, size, 8, 3))  # septa come and go
    septum = np.exp(-(((second - first) / _SEPTUM_WIDTH) ** 2)) * (0.3 + 0.7 * fade)
    centre = np.exp(-((first / 0.13) ** 2))

    t = _smoothstep(0.5 + 0.2 * mottle + 0.06 * grain)[..., None]
    colour = (1.0 - t) * _PARENCHYMA_DARK + t * _PARENCHYMA_LIGHT
    colour = _blend(colour, _SEPTUM, 0.2 * septum)
    colour = _blend(colour, _CENTRAL_VEIN, 0.15 * centre)
    for cells, width, opacity in _VESSEL_LAYERS:
        line = np.exp(-((_fractal_noise(rng, size, cells, 4) / width) ** 2))
        colour = _blend(colour, _VESSEL, opacity * line)

    height = mottle + 0.4 * first  # lobules bulge a little
    colour *= _relief_shading(height, strength=0.3)[..., None]
    return np.clip(np.rint(colour), 0, 255).astype(np.uint8)


def _is_integer(value: object) -> bool:
    """True for an int or numpy integer, not a bool."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _blend(colour: np.ndarray, target: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Alpha-blend ``target`` (3,) over ``colour`` (H, W, 3) with per-pixel ``alpha`` (H, W)."""
    return colour + alpha[..., None] * (target - colour)


def _smoothstep(t: np.ndarray) -> np.ndarray:
    """3t^2 - 2t^3 on t clipped to [0, 1]."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _bspline_taps(size: int, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Cubic B-spline taps sampling a periodic lattice of ``cells`` values at ``size`` pixels.

    Returns:
        index: (4, size) int64 lattice indices. weight: (4, size) float32, summing to 1.
    """
    position = (np.arange(size) + 0.5) * cells / size
    base = np.floor(position).astype(np.int64)
    f = position - base
    weight = np.stack(
        [(1 - f) ** 3, 3 * f**3 - 6 * f**2 + 4, -3 * f**3 + 3 * f**2 + 3 * f + 1, f**3]
    )
    index = (base[None, :] + np.arange(-1, 3)[:, None]) % cells
    return index, (weight / 6.0).astype(np.float32)


def _fractal_noise(rng: np.random.Generator, size: int, cells: int, octaves: int) -> np.ndarray:
    """(size, size) float32 periodic value-noise fBm, zero mean, unit standard deviation.

    Octave k samples a (cells * 2^k)^2 lattice of uniform values with a separable cubic B-spline
    and has amplitude 0.5^k. (Elementwise sums rather than BLAS keep the result bit-exact.)
    """
    total = np.zeros((size, size), np.float32)
    for k in range(octaves):
        n = cells * 2**k
        lattice = rng.uniform(-1.0, 1.0, (n, n)).astype(np.float32) * np.float32(0.5**k)
        index, weight = _bspline_taps(size, n)
        rows = sum(weight[t][:, None] * lattice[index[t]] for t in range(4))  # (size, n)
        for t in range(4):
            total += np.take(rows, index[t], axis=1) * weight[t][None, :]
    total -= total.mean()
    total /= total.std()
    return total


def _worley(rng: np.random.Generator, size: int, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Periodic cellular noise: (size, size) distances to the nearest and second-nearest of one
    jittered feature point per cell, in cell widths."""
    jitter = rng.uniform(0.1, 0.9, (2, cells, cells)).astype(np.float32)
    position = (np.arange(size) + 0.5) * cells / size
    cell = np.floor(position).astype(np.int64)
    position = position.astype(np.float32)
    first = np.full((size, size), np.inf, np.float32)
    second = np.full((size, size), np.inf, np.float32)
    for dy in (-1, 0, 1):
        row_offset = (cell + dy - position)[:, None]
        jitter_y, jitter_x = jitter[0][(cell + dy) % cells], jitter[1][(cell + dy) % cells]
        for dx in (-1, 0, 1):
            col_offset = (cell + dx - position)[None, :]
            # np.take keeps C order (fancy indexing on axis 1 would give slow Fortran order).
            squared = np.take(jitter_y, (cell + dx) % cells, axis=1)
            squared += row_offset
            np.square(squared, out=squared)
            across = np.take(jitter_x, (cell + dx) % cells, axis=1)
            across += col_offset
            np.square(across, out=across)
            squared += across
            np.maximum(first, squared, out=across)
            np.minimum(second, across, out=second)
            np.minimum(first, squared, out=first)
    return np.sqrt(first), np.sqrt(second)


def _relief_shading(height: np.ndarray, *, strength: float) -> np.ndarray:
    """(H, W) diffuse factor around 1 from a periodic height field lit from the upper left."""
    d_row = np.roll(height, -1, axis=0) - np.roll(height, 1, axis=0)
    d_col = np.roll(height, -1, axis=1) - np.roll(height, 1, axis=1)
    scale = strength / max(np.hypot(d_row, d_col).std(), 1e-12)
    # Normal (-dh/dcol, -dh/drow, 1) against a light towards (left, up, out) = (-1, -1, 2)/sqrt 6.
    n_dot_l = (scale * d_col + scale * d_row + 2.0) / np.sqrt(
        6.0 * (1.0 + scale**2 * (d_col**2 + d_row**2))
    )
    return 0.85 + 0.15 * n_dot_l * np.sqrt(6.0) / 2.0
