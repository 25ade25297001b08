"""The blade's swept surface in rest (material) coordinates: a growing set of triangles with a hash
grid, and the segment-crossing and distance queries that cutting asks of it.

Each frame the simulation maps B + 1 samples of the straight blade into rest coordinates; the
ribbon between the previous and the current polyline is appended as B quads, quad b split along
its diagonal ``previous[b] - current[b + 1]`` into the triangles
``(previous[b], previous[b + 1], current[b + 1])`` and ``(previous[b], current[b + 1], current[b])``.
Both have the normal ``~ blade x motion``; its side is the triangle's *front*. A triangle whose
area is at most ``CROSS_TOLERANCE`` times its longest edge squared (zero motion, a pivot at one
end) is not stored by :meth:`SweptSurface.append_ribbon` and is skipped by every query.

Crossing rule (:func:`segment_crosses_triangle`), for the segment p -> q and one triangle:

1. *Sides.* d = signed distance of an endpoint to the triangle's plane; an endpoint is *behind*
   if ``d < -tol`` and in *front* otherwise, ``tol = CROSS_TOLERANCE * (longest edge + |q - p|)``:
   a point on the plane (within tol) belongs to the front. The segment can cross only if one
   endpoint is behind and the other in front, and the line meets the plane no further than
   ``CROSS_BEYOND * |q - p|`` past the front endpoint (it can lie past it only when that
   endpoint is within tol behind the plane).
2. *Closed triangle, watertight.* The line through p and q passes through the closed triangle
   (edges and vertices included): the three volumes ``(q - p) . ((u - p) x (v - p))`` over its
   edges (u, v) are all >= 0 or all <= 0, not all 0. Two triangles sharing an edge compute that
   edge's volume with the opposite sign bit for bit, so no line slips between them.

So a segment that only touches the surface at an endpoint crosses it when it comes from behind
and not when it comes from the front, and a node lying on a cut stays linked to the front side
only: a through-cut separates every node, those on the cut included, into two sides (exactly
on a planar cut; on a curved one a node within rounding of the surface may see the triangles
around it differently). A segment lying in the plane never crosses. The endpoints are taken in
lexicographic order, so p -> q and q -> p give the same answer bit for bit. The rule depends
only on the segment and one triangle; the grid finds the same triangles as a loop over all of
them (tested).

Grid: a uniform grid of cubic cells, cell size chosen from the triangles (the median longest
edge of the first stored ribbon, a few mm for a scalpel) unless given; cells are hashed into a
power-of-two table of chains (flat int64 arrays, :class:`SweptGrid`). Triangles are entered into
every cell their bounding box overlaps, newest first in every chain, so a query restricted to the
triangles of the current frame stops at the first older entry. A triangle spanning more than
``LARGE_TRIANGLE_CELLS`` cells (a blade that jumped) is listed apart and tested by every query.
Appends extend the chains; the table is rebuilt only when it doubles, or with a larger cell when
large triangles become common. A segment whose box spans more cells than it has triangles to
test loops over them directly; a distance query searches rings of cells outwards from its point
and loops over the triangles not yet seen once it has visited half as many cells as there are
triangles (so it costs at most about a loop over all of them).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import get_num_threads, njit, prange

from metacut.errors import SimulationError

#: Relative tolerance of the crossing rule (module docstring) and of degenerate triangles.
CROSS_TOLERANCE = 1e-12

#: How far past its front endpoint, in segment lengths, a segment's line may meet a plane it
#: touches within tolerance (module docstring, rule 1); bounds the grid's search box.
CROSS_BEYOND = 1e-6

#: A triangle whose bounding box spans more cells than this goes on the grid's list of large
#: triangles, which every query tests directly.
LARGE_TRIANGLE_CELLS = 64

#: When more than this fraction of the triangles (and at least ``LARGE_REBUILD_MIN``) are large,
#: the grid is rebuilt with the cell set to the 90th percentile of the longest edges.
LARGE_REBUILD_FRACTION = 1.0 / 8.0
LARGE_REBUILD_MIN = 64

#: Queries of at least this many segments or points run on threads (``*_parallel`` kernels);
#: smaller ones run serially, as a thread launch costs more than they do (about 30 ms on a
#: loaded 2-core machine, against 1.5 ms for 20k segments and one frame's triangles).
PARALLEL_MIN = 32_768

_KEY_MASK = (1 << 21) - 1
_MIN_BUCKETS = 64
_CELL_LIMIT = 1e15


class SweptGrid(NamedTuple):
    """Hash grid over the triangles' bounding boxes, as flat arrays for numba kernels.

    Entry e files triangle ``entry_triangle[e]`` under the cell packed as ``entry_cell[e]``;
    each bucket's chain starts at ``bucket_heads[h]`` and follows ``entry_next`` to -1, newest
    triangle first. Triangles too large for the cells are listed apart.
    """

    cell_size: float
    """Edge of a cubic cell, m (0.0 while the surface is empty)."""
    bucket_heads: np.ndarray
    """(H,) int64, H a power of two: first entry of each bucket's chain, -1 if empty."""
    entry_next: np.ndarray
    """(E,) int64: next entry in the chain, -1 at its end (E >= entries in use)."""
    entry_triangle: np.ndarray
    """(E,) int64: the triangle of each entry."""
    entry_cell: np.ndarray
    """(E,) int64: the packed cell key of each entry (filters hash collisions)."""
    large_triangles: np.ndarray
    """(L,) int64, ascending: triangles spanning more than ``LARGE_TRIANGLE_CELLS`` cells."""


