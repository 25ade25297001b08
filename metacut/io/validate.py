"""Checks and repairs of triangle surfaces: pure functions over vertex and face arrays.

metacut needs every organ surface to be a closed 2-manifold (each edge in exactly two faces,
each vertex surrounded by one fan of faces), consistently wound so that every shell encloses a
positive volume, without degenerate faces. ``validate_surface`` establishes that or raises a
``MeshError`` that names the source, the defect (with counts and one position) and what to do.

Fixed automatically (and recorded in the notes): welding of vertices at identical positions,
unreferenced vertices, inconsistent winding, inside-out shells. Fixed only with ``repair=True``:
degenerate faces (removed) and small holes (filled). Never fixed: non-manifold edges or
vertices, non-orientable shells, large openings, flat shells.

Geometric tolerances are relative to the bounding-box diagonal ``d``: a face is degenerate when
its area is at most ``DEGENERATE_AREA_RATIO * d**2``. A closed shell is flat when its volume is
at most ``FLAT_VOLUME_RATIO * A**1.5`` with ``A`` its own area: a scale-free test, so a tiny but
solid shell passes. Positions in messages are in the units of the given vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from metacut.errors import MeshError

DEGENERATE_AREA_RATIO = 1e-14
"""A face with area <= this times the squared bounding-box diagonal is degenerate."""

FLAT_VOLUME_RATIO = 1e-8
"""A closed shell with |volume| <= this times its area**1.5 is flat (a sphere has 0.094)."""

COORDINATE_LIMIT = 1e15
"""Largest accepted |coordinate| in file units: beyond it squares and cubes lose all precision."""

HOLE_EDGE_LIMIT = 64
"""``repair=True`` fills a hole only if its boundary loop has at most this many edges ..."""

HOLE_AREA_LIMIT = 0.25
"""... and its patch adds at most this fraction of the surface's area: larger loops are openings
(an attachment surface, the rim of a sheet) that no automatic patch can close faithfully."""

_REPAIR_HINT = "load it with repair=True (CLI: --repair)"


@dataclass(frozen=True, eq=False)
class CheckedSurface:
    """A surface that passed ``validate_surface``.

    Attributes:
        vertices: (V, 3) float64, in the units of the input; welded, each one referenced.
        faces: (F, 3) int64, counter-clockwise seen from outside (positive volume per shell).
        corner_sources: (F, 3) int64, for each corner the flat index ``3 * f + k`` of the input
            corner it was made from, so per-corner data (UVs) follows removals and flips:
            ``new_uvs = old_uvs.reshape(-1, 2)[corner_sources]``. Corners of hole-filling faces
            take an input corner at the same vertex.
        notes: what was changed, one sentence each.
    """

    vertices: np.ndarray
    faces: np.ndarray
    corner_sources: np.ndarray
    notes: tuple[str, ...]


def validate_surface(
    vertices: np.ndarray, faces: np.ndarray, *, source: str, repair: bool = False
) -> CheckedSurface:
    """Check a triangle surface and bring it to metacut's invariants, or raise ``MeshError``.

    Args:
        vertices: (N, 3) real coordinates, any units.
        faces: (F, 3) integer indices into ``vertices``.
        source: what to name in messages (the file path).
        repair: also remove degenerate faces and fill small holes (see the module docstring).

    Returns:
        The welded, closed, outward-oriented surface with its corner map and notes.
    """
    vertices = _checked_vertices(vertices, source=source)
    faces = _checked_faces(faces, vertex_count=vertices.shape[0], source=source)
    corners = np.arange(faces.size, dtype=np.int64).reshape(-1, 3)
    notes: list[str] = []
    vertices, faces = _welded(vertices, faces, notes)
    faces, corners = _without_degenerate(vertices, faces, corners, source, repair, notes)
    vertices, faces = weld_vertices(vertices, faces)  # drops vertices of removed faces only
    _require_manifold_edges(vertices, faces, source)
    faces, corners = _consistently_wound(vertices, faces, corners, source, notes)
    faces, corners = _closed(vertices, faces, corners, source, repair, notes)
    _require_manifold_vertices(vertices, faces, source)
    shells = shell_ids(faces)
    faces, corners = _outward(vertices, faces, corners, shells, source, notes)
    shell_count = int(shells.max()) + 1
    if shell_count > 1:
        notes.append(f"{shell_count} shells (disconnected closed surfaces), built one by one")
    return CheckedSurface(
        *(np.ascontiguousarray(array) for array in (vertices, faces, corners)), tuple(notes)
    )


def _checked_vertices(vertices: np.ndarray, *, source: str) -> np.ndarray:
    """(N, 3) float64 copy of ``vertices``; MeshError unless real, finite and not absurdly large."""
    array = np.asarray(vertices)
    if array.dtype.kind not in "fiu" or array.ndim != 2 or array.shape[1] != 3:
        raise MeshError(
            f"{source}: vertices must be an (N, 3) array of real coordinates, got shape "
            f"{array.shape} of {array.dtype}; check the file's vertex records"
        )
    array = array.astype(np.float64)
    require_finite(array, what="vertices", source=source)
    largest = float(np.abs(array).max(initial=0.0))
    if largest > COORDINATE_LIMIT:
        raise MeshError(
            f"{source}: a coordinate is {largest:.3g}, beyond the limit {COORDINATE_LIMIT:.0e}; "
            "the file is corrupt or in absurd units: fix its coordinates"
        )
    return array


def _checked_faces(faces: np.ndarray, *, vertex_count: int, source: str) -> np.ndarray:
    """(F, 3) int64 copy of ``faces``; MeshError unless non-empty and every index in range."""
    array = np.asarray(faces)
    if array.dtype.kind not in "iu" or array.ndim != 2 or array.shape[1] != 3:
        raise MeshError(
            f"{source}: faces must be an (F, 3) array of integer vertex indices, got shape "
            f"{array.shape} of {array.dtype}; check the file's face records"
        )
    if array.shape[0] == 0 or vertex_count == 0:
        raise MeshError(
            f"{source}: the mesh is empty ({vertex_count} vertices, {array.shape[0]} triangles); "
            "give a file that contains a triangle surface"
        )
    bad = (array < 0) | (array >= vertex_count)
    if bad.any():
        face = int(np.flatnonzero(bad.any(axis=1))[0])
        raise MeshError(
            f"{source}: {int(bad.sum())} face corners index a vertex outside 0..{vertex_count - 1} "
            f"(e.g. face {face}: {array[face].tolist()}); the file's face records are corrupt"
        )
    return array.astype(np.int64)


def require_finite(values: np.ndarray, *, what: str, source: str) -> None:
    """MeshError naming ``what`` if any row of ``values`` (N, ...) holds a NaN or infinity."""
    rows = (~np.isfinite(values)).any(axis=tuple(range(1, values.ndim)))
    if rows.any():
        first = values[int(np.flatnonzero(rows)[0])]
        raise MeshError(
            f"{source}: {what} with NaN or infinite coordinates: {int(rows.sum())} of "
            f"{rows.size} (e.g. {first.tolist()}); fix or remove them in the file"
        )


def weld_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices at exactly the same position and drop unreferenced ones.

    Exact comparison (with -0.0 equal to 0.0) is what texture seams and STL triangle soups
    need: their copies of a vertex are bit-identical. Welded vertices keep first-use order.

    Args:
        vertices: (N, 3) float64.
        faces: (F, 3) int64 indices into ``vertices``.

    Returns:
        (W, 3) float64 welded vertices and (F, 3) int64 faces indexing them.
    """
    used = np.unique(faces)
    positions = vertices[used] + 0.0  # adding +0.0 turns -0.0 into 0.0
    _, first, inverse = np.unique(positions, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    remap = np.full(vertices.shape[0], -1, dtype=np.int64)
    remap[used] = rank[inverse.reshape(-1)]
    return positions[first[order]], remap[faces]


def degenerate_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: faces with a repeated vertex or area <= DEGENERATE_AREA_RATIO * diagonal²."""
    repeated = (
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    )
    return repeated | (_face_areas(_normalized(vertices), faces) <= DEGENERATE_AREA_RATIO)


def shell_ids(faces: np.ndarray) -> np.ndarray:
    """(F,) int64 shell label per face: connected components over shared edges.

    Faces that touch only at a vertex are in different shells. Labels are numbered in the
    order of each shell's first face.
    """
    edge_of, _ = _edge_ids(faces)
    order = np.argsort(edge_of, kind="stable")
    same = edge_of[order[1:]] == edge_of[order[:-1]]
    links = _graph(order[:-1][same] // 3, order[1:][same] // 3, faces.shape[0])
    return connected_components(links, directed=False)[1].astype(np.int64)


def shell_volumes(vertices: np.ndarray, faces: np.ndarray, shells: np.ndarray) -> np.ndarray:
    """(S,) float64 signed volume enclosed by each closed shell, in the cubed input units.

    V = (1/6) sum over the shell's faces of (v0 - c) . ((v1 - c) x (v2 - c)), taken about the
    shell's mean corner c so that round-off scales with the shell, not with its distance from
    the origin. Positive when the faces wind counter-clockwise seen from outside.
    """
    count = int(shells.max()) + 1
    corner_sums = vertices[faces].sum(axis=1)
    center = np.stack(
        [np.bincount(shells, weights=corner_sums[:, i], minlength=count) for i in range(3)], axis=1
    ) / (3.0 * np.bincount(shells, minlength=count)[:, None])
    v0, v1, v2 = (vertices[faces[:, k]] - center[shells] for k in range(3))
    signed = np.einsum("ij,ij->i", v0, np.cross(v1, v2)) / 6.0
    return np.bincount(shells, weights=signed, minlength=count)


def _welded(
    vertices: np.ndarray, faces: np.ndarray, notes: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    used = np.unique(faces).size
    unused = vertices.shape[0] - used
    welded, faces = weld_vertices(vertices, faces)
    if welded.shape[0] < used:
        notes.append(f"welded {used} loaded vertices into {welded.shape[0]} by position")
    if unused:
        notes.append(f"dropped {unused} unreferenced vertices")
    return welded, faces


def _without_degenerate(
    vertices: np.ndarray,
    faces: np.ndarray,
    corners: np.ndarray,
    source: str,
    repair: bool,
    notes: list[str],
) -> tuple[np.ndarray, np.ndarray]:
    bad = degenerate_faces(vertices, faces)
    if not bad.any():
        return faces, corners
    count = int(bad.sum())
    where = _position(vertices[faces[np.flatnonzero(bad)[0]]].mean(axis=0))
    if not repair:
        raise MeshError(
            f"{source}: {_counted(count, 'degenerate face')} (repeated vertex or zero area), "
            f"e.g. near {where}; {_REPAIR_HINT} to remove them, or remove them in a modelling "
            "tool"
        )
    if count == faces.shape[0]:
        raise MeshError(
            f"{source}: every face is degenerate (repeated vertex or zero area), so nothing is "
            "left; check the file's coordinates and units"
        )
    notes.append(f"removed {_counted(count, 'degenerate face')} (repeated vertex or zero area)")
    return faces[~bad], corners[~bad]


def _require_manifold_edges(vertices: np.ndarray, faces: np.ndarray, source: str) -> None:
    edge_of, counts = _edge_ids(faces)
    crowded = np.flatnonzero(counts[edge_of] > 2)
    if crowded.size:
        half_edge = int(crowded[0])
        tail, head = _half_edge_ends(faces, half_edge)
        raise MeshError(
            f"{source}: {_counted(int(np.sum(counts > 2)), 'non-manifold edge')} (shared by "
            f"more than 2 faces), e.g. the edge {_position(vertices[tail])}-"
            f"{_position(vertices[head])} in {int(counts[edge_of[half_edge]])} faces; metacut "
            "needs each edge in exactly 2 faces: separate the touching parts or delete the extra "
            "faces in a modelling tool"
        )


def _consistently_wound(
    vertices: np.ndarray, faces: np.ndarray, corners: np.ndarray, source: str, notes: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Flip faces so neighbours traverse each shared edge in opposite directions.

    The orientation double cover has nodes f (face kept) and f + F (face flipped); a shared
    edge links the choices that agree. A shell is orientable iff f and f + F stay apart; in each
    shell the larger side keeps its winding.
    """
    face_count = faces.shape[0]
    first, second = _edge_face_pairs(faces)
    same_direction = _half_edge_tails(faces, first) == _half_edge_tails(faces, second)
    f, g = first // 3, second // 3
    g_kept = np.where(same_direction, g + face_count, g)
    g_flipped = np.where(same_direction, g, g + face_count)
    links = _graph(np.r_[f, f + face_count], np.r_[g_kept, g_flipped], 2 * face_count)
    labels = connected_components(links, directed=False)[1]
    kept, flipped = labels[:face_count], labels[face_count:]
    twisted = np.flatnonzero(kept == flipped)
    if twisted.size:
        raise MeshError(
            f"{source}: a shell is non-orientable (like a Moebius strip), e.g. near "
            f"{_position(vertices[faces[twisted[0]]].mean(axis=0))}; it has no outside, so no "
            "organ can be built from it: rebuild that part in a modelling tool"
        )
    size = np.bincount(kept, minlength=labels.max() + 1)
    keep = (size[kept] > size[flipped]) | ((size[kept] == size[flipped]) & (kept < flipped))
    flip = ~keep
    if flip.any():
        notes.append(
            f"made the winding consistent: reversed {int(flip.sum())} of {face_count} faces "
            "that disagreed with their neighbours"
        )
    return _flipped(faces, corners, flip)


def _closed(
    vertices: np.ndarray,
    faces: np.ndarray,
    corners: np.ndarray,
    source: str,
    repair: bool,
    notes: list[str],
) -> tuple[np.ndarray, np.ndarray]:
    """Fill the holes (with ``repair``) or raise; boundary edges are those in one face."""
    edge_of, counts = _edge_ids(faces)
    border = np.flatnonzero(counts[edge_of] == 1)
    if border.size == 0:
        return faces, corners
    if not repair:
        raise MeshError(
            f"{source}: the surface is open: {_counted(border.size, 'boundary edge')} in "
            f"{_counted(_loop_count(faces, border), 'loop')}, e.g. at "
            f"{_position(vertices[_half_edge_tails(faces, border[:1])[0]])}; metacut needs a "
            f"closed surface: {_REPAIR_HINT} to fill holes of up to {HOLE_EDGE_LIMIT} edges, "
            "or close it in a modelling tool"
        )
    loops = _boundary_loops(vertices, faces, border, source)
    patch = np.concatenate([_hole_patch(vertices, faces, loop, source) for loop in loops])
    corner_at = np.empty(vertices.shape[0], dtype=np.int64)
    corner_at[faces.reshape(-1)] = corners.reshape(-1)
    sizes = ", ".join(str(loop.size) for loop in loops)
    notes.append(
        f"filled {_counted(len(loops), 'hole')} (boundary loops of {sizes} edges) with "
        f"{_counted(patch.shape[0], 'triangle')}"
    )
    return np.concatenate([faces, patch]), np.concatenate([corners, corner_at[patch]])


def _boundary_loops(
    vertices: np.ndarray, faces: np.ndarray, border: np.ndarray, source: str
) -> list[np.ndarray]:
    """Boundary loops as vertex rings, ordered so that a fan over a ring continues the winding.

    A patch must traverse every boundary edge opposite to its face, so a ring follows the
    boundary half-edges backwards, from each head to its tail.
    """
    tails = _half_edge_tails(faces, border)
    heads = faces.reshape(-1)[_next_corner(border)]
    successor = dict(zip(heads.tolist(), tails.tolist(), strict=True))
    if len(successor) < border.size:
        pinch = heads[np.unique(heads, return_counts=True)[1].argmax()]
        raise MeshError(
            f"{source}: boundary loops touch at the vertex {_position(vertices[pinch])}, so "
            "the holes cannot be filled automatically: close them in a modelling tool"
        )
    loops, seen = [], set()
    for start in heads.tolist():
        if start not in seen:
            ring = [start]
            while successor[ring[-1]] != start:
                ring.append(successor[ring[-1]])
            seen.update(ring)
            loops.append(np.array(ring, dtype=np.int64))
    return loops


def _hole_patch(
    vertices: np.ndarray, faces: np.ndarray, ring: np.ndarray, source: str
) -> np.ndarray:
    """(n - 2, 3) int64 fan triangles closing one boundary ring of n vertices, or MeshError."""
    where = _position(vertices[ring].mean(axis=0))
    too_large = MeshError(
        f"{source}: an opening of {ring.size} edges near {where} is too large to fill "
        f"automatically (limits: {HOLE_EDGE_LIMIT} edges and {HOLE_AREA_LIMIT:.0%} of the "
        "surface area): close it in a modelling tool"
    )
    if ring.size > HOLE_EDGE_LIMIT:
        raise too_large
    unit = _normalized(vertices)
    fan = _best_fan(unit, faces, ring)
    if fan is None:
        raise MeshError(
            f"{source}: a hole of {ring.size} edges near {where} cannot be filled without "
            "degenerate or non-manifold triangles: close it in a modelling tool"
        )
    if _face_areas(unit, fan).sum() > HOLE_AREA_LIMIT * _face_areas(unit, faces).sum():
        raise too_large
    return fan


def _best_fan(unit: np.ndarray, faces: np.ndarray, ring: np.ndarray) -> np.ndarray | None:
    """The fan over ``ring`` from the apex whose smallest triangle is largest, or None.

    Apexes whose diagonals already are mesh edges (they would become non-manifold) or that
    make a degenerate triangle are rejected.
    """
    count = unit.shape[0]
    mesh_edges = np.unique(_edge_keys(faces, count))
    best, best_area = None, DEGENERATE_AREA_RATIO
    for apex in range(ring.size):
        turned = np.roll(ring, -apex)
        if np.isin(_edge_key(turned[0], turned[2:-1], count), mesh_edges).any():
            continue
        fan = np.stack([np.full(ring.size - 2, turned[0]), turned[1:-1], turned[2:]], axis=1)
        smallest = _face_areas(unit, fan).min()
        if smallest > best_area:
            best, best_area = fan, smallest
    return best


def _require_manifold_vertices(vertices: np.ndarray, faces: np.ndarray, source: str) -> None:
    """MeshError unless the faces around each vertex form one fan (closed, consistent mesh).

    Corners at one vertex are linked across each shared edge; a vertex whose corners fall in
    more than one group joins surface parts that touch only there.
    """
    first, second = _edge_face_pairs(faces)
    links = _graph(
        np.r_[first, _next_corner(first)], np.r_[_next_corner(second), second], faces.size
    )
    fans = connected_components(links, directed=False)[1]
    fan_keys = np.unique(faces.reshape(-1) * faces.size + fans)
    fans_per_vertex = np.bincount(fan_keys // faces.size)
    pinched = np.flatnonzero(fans_per_vertex > 1)
    if pinched.size:
        raise MeshError(
            f"{source}: {_counted(pinched.size, 'non-manifold vertex', 'vertices')} (surface "
            f"parts touching only at a point), e.g. at {_position(vertices[pinched[0]])}; "
            "separate the parts in a modelling tool"
        )


def _outward(
    vertices: np.ndarray,
    faces: np.ndarray,
    corners: np.ndarray,
    shells: np.ndarray,
    source: str,
    notes: list[str],
) -> tuple[np.ndarray, np.ndarray]:
    """Reverse inside-out shells; MeshError for a shell that encloses no volume."""
    unit = _normalized(vertices)
    volumes = shell_volumes(unit, faces, shells)
    areas = np.bincount(shells, weights=_face_areas(unit, faces))
    flat = np.flatnonzero(np.abs(volumes) <= FLAT_VOLUME_RATIO * areas**1.5)
    if flat.size:
        where = _position(vertices[faces[shells == flat[0]]].reshape(-1, 3).mean(axis=0))
        raise MeshError(
            f"{source}: {_counted(flat.size, 'shell')} enclosing no volume (a flat or "
            f"doubled-over sheet), e.g. near {where}; remove them or give them thickness in a "
            "modelling tool"
        )
    inverted = volumes[shells] < 0.0
    if inverted.any():
        shell_count = int(np.sum(volumes < 0.0))
        notes.append(
            f"reversed {_counted(int(inverted.sum()), 'face')} of "
            f"{_counted(shell_count, 'inside-out shell')} (normals pointed inward)"
        )
    return _flipped(faces, corners, inverted)


def _flipped(
    faces: np.ndarray, corners: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Faces and corners with the rows in ``mask`` reversed (corners 1 and 2 swapped)."""
    faces, corners = faces.copy(), corners.copy()
    faces[mask] = faces[mask][:, [0, 2, 1]]
    corners[mask] = corners[mask][:, [0, 2, 1]]
    return faces, corners


def _loop_count(faces: np.ndarray, border: np.ndarray) -> int:
    """Number of connected boundary curves formed by the boundary half-edges ``border``."""
    ends = np.r_[_half_edge_tails(faces, border), faces.reshape(-1)[_next_corner(border)]]
    points, index = np.unique(ends, return_inverse=True)
    links = _graph(index[: border.size], index[border.size :], points.size)
    return int(connected_components(links, directed=False)[0])


# Half-edge h = 3 f + k runs from corner k of face f to corner (k + 1) % 3.


def _next_corner(half_edges: np.ndarray) -> np.ndarray:
    return half_edges - half_edges % 3 + (half_edges % 3 + 1) % 3


def _half_edge_tails(faces: np.ndarray, half_edges: np.ndarray) -> np.ndarray:
    return faces.reshape(-1)[half_edges]


def _half_edge_ends(faces: np.ndarray, half_edge: int) -> tuple[int, int]:
    flat = faces.reshape(-1)
    return int(flat[half_edge]), int(flat[_next_corner(np.array(half_edge))])


def _edge_key(a: np.ndarray, b: np.ndarray, vertex_count: int) -> np.ndarray:
    """int64 key of the undirected edge {a, b}, the same for both directions."""
    return np.minimum(a, b) * vertex_count + np.maximum(a, b)


def _edge_keys(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """(3F,) int64 undirected edge key of every half-edge."""
    return _edge_key(faces.reshape(-1), faces[:, [1, 2, 0]].reshape(-1), vertex_count)


def _edge_ids(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3F,) edge index of every half-edge and (E,) number of half-edges on each edge."""
    keys = _edge_keys(faces, int(faces.max()) + 1)
    _, edge_of, counts = np.unique(keys, return_inverse=True, return_counts=True)
    return edge_of.reshape(-1), counts


def _edge_face_pairs(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two half-edges (first, second) of every edge shared by exactly two faces."""
    edge_of, counts = _edge_ids(faces)
    order = np.argsort(edge_of, kind="stable")
    starts = (np.cumsum(counts) - counts)[counts == 2]
    return order[starts], order[starts + 1]


def _graph(rows: np.ndarray, cols: np.ndarray, size: int) -> coo_matrix:
    return coo_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(size, size))


def _normalized(vertices: np.ndarray) -> np.ndarray:
    """(N, 3) vertices moved and scaled so the bounding-box diagonal is 1 (0 if a point)."""
    low = vertices.min(axis=0)
    diagonal = float(np.linalg.norm(vertices.max(axis=0) - low))
    return (vertices - low) / diagonal if diagonal > 0.0 else np.zeros_like(vertices)


def _face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    return 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)


def _position(point: np.ndarray) -> str:
    return "({:.4g}, {:.4g}, {:.4g})".format(*np.asarray(point, dtype=float).tolist())


def _counted(count: int, singular: str, plural: str | None = None) -> str:
    """'1 hole', '2 holes'; ``plural`` replaces the last word when it is irregular."""
    if count == 1:
        return f"1 {singular}"
    words = singular.rsplit(" ", 1)
    last = plural if plural is not None else words[-1] + "s"
    return f"{count} {' '.join([*words[:-1], last])}"
