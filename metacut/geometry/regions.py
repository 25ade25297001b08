"""Regions of space that hold material (pins): an axis-aligned box and a union of balls.

Each region answers which points lie in it and how much of each segment does (a link that
crosses a held region's boundary is rigid over its held part; ``Simulation.pin``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from metacut.errors import SimulationError

#: Samples per segment for the held fraction of a link (midpoint rule: error <= 1/64).
SEGMENT_SAMPLES = 32


def _finite_array(name: str, value: Sequence[float] | np.ndarray, shape: tuple) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    expected = tuple(array.shape[i] if size is None else size for i, size in enumerate(shape))
    if array.ndim != len(shape) or array.shape != expected or not np.isfinite(array).all():
        wanted = "x".join("N" if size is None else str(size) for size in shape)
        raise SimulationError(f"{name} must be finite numbers of shape ({wanted}), got {value!r}")
    return array


@dataclass(frozen=True)
class Box:
    """Axis-aligned box, m: ``lower`` and ``upper`` corners (3,)."""

    lower: Sequence[float]
    upper: Sequence[float]

    def __post_init__(self) -> None:
        lower = _finite_array("Box lower", self.lower, (3,))
        upper = _finite_array("Box upper", self.upper, (3,))
        if (upper < lower).any():
            raise SimulationError(f"Box upper {upper.tolist()} is below lower {lower.tolist()}")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    def __str__(self) -> str:
        return f"box {self.lower.tolist()}..{self.upper.tolist()} m"

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: points (N, 3) inside or on the box."""
        return np.all((points >= self.lower) & (points <= self.upper), axis=1)


@dataclass(frozen=True, eq=False)
class Balls:
    """Union of balls, m: ``centres`` (N, 3) and ``radii`` (N,) (e.g. the spheres of a
    ligament's attachment)."""

    centres: Sequence[Sequence[float]] | np.ndarray
    radii: Sequence[float] | np.ndarray

    def __post_init__(self) -> None:
        centres = _finite_array("Balls centres", self.centres, (None, 3))
        radii = _finite_array("Balls radii", self.radii, (None,))
        if len(radii) != len(centres) or len(radii) == 0 or (radii <= 0.0).any():
            raise SimulationError(
                f"Balls needs as many radii > 0 m as centres, and at least one; got "
                f"{len(centres)} centres and {len(radii)} radii (smallest "
                f"{radii.min() if len(radii) else None})"
            )
        object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "radii", radii)
        object.__setattr__(self, "_tree", cKDTree(centres))

    def __str__(self) -> str:
        low, high = self.centres.min(axis=0).round(4), self.centres.max(axis=0).round(4)
        return (
            f"{len(self.radii)} balls (radii {self.radii.min():.4g}..{self.radii.max():.4g} m, "
            f"centres in {low.tolist()}..{high.tolist()} m)"
        )

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: points (N, 3) inside or on any ball."""
        pairs = self._tree.sparse_distance_matrix(
            cKDTree(points), float(self.radii.max()), output_type="coo_matrix"
        )
        inside = np.zeros(len(points), dtype=bool)
        inside[pairs.col[pairs.data <= self.radii[pairs.row]]] = True
        return inside


def held_fractions(region: Box | Balls, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(N,) fraction of each segment ``starts[i]``-``ends[i]`` (N, 3), m, that lies in
    ``region`` (midpoint rule over :data:`SEGMENT_SAMPLES` samples)."""
    t = (np.arange(SEGMENT_SAMPLES) + 0.5) / SEGMENT_SAMPLES
    samples = starts[:, None, :] + (ends - starts)[:, None, :] * t[None, :, None]
    inside = region.contains(samples.reshape(-1, 3)).reshape(len(starts), SEGMENT_SAMPLES)
    return inside.mean(axis=1)