class SweptSurface:
    """The triangles swept by a blade, in rest coordinates, with their stroke ids and a hash grid.

    Storage doubles when full, so appending a ribbon each frame reallocates O(log T) times in all.

    Args:
        capacity: triangles to reserve at first (keyword-only).
        cell_size: grid cell edge, m; chosen from the first stored ribbon when None.
    """

    def __init__(self, *, capacity: int = 64, cell_size: float | None = None) -> None:
        if not isinstance(capacity, int | np.integer) or capacity < 1:
            raise SimulationError(f"capacity must be a positive integer, got {capacity!r}")
        if cell_size is not None and not (
            isinstance(cell_size, float | int | np.floating | np.integer)
            and np.isfinite(cell_size)
            and cell_size > 0.0
        ):
            raise SimulationError(f"cell_size must be a positive number of m, got {cell_size!r}")
        self._triangles = np.zeros((int(capacity), 3, 3), dtype=np.float64)
        self._strokes = np.zeros(int(capacity), dtype=np.int64)
        self._count = 0
        self._cell_size = 0.0 if cell_size is None else float(cell_size)
        self._cell_fixed = cell_size is not None
        self._heads = np.full(_MIN_BUCKETS, -1, dtype=np.int64)
        self._entry_next = np.zeros(4 * int(capacity), dtype=np.int64)
        self._entry_triangle = np.zeros(4 * int(capacity), dtype=np.int64)
        self._entry_cell = np.zeros(4 * int(capacity), dtype=np.int64)
        self._entry_count = 0
        self._large = np.zeros(16, dtype=np.int64)
        self._large_count = 0

    # -- read access ---------------------------------------------------------------------------

    @property
    def triangle_count(self) -> int:
        """Number of stored triangles T."""
        return self._count

    @property
    def capacity(self) -> int:
        """Triangles the storage holds before it next doubles."""
        return len(self._triangles)

    @property
    def triangles(self) -> np.ndarray:
        """(T, 3, 3) float64, m: corner k of triangle t is ``triangles[t, k]`` (read-only view)."""
        view = self._triangles[: self._count]
        view.flags.writeable = False
        return view

    @property
    def triangle_strokes(self) -> np.ndarray:
        """(T,) int64: the stroke each triangle was swept in (read-only view)."""
        view = self._strokes[: self._count]
        view.flags.writeable = False
        return view

    @property
    def cell_size(self) -> float:
        """Grid cell edge, m (0.0 until the first triangle when not given)."""
        return self._cell_size

    @property
    def grid(self) -> SweptGrid:
        """The hash grid's arrays (for kernels such as :func:`segments_cross`)."""
        return SweptGrid(
            self._cell_size,
            self._heads,
            self._entry_next,
            self._entry_triangle,
            self._entry_cell,
            self._large[: self._large_count],
        )

    # -- appending -----------------------------------------------------------------------------

    def append_ribbon(self, previous: np.ndarray, current: np.ndarray, stroke: int) -> range:
        """Append the ribbon between two rest polylines of the blade as up to 2 B triangles.

        Args:
            previous: (B + 1, 3) float64, m: the blade samples in rest coordinates last frame.
            current: (B + 1, 3) float64, m: the same samples this frame (same order).
            stroke: id stored with each new triangle.

        Returns:
            the indices of the new triangles (empty when the blade did not move); degenerate
            triangles are dropped, so the range may hold fewer than 2 B.
        """
        previous = _coordinates("previous", previous, (None, 3))
        current = _coordinates("current", current, (None, 3))
        if len(previous) < 2 or current.shape != previous.shape:
            raise SimulationError(
                "previous and current must both be (B + 1, 3) blade polylines with B >= 1, got "
                f"shapes {previous.shape} and {current.shape}"
            )
        first = np.stack([previous[:-1], previous[1:], current[1:]], axis=1)
        second = np.stack([previous[:-1], current[1:], current[:-1]], axis=1)
        ribbon = np.stack([first, second], axis=1).reshape(-1, 3, 3)
        ribbon = ribbon[~triangles_degenerate(ribbon)]
        return self._append(ribbon, np.full(len(ribbon), _stroke_id(stroke), dtype=np.int64))

    def append_triangles(self, triangles: np.ndarray, strokes: np.ndarray | int) -> range:
        """Append triangles as given (degenerate ones kept, and skipped by the queries).

        Args:
            triangles: (N, 3, 3) float64, m.
            strokes: (N,) int64 stroke ids, or one id for all.
        """
        triangles = _coordinates("triangles", triangles, (None, 3, 3))
        if np.ndim(strokes) == 0:
            strokes = np.full(len(triangles), _stroke_id(strokes), dtype=np.int64)
        strokes = np.asarray(strokes)
        if strokes.shape != (len(triangles),) or not np.issubdtype(strokes.dtype, np.integer):
            raise SimulationError(
                f"strokes must be {len(triangles)} integers (one per triangle), got "
                f"shape {strokes.shape} of {strokes.dtype}"
            )
        return self._append(triangles, strokes.astype(np.int64))

    def truncate(self, count: int) -> None:
        """Drop the triangles from index ``count`` on (a failed frame's ribbon)."""
        if not 0 <= count <= self._count:
            raise SimulationError(f"cannot truncate {self._count} triangles to {count}")
        if count < self._count:
            self._count = count
            self._rebuild_grid()

    def _append(self, triangles: np.ndarray, strokes: np.ndarray) -> range:
        first, count = self._count, len(triangles)
        if count == 0:
            return range(first, first)
        needed = first + count
        if needed > len(self._triangles):
            capacity = len(self._triangles)
            while capacity < needed:
                capacity *= 2
            self._triangles = _grown(self._triangles, capacity)
            self._strokes = _grown(self._strokes, capacity)
        self._triangles[first:needed] = triangles
        self._strokes[first:needed] = strokes
        self._count = needed
        if self._cell_size == 0.0:
            self._cell_size = max(float(np.median(triangles_longest_edge(triangles))), 1e-9)
            self._rebuild_grid()
        else:
            self._extend_grid(first, needed)
        if not self._cell_fixed and self._large_count > max(
            LARGE_REBUILD_MIN, LARGE_REBUILD_FRACTION * needed
        ):
            edges = triangles_longest_edge(self._triangles[:needed])
            cell = float(np.quantile(edges, 0.9))
            if cell > self._cell_size:
                self._cell_size = cell
                self._rebuild_grid()
        return range(first, needed)

    def _extend_grid(self, first: int, last: int) -> None:
        entries, large = _grid_entry_count(self._triangles, first, last, self._cell_size)
        total = self._entry_count + entries
        if total > len(self._heads):
            self._rebuild_grid()
            return
        if total > len(self._entry_next):
            size = len(self._entry_next)
            while size < total:
                size *= 2
            self._entry_next = _grown(self._entry_next, size)
            self._entry_triangle = _grown(self._entry_triangle, size)
            self._entry_cell = _grown(self._entry_cell, size)
        if self._large_count + large > len(self._large):
            size = len(self._large)
            while size < self._large_count + large:
                size *= 2
            self._large = _grown(self._large, size)
        self._entry_count, self._large_count = _grid_insert(
            self._triangles,
            first,
            last,
            self._cell_size,
            self._heads,
            self._entry_next,
            self._entry_triangle,
            self._entry_cell,
            self._entry_count,
            self._large,
            self._large_count,
        )

    def _rebuild_grid(self) -> None:
        entries, _ = _grid_entry_count(self._triangles, 0, self._count, self._cell_size)
        buckets = _MIN_BUCKETS
        while buckets < 2 * entries:
            buckets *= 2
        self._heads = np.full(buckets, -1, dtype=np.int64)
        size = max(len(self._entry_next), 1)
        while size < entries:
            size *= 2
        self._entry_next = np.zeros(size, dtype=np.int64)
        self._entry_triangle = np.zeros(size, dtype=np.int64)
        self._entry_cell = np.zeros(size, dtype=np.int64)
        self._entry_count = 0
        self._large_count = 0
        self._extend_grid(0, self._count)

    # -- queries -------------------------------------------------------------------------------

    def segments_cross(
        self, starts: np.ndarray, ends: np.ndarray, *, triangle_range: range | None = None
    ) -> np.ndarray:
        """(M,) bool: segment m crosses a triangle (module docstring's rule).

        Args:
            starts, ends: (M, 3) float64, m.
            triangle_range: test only these triangles (e.g. what :meth:`append_ribbon` returned
                this frame); all when None.
        """
        starts = _coordinates("starts", starts, (None, 3))
        ends = _coordinates("ends", ends, (len(starts), 3))
        first, last = self._range(triangle_range)
        out = np.zeros(len(starts), dtype=bool)
        if last <= first or len(starts) == 0:
            return out
        # only segments whose box meets the triangles' box (a looser pad than the kernel's)
        tri = self._triangles[first:last]
        lower, upper = tri.min(axis=(0, 1)), tri.max(axis=(0, 1))
        pad = (4.0 * CROSS_BEYOND * np.linalg.norm(ends - starts, axis=1) + 1e-6 * self._cell_size)[
            :, None
        ]
        near = np.all(
            (np.minimum(starts, ends) - pad <= upper) & (np.maximum(starts, ends) + pad >= lower),
            axis=1,
        )
        index = np.flatnonzero(near)
        kernel = segments_cross_parallel if len(index) >= PARALLEL_MIN else segments_cross
        out[index] = kernel(self._triangles, self.grid, starts[index], ends[index], first, last)
        return out

    def distance_to_surface(
        self,
        points: np.ndarray,
        *,
        max_distance: float = np.inf,
        triangle_range: range | None = None,
    ) -> np.ndarray:
        """(M,) float64, m: unsigned distance from each point to the nearest triangle.

        Args:
            points: (M, 3) float64, m.
            max_distance: distances above it come back as inf (the grid then looks only this
                far); inf (default) gives every distance.
            triangle_range: measure to these triangles only; all when None.
        """
        points = _coordinates("points", points, (None, 3))
        if not max_distance >= 0.0:
            raise SimulationError(f"max_distance must be a number >= 0 m, got {max_distance!r}")
        first, last = self._range(triangle_range)
        if len(points) < PARALLEL_MIN:
            return distances_to_surface(
                self._triangles, self.grid, points, first, last, float(max_distance)
            )
        blocks = min(len(points), 8 * get_num_threads())
        return distances_to_surface_parallel(
            self._triangles, self.grid, points, first, last, float(max_distance), blocks
        )

    def _range(self, triangle_range: range | None) -> tuple[int, int]:
        if triangle_range is None:
            return 0, self._count
        if (
            not isinstance(triangle_range, range)
            or triangle_range.step != 1
            or not 0 <= triangle_range.start <= self._count
            or not triangle_range.start <= triangle_range.stop <= self._count
        ):
            raise SimulationError(
                f"triangle_range must be a range of step 1 within 0..{self._count}, "
                f"got {triangle_range!r}"
            )
        return triangle_range.start, triangle_range.stop

    # -- saving --------------------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (copies): ``triangles`` (T, 3, 3) float64 m, ``triangle_strokes`` (T,)
        int64 and ``cell_size`` () float64 m; :meth:`from_arrays` restores the surface."""
        return {
            "triangles": self.triangles.copy(),
            "triangle_strokes": self.triangle_strokes.copy(),
            "cell_size": np.array(self._cell_size, dtype=np.float64),
        }

    @classmethod
    def from_arrays(
        cls,
        triangles: np.ndarray,
        triangle_strokes: np.ndarray,
        *,
        cell_size: float | np.ndarray | None = None,
    ) -> SweptSurface:
        """The surface saved by :meth:`to_arrays` (cell_size 0 or None: chosen anew)."""
        size = None if cell_size is None or float(cell_size) == 0.0 else float(cell_size)
        triangles = _coordinates("triangles", triangles, (None, 3, 3))
        surface = cls(capacity=max(len(triangles), 1), cell_size=size)
        surface.append_triangles(triangles, triangle_strokes)
        surface._cell_fixed = False
        return surface


# -- plain-array helpers -----------------------------------------------------------------------


def triangles_longest_edge(triangles: np.ndarray) -> np.ndarray:
    """(T,) float64, m: the longest edge of each of (T, 3, 3) triangles."""
    edges = triangles[:, [1, 2, 0]] - triangles
    return np.sqrt((edges**2).sum(axis=2).max(axis=1))


def triangles_degenerate(triangles: np.ndarray) -> np.ndarray:
    """(T,) bool: area at most ``CROSS_TOLERANCE`` times the longest edge squared (or not finite)."""
    normal = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    edge = triangles_longest_edge(triangles)
    return ~(np.sqrt((normal**2).sum(axis=1)) > CROSS_TOLERANCE * edge * edge)


def _coordinates(name: str, value: np.ndarray, shape: tuple) -> np.ndarray:
    wanted = "(" + ", ".join("N" if size is None else str(size) for size in shape) + ")"
    try:
        array = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SimulationError(
            f"{name} must be finite coordinates in m of shape {wanted}, got {type(value).__name__}"
        ) from None
    if array.ndim != len(shape) or any(
        size is not None and array.shape[i] != size for i, size in enumerate(shape)
    ):
        raise SimulationError(
            f"{name} must be finite coordinates in m of shape {wanted}, got shape {array.shape}"
        )
    if not np.isfinite(array).all():
        raise SimulationError(
            f"{name} must be finite coordinates in m of shape {wanted}, got non-finite values"
        )
    return array


def _stroke_id(stroke: int) -> int:
    if isinstance(stroke, bool) or not isinstance(stroke, int | np.integer):
        raise SimulationError(f"stroke must be an integer id, got {stroke!r}")
    return int(stroke)


def _grown(array: np.ndarray, size: int) -> np.ndarray:
    grown = np.zeros((size, *array.shape[1:]), dtype=array.dtype)
    grown[: len(array)] = array
    return grown


# -- kernels -----------------------------------------------------------------------------------


@njit(cache=True)
def _cell_index(x, cell_size):
    v = np.floor(x / cell_size)
    return np.int64(min(max(v, -_CELL_LIMIT), _CELL_LIMIT))


@njit(cache=True)
def _cell_key(i, j, k):
    return ((i & _KEY_MASK) << 42) | ((j & _KEY_MASK) << 21) | (k & _KEY_MASK)


@njit(cache=True)
def _cell_bucket(i, j, k, mask):
    return ((i * 73856093) ^ (j * 19349663) ^ (k * 83492791)) & mask


@njit(cache=True)
def _triangle_cells(triangles, t, cell_size):
    """Cell index bounds (i0, i1, j0, j1, k0, k1) of triangle t's bounding box."""
    lo0 = min(triangles[t, 0, 0], triangles[t, 1, 0], triangles[t, 2, 0])
    lo1 = min(triangles[t, 0, 1], triangles[t, 1, 1], triangles[t, 2, 1])
    lo2 = min(triangles[t, 0, 2], triangles[t, 1, 2], triangles[t, 2, 2])
    hi0 = max(triangles[t, 0, 0], triangles[t, 1, 0], triangles[t, 2, 0])
    hi1 = max(triangles[t, 0, 1], triangles[t, 1, 1], triangles[t, 2, 1])
    hi2 = max(triangles[t, 0, 2], triangles[t, 1, 2], triangles[t, 2, 2])
    return (
        _cell_index(lo0, cell_size),
        _cell_index(hi0, cell_size),
        _cell_index(lo1, cell_size),
        _cell_index(hi1, cell_size),
        _cell_index(lo2, cell_size),
        _cell_index(hi2, cell_size),
    )


