"""One global lattice of node sites, its neighbour table, and the pieces a cut leaves.

Every site is ``key * spacing + origin`` with an integer key (3,), so sites taken on different
calls (touched spheres, later frames, overlapping boxes) never duplicate: the same key gives the
same position bit for bit, and deduplicating by key is exact (algorithms.md Sect. 4.1).

The neighbour table has a fixed number K of slots per node, nearest first, -1 in the unused slots
at the end (algorithms.md Sect. 4.6): a cut edits it by local writes. With a swept surface,
a pair is dropped when its rest segment crosses the surface (the visibility criterion,
algorithms.md Sect. 4.5; crossing rule in :mod:`metacut.geometry.swept_surface`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from metacut.errors import SimulationError
from metacut.geometry.ray_parity import RayParity
from metacut.geometry.swept_surface import SweptSurface

#: Most lattice sites :func:`lattice_sites` examines in one box (spacing too small otherwise).
LATTICE_SITE_LIMIT = 50_000_000

#: Sites handed to the inside test at once.
_CHUNK_SITES = 1 << 20

InsideTest = Callable[[np.ndarray], np.ndarray]
"""(N, 3) float64 points, m -> (N,) bool inside."""

SegmentTest = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(L, 3) starts and (L, 3) ends, m -> (L,) bool: the segment is blocked."""


