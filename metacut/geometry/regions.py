"""Regions of an organ that pins hold and loads act on: an axis-aligned box, a union of balls
and a spot on the surface.

Each region answers which points lie in it (:meth:`contains`), how much of each segment does
(:func:`held_fractions`) and how much of each sphere's material (:func:`held_material`); the
model layer turns these into what a pin holds (``metacut.model.pin_hold``).
"""

from __future__ import annotations

from collections.abc import Generator, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from metacut.errors import SimulationError

#: Samples per segment for the held fraction of a link (midpoint rule: error <= 1/64).
SEGMENT_SAMPLES = 32

#: Grid spacing of :func:`held_material` in smallest sphere radii.
HELD_GRID_RADII = 1.0 / 16.0

#: Most grid samples :func:`held_material` takes (the spacing grows beyond).
HELD_GRID_SAMPLES = 400_000


def _finite_array(name: str, value: Sequence[float] | np.ndarray, shape: tuple) -> np.ndarray:
    wanted = "x".join("N" if size is None else str(size) for size in shape)
    message = f"{name} must be finite numbers of shape ({wanted}), got {value!r}"
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SimulationError(message) from None
    if array.ndim != len(shape) or not np.isfinite(array).all():
        raise SimulationError(message)
    if any(size is not None and array.shape[i] != size for i, size in enumerate(shape)):
        raise SimulationError(message)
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

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,) lowest and (3,) highest corner of a box around the region, m."""
        return self.lower, self.upper

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: points (N, 3) inside or on the box."""
        return np.all((points >= self.lower) & (points <= self.upper), axis=1)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) m from points (N, 3) to the box (0 inside)."""
        gap = np.maximum(self.lower - points, 0.0) + np.maximum(points - self.upper, 0.0)
        return np.sqrt(np.einsum("ij,ij->i", gap, gap))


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

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,) lowest and (3,) highest corner of a box around the region, m."""
        return (
            (self.centres - self.radii[:, None]).min(axis=0),
            (self.centres + self.radii[:, None]).max(axis=0),
        )

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: points (N, 3) inside or on any ball."""
        if len(self.radii) <= 8:
            inside = np.zeros(len(points), dtype=bool)
            for centre, radius in zip(self.centres, self.radii, strict=True):
                offset = points - centre
                inside |= np.einsum("ij,ij->i", offset, offset) <= radius * radius
            return inside
        pairs = self._tree.sparse_distance_matrix(
            cKDTree(points), float(self.radii.max()), output_type="coo_matrix"
        )
        inside = np.zeros(len(points), dtype=bool)
        inside[pairs.col[pairs.data <= self.radii[pairs.row]]] = True
        return inside

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) m from points (N, 3) to the union of balls (0 inside)."""
        distance = np.full(len(points), np.inf)
        for centre, radius in zip(self.centres, self.radii, strict=True):
            offset = points - centre
            gap = np.sqrt(np.einsum("ij,ij->i", offset, offset)) - radius
            np.minimum(distance, np.maximum(gap, 0.0), out=distance)
        return distance


@dataclass(frozen=True, eq=False)
class SurfaceSpot:
    """A spot picked on the organ's surface: the surface vertices within ``radius`` (m) of
    ``center`` (3,) m, and the material within that distance under them.

    A pin holds the spot's material like a ball's (a ligament's attachment); a load on a spot
    is a traction, spread over its surface vertices by area (``Simulation.add_load``). The
    distance is straight-line: a spot wider than a thin part reaches its far side too.
    """

    center: Sequence[float]
    radius: float

    def __post_init__(self) -> None:
        center = _finite_array("SurfaceSpot center", self.center, (3,))
        radius = self.radius
        if isinstance(radius, bool) or not isinstance(
            radius, (int, float, np.integer, np.floating)
        ):
            raise SimulationError(f"SurfaceSpot radius must be a number of m, got {radius!r}")
        if not (np.isfinite(radius) and radius > 0.0):
            raise SimulationError(
                f"SurfaceSpot radius must be a finite value > 0 m, got {radius!r}"
            )
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "radius", float(radius))
        object.__setattr__(self, "_ball", Balls(center[None, :], [float(radius)]))

    def __str__(self) -> str:
        return f"surface spot of radius {self.radius:.4g} m at {self.center.round(4).tolist()} m"

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,) lowest and (3,) highest corner of a box around the region, m."""
        return self._ball.bounds()

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: points (N, 3) within ``radius`` of the centre."""
        return self._ball.contains(points)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) m from points (N, 3) to the spot's ball (0 inside)."""
        return self._ball.distance(points)


Region = Box | Balls | SurfaceSpot
"""What a pin can hold and a load can act on."""

REGION_TYPES = (Box, Balls, SurfaceSpot)