@njit(cache=True)
def _cell_span(i0, i1, j0, j1, k0, k1):
    return float(i1 - i0 + 1) * float(j1 - j0 + 1) * float(k1 - k0 + 1)


@njit(cache=True)
def _grid_entry_count(triangles, first, last, cell_size):
    """Grid entries and large triangles that filing triangles first..last-1 adds."""
    entries = 0
    large = 0
    for t in range(first, last):
        span = _cell_span(*_triangle_cells(triangles, t, cell_size))
        if span > LARGE_TRIANGLE_CELLS:
            large += 1
        else:
            entries += np.int64(span)
    return entries, large


@njit(cache=True)
def _grid_insert(
    triangles,
    first,
    last,
    cell_size,
    heads,
    entry_next,
    entry_triangle,
    entry_cell,
    entry_count,
    large,
    large_count,
):
    """File triangles first..last-1 (in this order) at the head of their cells' chains, or on the
    list of large triangles."""
    mask = len(heads) - 1
    e = entry_count
    n = large_count
    for t in range(first, last):
        i0, i1, j0, j1, k0, k1 = _triangle_cells(triangles, t, cell_size)
        if _cell_span(i0, i1, j0, j1, k0, k1) > LARGE_TRIANGLE_CELLS:
            large[n] = t
            n += 1
            continue
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for k in range(k0, k1 + 1):
                    h = _cell_bucket(i, j, k, mask)
                    entry_triangle[e] = t
                    entry_cell[e] = _cell_key(i, j, k)
                    entry_next[e] = heads[h]
                    heads[h] = e
                    e += 1
    return e, n


