"""Procedural liver-tissue colour texture: tileable, deterministic from a seed, numpy only.

Layers, all periodic over the image so it tiles in both directions:
parenchyma (multi-octave value noise between a dark and a light reddish brown), hepatic lobules
(a Worley cellular pattern: paler septa between cells, a darker spot at each centre), faint
vessels (thin lines along the zero set of smooth noise), and a soft diffuse relief shading
from a height field (no specular highlight).
"""

from __future__ import annotations

import numpy as np

from metacut.errors import BuildError

# sRGB colours, 0-255.
_PARENCHYMA_DARK = np.array([92.0, 30.0, 24.0], np.float32)
_PARENCHYMA_LIGHT = np.array([150.0, 62.0, 44.0], np.float32)
_SEPTUM = np.array([176.0, 98.0, 70.0], np.float32)
_CENTRAL_VEIN = np.array([78.0, 20.0, 24.0], np.float32)
_VESSEL = np.array([70.0, 24.0, 42.0], np.float32)

_LOBULES_PER_SIDE = 48  # lobule cells across the texture (independent of resolution)
_NOISE_BASE_CELLS = 4  # lattice cells of the coarsest noise octave
_NOISE_OCTAVES = 6
_VESSEL_LAYERS = ((3, 0.035, 0.45), (7, 0.025, 0.25))  # (lattice cells, width, opacity)


def procedural_tissue_texture(seed: int = 0, *, size: int = 1024) -> np.ndarray:
    """Liver parenchyma texture, (size, size, 3) uint8 sRGB, row 0 at the top; tiles seamlessly.

    Args:
        seed: seeds ``numpy.random.default_rng``; the same seed gives the same image.
        size: width and height in pixels, 16 to 8192.
    """
    if not 16 <= size <= 8192:
        raise BuildError(f"size must be an integer from 16 to 8192 pixels, got {size!r}")
    rng = np.random.default_rng(seed)
    mottle = _fractal_noise(rng, size, _NOISE_BASE_CELLS, _NOISE_OCTAVES)
    first, second = _worley(rng, size, _LOBULES_PER_SIDE)
    septum = np.exp(-(((second - first) / 0.08) ** 2))
    centre = np.exp(-((first / 0.16) ** 2))

    t = _smoothstep(0.5 + 0.22 * mottle)[..., None]
    colour = (1.0 - t) * _PARENCHYMA_DARK + t * _PARENCHYMA_LIGHT
    colour = _blend(colour, _SEPTUM, 0.35 * septum)
    colour = _blend(colour, _CENTRAL_VEIN, 0.30 * centre)
    for cells, width, opacity in _VESSEL_LAYERS:
        warp = _fractal_noise(rng, size, cells, 3)
        line = np.exp(-(((_fractal_noise(rng, size, cells, 3) + 0.15 * warp) / width) ** 2))
        colour = _blend(colour, _VESSEL, opacity * line)

    height = 0.6 * mottle - 0.8 * septum + 0.4 * first
    colour *= _relief_shading(height, strength=0.9)[..., None]
    return np.clip(np.rint(colour), 0, 255).astype(np.uint8)


def _blend(colour: np.ndarray, target: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Alpha-blend ``target`` (3,) over ``colour`` (H, W, 3) with per-pixel ``alpha`` (H, W)."""
    return colour + alpha[..., None] * (target - colour)


def _smoothstep(t: np.ndarray) -> np.ndarray:
    """3t^2 - 2t^3 on t clipped to [0, 1]."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _periodic_bspline_weights(size: int, cells: int) -> np.ndarray:
    """(size, cells) cubic B-spline weights sampling a periodic lattice of ``cells`` values."""
    position = (np.arange(size) + 0.5) * cells / size
    base = np.floor(position).astype(np.int64)
    f = position - base
    weights = np.stack(
        [(1 - f) ** 3, 3 * f**3 - 6 * f**2 + 4, -3 * f**3 + 3 * f**2 + 3 * f + 1, f**3], axis=1
    )
    matrix = np.zeros((size, cells), np.float32)
    rows = np.repeat(np.arange(size), 4)
    cols = ((base[:, None] + np.arange(-1, 3)) % cells).ravel()
    np.add.at(matrix, (rows, cols), weights.ravel() / 6.0)
    return matrix


def _fractal_noise(rng: np.random.Generator, size: int, cells: int, octaves: int) -> np.ndarray:
    """(size, size) periodic value-noise fBm, zero mean, unit standard deviation.

    Octave k samples a (cells * 2^k)^2 lattice of uniform values with a cubic B-spline (the
    separable product W G W^T) and has amplitude 0.5^k.
    """
    total = np.zeros((size, size), np.float32)
    for k in range(octaves):
        n = cells * 2**k
        w = _periodic_bspline_weights(size, n)
        lattice = rng.uniform(-1.0, 1.0, (n, n)).astype(np.float32)
        total += w @ (np.float32(0.5**k) * lattice) @ w.T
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