def lattice_sites(
    inside: InsideTest | tuple[np.ndarray, np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    spacing: float,
    *,
    origin: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The lattice sites in the box ``lower <= x <= upper`` that lie inside a closed surface.

    Args:
        inside: a test ``(N, 3) -> (N,) bool``, or a closed surface ``(vertices (V, 3) float64,
            faces (F, 3) int64)`` tested by ray parity (:class:`RayParity`).
        lower, upper: (3,) corners of the box, m.
        spacing: lattice spacing s, m.
        origin: (3,) lattice origin, m; (0, 0, 0) when None. Keep it, and s, fixed across a cut.

    Returns:
        keys (M, 3) int64 and positions (M, 3) float64 m, ``positions = keys * s + origin``,
        in increasing key order (x slowest).
    """
    lower = _vector("lower", lower)
    upper = _vector("upper", upper)
    origin = np.zeros(3) if origin is None else _vector("origin", origin)
    if not (isinstance(spacing, float | int | np.floating | np.integer) and spacing > 0.0):
        raise SimulationError(f"spacing must be a positive number of m, got {spacing!r}")
    if (upper < lower).any():
        raise SimulationError(f"upper {upper.tolist()} is below lower {lower.tolist()}")
    test = _inside_test(inside)
    spacing = float(spacing)
    key_lo = np.ceil((lower - origin) / spacing).astype(np.int64) - 1
    key_hi = np.floor((upper - origin) / spacing).astype(np.int64) + 1
    counts = key_hi - key_lo + 1
    if float(np.prod(counts.astype(np.float64))) > LATTICE_SITE_LIMIT:
        raise SimulationError(
            f"spacing {spacing!r} m gives {int(np.prod(counts.astype(np.float64)))} lattice sites "
            f"in the box {lower.tolist()}..{upper.tolist()} m, more than {LATTICE_SITE_LIMIT}: "
            "use a larger spacing or a smaller box"
        )
    plane = counts[1] * counts[2]
    grid_yz = np.stack(
        np.meshgrid(
            np.arange(key_lo[1], key_hi[1] + 1),
            np.arange(key_lo[2], key_hi[2] + 1),
            indexing="ij",
        ),
        axis=-1,
    ).reshape(-1, 2)
    slabs = max(1, _CHUNK_SITES // max(plane, 1))
    found_keys = []
    for x0 in range(int(key_lo[0]), int(key_hi[0]) + 1, slabs):
        xs = np.arange(x0, min(x0 + slabs, int(key_hi[0]) + 1), dtype=np.int64)
        keys = np.empty((len(xs) * plane, 3), dtype=np.int64)
        keys[:, 0] = np.repeat(xs, plane)
        keys[:, 1:] = np.tile(grid_yz, (len(xs), 1))
        positions = lattice_positions(keys, spacing, origin)
        keep = np.all((positions >= lower) & (positions <= upper), axis=1)
        keys, positions = keys[keep], positions[keep]
        if len(keys):
            found_keys.append(keys[np.asarray(test(positions), dtype=bool).reshape(-1)])
    keys = np.concatenate(found_keys) if found_keys else np.zeros((0, 3), dtype=np.int64)
    return keys, lattice_positions(keys, spacing, origin)


def lattice_positions(keys: np.ndarray, spacing: float, origin: np.ndarray) -> np.ndarray:
    """(M, 3) float64, m: the sites ``keys * spacing + origin`` of (M, 3) int64 keys."""
    return np.asarray(keys, dtype=np.int64).astype(np.float64) * float(spacing) + np.asarray(
        origin, dtype=np.float64
    )


def lattice_neighbors(
    positions: np.ndarray,
    radius: float,
    max_neighbors: int,
    *,
    blocked: SegmentTest | None = None,
) -> np.ndarray:
    """Each point's neighbours within ``radius`` (distance <= radius), nearest first, at most K.

    Args:
        positions: (M, 3) float64, m.
        radius: support radius, m.
        max_neighbors: K, slots per point.
        blocked: drops every pair whose segment it flags (tested once per unordered pair, so
            visibility is symmetric); e.g. ``surface.segments_cross``.

    Returns:
        (M, K) int64, -1 in unused slots at the end of a row. Ties in distance go to the lower
        index. The cap makes the relation one-sided where a point has more than K candidates.
    """
    positions = _points("positions", positions)
    if not (isinstance(radius, float | int | np.floating | np.integer) and radius > 0.0):
        raise SimulationError(f"radius must be a positive number of m, got {radius!r}")
    if (
        isinstance(max_neighbors, bool)
        or not isinstance(max_neighbors, int | np.integer)
        or max_neighbors < 1
    ):
        raise SimulationError(f"max_neighbors must be a positive integer, got {max_neighbors!r}")
    count = len(positions)
    table = np.full((count, int(max_neighbors)), -1, dtype=np.int64)
    if count < 2:
        return table
    pairs = cKDTree(positions).query_pairs(float(radius), output_type="ndarray").astype(np.int64)
    if blocked is not None and len(pairs):
        cut = np.asarray(blocked(positions[pairs[:, 0]], positions[pairs[:, 1]]), dtype=bool)
        pairs = pairs[~cut.reshape(-1)]
    if len(pairs) == 0:
        return table
    distance = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
    rows = np.concatenate([pairs[:, 0], pairs[:, 1]])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0]])
    distance = np.concatenate([distance, distance])
    order = np.lexsort((cols, distance, rows))
    rows, cols = rows[order], cols[order]
    starts = np.searchsorted(rows, np.arange(count))
    rank = np.arange(len(rows)) - starts[rows]
    keep = rank < max_neighbors
    table[rows[keep], rank[keep]] = cols[keep]
    return table


def lattice_neighbors_visible(
    positions: np.ndarray,
    radius: float,
    max_neighbors: int,
    surface: SweptSurface,
    *,
    triangle_range: range | None = None,
) -> np.ndarray:
    """:func:`lattice_neighbors` without the pairs whose segment crosses the swept surface.

    Args:
        positions: (M, 3) float64 rest positions, m (the surface's frame).
        radius, max_neighbors: as :func:`lattice_neighbors`.
        surface: the swept surface; ``triangle_range`` limits the triangles tested.
    """
    return lattice_neighbors(
        positions,
        radius,
        max_neighbors,
        blocked=lambda starts, ends: surface.segments_cross(
            starts, ends, triangle_range=triangle_range
        ),
    )


def neighbors_drop_crossing(
    positions: np.ndarray,
    neighbors: np.ndarray,
    surface: SweptSurface,
    *,
    triangle_range: range | None = None,
) -> np.ndarray:
    """A new (M, K) table without the slots whose segment crosses the surface; the kept
    neighbours stay in order and move to the front of their row (-1 after them).

    Args:
        positions: (M, 3) float64 rest positions, m.
        neighbors: (M, K) int64 table, -1 in unused slots.
        surface: the swept surface; ``triangle_range`` limits the triangles tested (this frame's
            triangles, for a per-frame update).
    """
    positions = _points("positions", positions)
    table = _table("neighbors", neighbors, len(positions))
    rows, slots = np.nonzero(table >= 0)
    cut = surface.segments_cross(
        positions[rows], positions[table[rows, slots]], triangle_range=triangle_range
    )
    kept = table.copy()
    kept[rows[cut], slots[cut]] = -1
    order = np.argsort(kept < 0, axis=1, kind="stable")
    return np.take_along_axis(kept, order, axis=1)


def neighbor_pairs(neighbors: np.ndarray) -> np.ndarray:
    """(L, 2) int64 unordered pairs i < j present in an (M, K) table (in either row), sorted."""
    table = np.asarray(neighbors, dtype=np.int64)
    rows, slots = np.nonzero(table >= 0)
    pairs = np.sort(np.stack([rows, table[rows, slots]], axis=1), axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    return np.unique(pairs, axis=0) if len(pairs) else np.zeros((0, 2), dtype=np.int64)


def connected_pieces(point_count: int, pairs: np.ndarray) -> tuple[np.ndarray, int]:
    """Connected components of the graph on ``point_count`` points with (L, 2) int64 links.

    Returns:
        labels (P,) int64 in 0..count-1 (an isolated point is a piece of its own) and count.
    """
    if isinstance(point_count, bool) or not isinstance(point_count, int | np.integer):
        raise SimulationError(f"point_count must be an integer >= 0, got {point_count!r}")
    if point_count < 0:
        raise SimulationError(f"point_count must be an integer >= 0, got {point_count!r}")
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= point_count):
        raise SimulationError(
            f"pairs must index points 0..{point_count - 1}, got indices "
            f"{int(pairs.min())}..{int(pairs.max())}"
        )
    if point_count == 0:
        return np.zeros(0, dtype=np.int64), 0
    graph = coo_matrix(
        (np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])),
        shape=(point_count, point_count),
    )
    count, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64), int(count)


def _inside_test(inside: InsideTest | tuple[np.ndarray, np.ndarray]) -> InsideTest:
    if callable(inside):
        return inside
    if isinstance(inside, tuple) and len(inside) == 2:
        vertices = np.asarray(inside[0], dtype=np.float64)
        faces = np.asarray(inside[1])
        if (
            vertices.ndim == 2
            and vertices.shape[1] == 3
            and faces.ndim == 2
            and faces.shape[1] == 3
            and len(faces)
            and np.issubdtype(faces.dtype, np.integer)
        ):
            return RayParity(vertices, faces.astype(np.int64)).contains
    raise SimulationError(
        "inside must be a function (N, 3) -> (N,) bool or a closed surface "
        f"(vertices (V, 3), faces (F, 3) int), got {type(inside).__name__}"
    )


def _vector(name: str, value: np.ndarray) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,) or not np.isfinite(array).all():
        raise SimulationError(f"{name} must be 3 finite numbers (m), got {value!r}")
    return array


def _points(name: str, value: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(value, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise SimulationError(
            f"{name} must be finite coordinates in m of shape (N, 3), got shape {array.shape}"
        )
    if not np.isfinite(array).all():
        raise SimulationError(
            f"{name} must be finite coordinates in m of shape (N, 3), got non-finite values"
        )
    return array


def _table(name: str, value: np.ndarray, count: int) -> np.ndarray:
    array = np.asarray(value)
    if (
        array.ndim != 2
        or len(array) != count
        or not np.issubdtype(array.dtype, np.integer)
        or (array.size and (array.min() < -1 or array.max() >= count))
    ):
        raise SimulationError(
            f"{name} must be an ({count}, K) integer table of point indices or -1, got shape "
            f"{array.shape} of {array.dtype}"
        )
    return array.astype(np.int64)