@njit(cache=True)
def segment_crosses_triangle(px, py, pz, qx, qy, qz, triangle):
    """The segment p -> q crosses the (3, 3) triangle by the module docstring's rule."""
    if (px, py, pz) > (qx, qy, qz):  # one order for both directions: the same answer
        px, py, pz, qx, qy, qz = qx, qy, qz, px, py, pz
    ax, ay, az = triangle[0, 0], triangle[0, 1], triangle[0, 2]
    bx, by, bz = triangle[1, 0], triangle[1, 1], triangle[1, 2]
    cx, cy, cz = triangle[2, 0], triangle[2, 1], triangle[2, 2]
    e1x, e1y, e1z = bx - ax, by - ay, bz - az
    e2x, e2y, e2z = cx - ax, cy - ay, cz - az
    e3x, e3y, e3z = cx - bx, cy - by, cz - bz
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    normal = np.sqrt(nx * nx + ny * ny + nz * nz)
    edge = np.sqrt(
        max(
            e1x * e1x + e1y * e1y + e1z * e1z,
            e2x * e2x + e2y * e2y + e2z * e2z,
            e3x * e3x + e3y * e3y + e3z * e3z,
        )
    )
    if not normal > CROSS_TOLERANCE * edge * edge:
        return False  # degenerate (or not finite)
    dx, dy, dz = qx - px, qy - py, qz - pz
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    tol = CROSS_TOLERANCE * (edge + length)
    side_p = (nx * (px - ax) + ny * (py - ay) + nz * (pz - az)) / normal
    side_q = (nx * (qx - ax) + ny * (qy - ay) + nz * (qz - az)) / normal
    if side_p < -tol:
        if side_q < -tol or side_p / (side_p - side_q) > 1.0 + CROSS_BEYOND:
            return False
    elif side_q < -tol:
        if side_q / (side_q - side_p) > 1.0 + CROSS_BEYOND:
            return False
    else:
        return False
    # the line through the closed triangle: edge volumes (q - p) . ((u - p) x (v - p))
    uax, uay, uaz = ax - px, ay - py, az - pz
    ubx, uby, ubz = bx - px, by - py, bz - pz
    ucx, ucy, ucz = cx - px, cy - py, cz - pz
    s_ab = (
        dx * (uay * ubz - uaz * uby) + dy * (uaz * ubx - uax * ubz) + dz * (uax * uby - uay * ubx)
    )
    s_bc = (
        dx * (uby * ucz - ubz * ucy) + dy * (ubz * ucx - ubx * ucz) + dz * (ubx * ucy - uby * ucx)
    )
    s_ca = (
        dx * (ucy * uaz - ucz * uay) + dy * (ucz * uax - ucx * uaz) + dz * (ucx * uay - ucy * uax)
    )
    if s_ab == 0.0 and s_bc == 0.0 and s_ca == 0.0:
        return False
    return (s_ab >= 0.0 and s_bc >= 0.0 and s_ca >= 0.0) or (
        s_ab <= 0.0 and s_bc <= 0.0 and s_ca <= 0.0
    )