def held_material(
    region: Region, centres: np.ndarray, radii: np.ndarray, cache: dict | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The spheres' material inside ``region``, sphere by sphere (:func:`held_material_stages`
    at once)."""
    stages = held_material_stages(region, centres, radii, cache)
    while True:
        try:
            next(stages)
        except StopIteration as done:
            return done.value


def held_material_stages(
    region: Region, centres: np.ndarray, radii: np.ndarray, cache: dict | None = None
) -> Generator[None, None, tuple[np.ndarray, np.ndarray]]:
    """The spheres' material inside ``region``, sphere by sphere, in stages (the generator
    yields after the samples' owners and after their test against the region, and returns
    the result).

    The material is the union of the balls, split between them by their power cells (the
    partition that gives the spheres their masses, ``metacut.geometry.sphere_mass``): a grid
    over the part of the region the balls reach, of spacing ``HELD_GRID_RADII`` times the
    smallest radius of those balls (coarser where that would exceed ``HELD_GRID_SAMPLES``
    samples), each sample given to the ball of least power distance if it lies in that ball.
    The result depends only on the balls that reach the region's bounds.

    Args:
        region: the region.
        centres: (S, 3) float64 ball centres, m.
        radii: (S,) float64 ball radii, m.
        cache: a dict to keep the result in, per region: a later call with the same balls
            near the region (a cut far from it) returns it without sampling again.

    Returns:
        volumes: (S,) float64 m^3 of each sphere's material inside the region.
        centroids: (S, 3) float64 its centroid, m (the ball's centre where there is none).
    """
    volumes = np.zeros(len(radii))
    centroids = np.array(centres, dtype=np.float64)
    lower, upper = region.bounds()
    near = np.flatnonzero(
        np.all((centres + radii[:, None] >= lower) & (centres - radii[:, None] <= upper), axis=1)
    )
    if near.size == 0:
        return volumes, centroids
    lower = np.maximum(lower, (centres[near] - radii[near, None]).min(axis=0))
    upper = np.minimum(upper, (centres[near] + radii[near, None]).max(axis=0))
    if np.any(upper <= lower):
        return volumes, centroids
    extent = upper - lower
    spacing = max(
        HELD_GRID_RADII * float(radii[near].min()),
        float(np.prod(extent) / HELD_GRID_SAMPLES) ** (1.0 / 3.0),
    )
    shape = np.array([max(1, round(extent[k] / spacing)) for k in range(3)], dtype=np.int64)
    key = (centres[near].tobytes(), radii[near].tobytes())
    known = None if cache is None else cache.get(id(region))
    if known is not None and known[0] is region and known[1] == key:
        volumes[near], centroids[near] = known[2]
        return volumes, centroids
    cell_owner = np.full(int(np.prod(shape)), -1, dtype=np.int64)
    _ball_owners(
        np.ascontiguousarray(lower),
        spacing,
        shape,
        np.ascontiguousarray(centres[near], dtype=np.float64),
        np.ascontiguousarray(radii[near], dtype=np.float64),
        cell_owner,
    )
    yield
    cells = np.flatnonzero(cell_owner >= 0)
    index = np.stack(np.unravel_index(cells, tuple(shape)), axis=1)
    grid = lower + spacing * (index + 0.5)
    inside = region.contains(grid)
    yield
    grid, owner = grid[inside], near[cell_owner[cells[inside]]]
    counts = np.bincount(owner, minlength=len(radii))
    volumes = counts * spacing**3
    held = counts > 0
    for axis in range(3):
        sums = np.bincount(owner, weights=grid[:, axis], minlength=len(radii))
        centroids[held, axis] = sums[held] / counts[held]
    if cache is not None:
        cache[id(region)] = (region, key, (volumes[near], centroids[near]))
    return volumes, centroids


@njit(cache=True)
def _ball_owners(lower, spacing, shape, centres, radii, owner):
    """Owner of each sample ``lower + spacing (index + 1/2)`` of a regular grid (``lower``
    (3,), m; ``spacing``, m; ``shape`` (3,) int64 samples per axis; flat C order in
    ``owner``): among the balls that contain it, the one of least power distance
    ``|p - c|^2 - r^2``, the earliest on ties; -1 in none.

    The ball of least power distance over all balls owns a sample inside any ball (its power
    distance is then negative, so the sample is inside it too): scattering each ball over the
    samples in its bounds gives the power-cell owner without visiting every pair.
    """
    best = np.full(owner.shape[0], np.inf)
    for b in range(centres.shape[0]):
        r = radii[b]
        low = np.empty(3, dtype=np.int64)
        high = np.empty(3, dtype=np.int64)
        for k in range(3):
            low[k] = max(0, int(np.floor((centres[b, k] - r - lower[k]) / spacing - 0.5)))
            high[k] = min(
                shape[k] - 1, int(np.ceil((centres[b, k] + r - lower[k]) / spacing - 0.5))
            )
        for i in range(low[0], high[0] + 1):
            dx = lower[0] + spacing * (i + 0.5) - centres[b, 0]
            for j in range(low[1], high[1] + 1):
                dy = lower[1] + spacing * (j + 0.5) - centres[b, 1]
                row = (i * shape[1] + j) * shape[2]
                for k in range(low[2], high[2] + 1):
                    dz = lower[2] + spacing * (k + 0.5) - centres[b, 2]
                    power = dx * dx + dy * dy + dz * dz - r * r
                    if power <= 0.0 and power < best[row + k]:
                        best[row + k] = power
                        owner[row + k] = b


def held_fractions(region: Region, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(N,) fraction of each segment ``starts[i]``-``ends[i]`` (N, 3), m, that lies in
    ``region`` (midpoint rule over :data:`SEGMENT_SAMPLES` samples)."""
    t = (np.arange(SEGMENT_SAMPLES) + 0.5) / SEGMENT_SAMPLES
    samples = starts[:, None, :] + (ends - starts)[:, None, :] * t[None, :, None]
    inside = region.contains(samples.reshape(-1, 3)).reshape(len(starts), SEGMENT_SAMPLES)
    return inside.mean(axis=1)