@njit(cache=True)
def _range_bounds(triangles, first, last):
    lower = np.full(3, np.inf)
    upper = np.full(3, -np.inf)
    for t in range(first, last):
        for c in range(3):
            for a in range(3):
                lower[a] = min(lower[a], triangles[t, c, a])
                upper[a] = max(upper[a], triangles[t, c, a])
    return lower, upper


@njit(cache=True)
def _segment_hits(triangles, grid, px, py, pz, qx, qy, qz, first, last, lower, upper):
    length = np.sqrt((qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2)
    pad = 2.0 * CROSS_BEYOND * length + 1e-9 * grid.cell_size
    lo0, hi0 = min(px, qx) - pad, max(px, qx) + pad
    lo1, hi1 = min(py, qy) - pad, max(py, qy) + pad
    lo2, hi2 = min(pz, qz) - pad, max(pz, qz) + pad
    if (
        lo0 > upper[0]
        or lo1 > upper[1]
        or lo2 > upper[2]
        or hi0 < lower[0]
        or hi1 < lower[1]
        or hi2 < lower[2]
    ):
        return False
    i0, i1 = _cell_index(lo0, grid.cell_size), _cell_index(hi0, grid.cell_size)
    j0, j1 = _cell_index(lo1, grid.cell_size), _cell_index(hi1, grid.cell_size)
    k0, k1 = _cell_index(lo2, grid.cell_size), _cell_index(hi2, grid.cell_size)
    if _cell_span(i0, i1, j0, j1, k0, k1) > last - first:
        hit = False
        for t in range(first, last):
            if segment_crosses_triangle(px, py, pz, qx, qy, qz, triangles[t]):
                hit = True
                break
        return hit
    for t in grid.large_triangles:
        if first <= t < last and segment_crosses_triangle(px, py, pz, qx, qy, qz, triangles[t]):
            return True
    mask = len(grid.bucket_heads) - 1
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            for k in range(k0, k1 + 1):
                key = _cell_key(i, j, k)
                e = grid.bucket_heads[_cell_bucket(i, j, k, mask)]
                while e >= 0:
                    t = grid.entry_triangle[e]
                    if t < first:
                        break  # chains run newest first
                    if (
                        t < last
                        and grid.entry_cell[e] == key
                        and segment_crosses_triangle(px, py, pz, qx, qy, qz, triangles[t])
                    ):
                        return True
                    e = grid.entry_next[e]
    return False


@njit(cache=True)
def segments_cross(triangles, grid, starts, ends, first, last):
    """(M,) bool: segment ``starts[m] -> ends[m]`` crosses one of triangles first..last-1.

    Args:
        triangles: (>= last, 3, 3) float64, m, filed in ``grid`` (a :class:`SweptGrid`).
        starts, ends: (M, 3) float64, m.
        first, last: the triangle index range tested.
    """
    out = np.zeros(starts.shape[0], dtype=np.bool_)
    if last <= first:
        return out
    lower, upper = _range_bounds(triangles, first, last)
    for m in range(starts.shape[0]):
        out[m] = _segment_hits(
            triangles,
            grid,
            starts[m, 0],
            starts[m, 1],
            starts[m, 2],
            ends[m, 0],
            ends[m, 1],
            ends[m, 2],
            first,
            last,
            lower,
            upper,
        )
    return out


@njit(cache=True, parallel=True)
def segments_cross_parallel(triangles, grid, starts, ends, first, last):
    """:func:`segments_cross` over threads (for M above ``PARALLEL_MIN``)."""
    out = np.zeros(starts.shape[0], dtype=np.bool_)
    if last <= first:
        return out
    lower, upper = _range_bounds(triangles, first, last)
    for m in prange(starts.shape[0]):
        out[m] = _segment_hits(
            triangles,
            grid,
            starts[m, 0],
            starts[m, 1],
            starts[m, 2],
            ends[m, 0],
            ends[m, 1],
            ends[m, 2],
            first,
            last,
            lower,
            upper,
        )
    return out


@njit(cache=True)
def segments_cross_brute(triangles, starts, ends, first, last):
    """(M,) bool: as :func:`segments_cross`, by testing every triangle (no grid; for checks)."""
    out = np.zeros(starts.shape[0], dtype=np.bool_)
    for m in range(starts.shape[0]):
        for t in range(first, last):
            if segment_crosses_triangle(
                starts[m, 0],
                starts[m, 1],
                starts[m, 2],
                ends[m, 0],
                ends[m, 1],
                ends[m, 2],
                triangles[t],
            ):
                out[m] = True
                break
    return out


@njit(cache=True)
def _point_segment_distance_sq(px, py, pz, ax, ay, az, bx, by, bz):
    ex, ey, ez = bx - ax, by - ay, bz - az
    wx, wy, wz = px - ax, py - ay, pz - az
    length_sq = ex * ex + ey * ey + ez * ez
    t = 0.0
    if length_sq > 0.0:
        t = min(max((wx * ex + wy * ey + wz * ez) / length_sq, 0.0), 1.0)
    rx, ry, rz = wx - t * ex, wy - t * ey, wz - t * ez
    return rx * rx + ry * ry + rz * rz


@njit(cache=True)
def point_triangle_distance_sq(px, py, pz, triangle):
    """Squared distance, m², from point p to the closed (3, 3) triangle (degenerate ones too)."""
    ax, ay, az = triangle[0, 0], triangle[0, 1], triangle[0, 2]
    bx, by, bz = triangle[1, 0], triangle[1, 1], triangle[1, 2]
    cx, cy, cz = triangle[2, 0], triangle[2, 1], triangle[2, 2]
    e1x, e1y, e1z = bx - ax, by - ay, bz - az
    e2x, e2y, e2z = cx - ax, cy - ay, cz - az
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    normal_sq = nx * nx + ny * ny + nz * nz
    longest = max(
        e1x * e1x + e1y * e1y + e1z * e1z,
        e2x * e2x + e2y * e2y + e2z * e2z,
        (cx - bx) ** 2 + (cy - by) ** 2 + (cz - bz) ** 2,
    )
    if not normal_sq > (CROSS_TOLERANCE * longest) ** 2:
        return min(
            _point_segment_distance_sq(px, py, pz, ax, ay, az, bx, by, bz),
            _point_segment_distance_sq(px, py, pz, bx, by, bz, cx, cy, cz),
            _point_segment_distance_sq(px, py, pz, cx, cy, cz, ax, ay, az),
        )
    # which side of each edge (u, v) the projection lies on: n . ((v - u) x (p - u))
    gx, gy, gz = px - ax, py - ay, pz - az
    w_ab = nx * (e1y * gz - e1z * gy) + ny * (e1z * gx - e1x * gz) + nz * (e1x * gy - e1y * gx)
    hx, hy, hz = px - bx, py - by, pz - bz
    fx, fy, fz = cx - bx, cy - by, cz - bz
    w_bc = nx * (fy * hz - fz * hy) + ny * (fz * hx - fx * hz) + nz * (fx * hy - fy * hx)
    kx, ky, kz = px - cx, py - cy, pz - cz
    w_ca = nx * (-e2y * kz + e2z * ky) + ny * (-e2z * kx + e2x * kz) + nz * (-e2x * ky + e2y * kx)
    if w_ab >= 0.0 and w_bc >= 0.0 and w_ca >= 0.0:
        d = nx * gx + ny * gy + nz * gz
        return d * d / normal_sq
    # outside: the nearest point lies on an edge the point sees from outside
    best = np.inf
    if w_ab < 0.0:
        best = _point_segment_distance_sq(px, py, pz, ax, ay, az, bx, by, bz)
    if w_bc < 0.0:
        best = min(best, _point_segment_distance_sq(px, py, pz, bx, by, bz, cx, cy, cz))
    if w_ca < 0.0:
        best = min(best, _point_segment_distance_sq(px, py, pz, cx, cy, cz, ax, ay, az))
    return best


@njit(cache=True)
def _box_distance_sq(px, py, pz, triangle):
    """Squared distance, m², from p to the bounding box of a (3, 3) triangle."""
    gx = max(min(triangle[0, 0], triangle[1, 0], triangle[2, 0]) - px, 0.0)
    gx = max(gx, px - max(triangle[0, 0], triangle[1, 0], triangle[2, 0]))
    gy = max(min(triangle[0, 1], triangle[1, 1], triangle[2, 1]) - py, 0.0)
    gy = max(gy, py - max(triangle[0, 1], triangle[1, 1], triangle[2, 1]))
    gz = max(min(triangle[0, 2], triangle[1, 2], triangle[2, 2]) - pz, 0.0)
    gz = max(gz, pz - max(triangle[0, 2], triangle[1, 2], triangle[2, 2]))
    return gx * gx + gy * gy + gz * gz


@njit(cache=True)
def _nearer(triangles, t, px, py, pz, best):
    if _box_distance_sq(px, py, pz, triangles[t]) < best:
        return min(best, point_triangle_distance_sq(px, py, pz, triangles[t]))
    return best


@njit(cache=True)
def _cell_nearest(triangles, grid, i, j, k, px, py, pz, first, last, best, seen, m):
    """Nearer of best and cell (i, j, k)'s triangles not yet ``seen`` (marked m) for point m."""
    key = _cell_key(i, j, k)
    e = grid.bucket_heads[_cell_bucket(i, j, k, len(grid.bucket_heads) - 1)]
    while e >= 0:
        t = grid.entry_triangle[e]
        if t < first:
            break  # chains run newest first
        if t < last and grid.entry_cell[e] == key and seen[t - first] != m:
            seen[t - first] = m
            best = _nearer(triangles, t, px, py, pz, best)
        e = grid.entry_next[e]
    return best


@njit(cache=True)
def _point_distance(triangles, grid, px, py, pz, first, last, max_distance, lower, upper, seen, m):
    """Distance from p to triangles first..last-1 (bounding box lower..upper), inf beyond
    max_distance: rings of cells around p's cell, outwards, until the nearest triangle found is
    nearer than every cell not yet searched; then a direct loop over the triangles not yet seen
    once the rings have visited half as many cells as there are triangles."""
    gap = 0.0
    far = 0.0
    for a, x in enumerate((px, py, pz)):
        gap += max(lower[a] - x, 0.0, x - upper[a]) ** 2
        far += max((x - lower[a]) ** 2, (upper[a] - x) ** 2)
    if gap > max_distance * max_distance:
        return np.inf
    best = np.inf
    for t in grid.large_triangles:
        if first <= t < last:
            best = _nearer(triangles, t, px, py, pz, best)
    c = grid.cell_size
    ci, cj, ck = _cell_index(px, c), _cell_index(py, c), _cell_index(pz, c)
    budget = 0.5 * (last - first)  # cells worth visiting before a direct loop is cheaper
    visited = 0.0
    r = 0
    while True:
        ring = 1.0 if r == 0 else (2.0 * r + 1.0) ** 3 - (2.0 * r - 1.0) ** 3
        if visited + ring > budget:
            for t in range(first, last):
                if seen[t - first] != m:
                    best = _nearer(triangles, t, px, py, pz, best)
            break
        visited += ring
        for di in range(-r, r + 1):
            for dj in range(-r, r + 1):
                # the cube's faces: every dk on the sides, only the two ends inside
                step = 1 if abs(di) == r or abs(dj) == r else 2 * r
                for dk in range(-r, r + 1, step):
                    best = _cell_nearest(
                        triangles,
                        grid,
                        ci + di,
                        cj + dj,
                        ck + dk,
                        px,
                        py,
                        pz,
                        first,
                        last,
                        best,
                        seen,
                        m,
                    )
        # every triangle nearer than the searched cube's faces (>= r cells from p) has been
        # seen: its nearest point lies in its bounding box, so in one of its cells
        reach = (r - 1e-6) * c
        if reach > 0.0 and (best <= reach * reach or reach > max_distance or reach * reach > far):
            break
        r += 1
    distance = np.sqrt(best)
    return distance if distance <= max_distance else np.inf


@njit(cache=True)
def _distances_block(triangles, grid, points, begin, end, first, last, max_distance, out):
    """Distances of points begin..end-1 into out, with one work array of marks for the block."""
    lower, upper = _range_bounds(triangles, first, last)
    seen = np.full(last - first, -1, dtype=np.int64)
    for m in range(begin, end):
        out[m] = _point_distance(
            triangles,
            grid,
            points[m, 0],
            points[m, 1],
            points[m, 2],
            first,
            last,
            max_distance,
            lower,
            upper,
            seen,
            m,
        )


@njit(cache=True)
def distances_to_surface(triangles, grid, points, first, last, max_distance):
    """(M,) float64, m: distance from each point to triangles first..last-1, inf beyond
    ``max_distance`` (or when the range is empty)."""
    out = np.full(points.shape[0], np.inf)
    if last > first:
        _distances_block(
            triangles, grid, points, 0, points.shape[0], first, last, max_distance, out
        )
    return out


@njit(cache=True, parallel=True)
def distances_to_surface_parallel(triangles, grid, points, first, last, max_distance, blocks):
    """:func:`distances_to_surface` over threads (for M above ``PARALLEL_MIN``), in
    ``blocks`` blocks of points (a few per thread; counted by the caller, since a kernel that
    asks numba for the thread count cannot be cached and compiles in every process)."""
    out = np.full(points.shape[0], np.inf)
    if last <= first or blocks < 1:
        return out
    count = points.shape[0]
    for b in prange(blocks):
        _distances_block(
            triangles,
            grid,
            points,
            b * count // blocks,
            (b + 1) * count // blocks,
            first,
            last,
            max_distance,
            out,
        )
    return out
