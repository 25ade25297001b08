"""Cutting a closed surface along a blade's swept surface, in rest coordinates: the skin opened
along the intersection curve, and cut faces that close every side (docs/cutting.md, "The cut
surface"; the reference algorithms, section 6).

The sweep of one stroke is the ruled surface between the blade's rest polylines, one per frame,
``(N + 1, B + 1, 3)``: quad ``(f, b)`` is split into the triangles ``(f, b), (f, b + 1),
(f + 1, b + 1)`` and ``(f, b), (f + 1, b + 1), (f + 1, b)``, as ``SweptSurface.append_ribbon``
splits it, with the normal ``~ blade x motion`` (the *front*). Its own 2-D parameters are
``u`` = distance along the blade's path (the mean over the blade's samples) and ``v`` = distance
along the blade, both in metres; each sweep triangle maps affinely between them and rest space.

1. *Push.* Surface vertices nearer the sweep than a tenth of their longest edge move along its
   normal to that distance, on their own side, so no vertex lies on the sweep and no crossing
   lies near a corner (no sliver, no degenerate crossing).
2. *Crossings.* Surface edges crossing sweep triangles give *edge points*, sweep edges crossing
   surface triangles *sweep points* (the curve's kinks and, on the sweep's boundary, its ends),
   both by the swept surface's watertight crossing rule. Each surface triangle and sweep
   triangle that meet share exactly two such points: one segment of the intersection curve.
   Points within 1 % of an edge of each other on one face are one; kinks inside a face are
   dropped (the curve takes the chord); a segment whose two ends are both the curve's ends is
   split at its middle.
3. *Skin.* Each crossed surface triangle is triangulated again (pythoncdt, in its barycentric
   coordinates, where its edges are exact lines) with its points and segments as constraints.
   Around each curve point the faces are split into sectors by the curve's edges, and each
   sector gets its own copy of the point: the lips, one per side.
4. *Cut faces.* The sweep's part inside the surface is triangulated in ``(u, v)`` (pythoncdt)
   with the curve segments and the sweep's boundary as constraints, plus interior points on a
   grid of ``spacing`` (none nearer than half of it to a constraint). Regions between
   constraints are kept where their triangles' centres lie inside the surface. Two copies,
   one per side with opposite winding, are welded to that side's lip copies; on the sweep's
   boundary inside the surface (the crack front of a partial incision) both copies share their
   vertices, so the wound is a closed slit.

The result is closed and consistently oriented wherever the input was and the sweep does not
cross itself: every side of a through-cut is a closed 2-manifold. A result that is not (checked
edge by edge) is refused with ``SurfaceCutError``; a degenerate crossing is retried with the
sweep moved by ``JITTER`` of its size.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pythoncdt as cdt
from numba import njit
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from metacut.errors import SimulationError
from metacut.geometry.surface_query import SurfaceQuery
from metacut.geometry.swept_surface import point_triangle_distance_sq, segment_crosses_triangle
from metacut.io.surface_mesh import CUT_FACE

#: Push distance (module docstring, step 1), as a fraction of the median surface edge.
PUSH_FRACTION = 0.1

#: The sweep is moved by this fraction of its size (random, seeded) to get past a degenerate
#: crossing, up to ``JITTER_ATTEMPTS`` times.
JITTER = 1e-7
JITTER_ATTEMPTS = 3

#: A curve point inside a face keeps each barycentric coordinate at least this (``_off_edges``).
EDGE_CLEARANCE = 0.01

#: Crossings closer than this fraction of the median surface edge are one point.
MERGE_FRACTION = 1e-2

#: Curve points nearer the sweep's boundary than this fraction of the spacing (in (u, v)) are
#: moved onto it.
SNAP_FRACTION = 1e-3

#: Points closer than this (m, in rest or in sweep parameters) are one point.
MERGE_DISTANCE = 1e-10


class SurfaceCutError(SimulationError):
    """The surface could not be cut consistently (a degenerate crossing)."""


class SurfaceCut(NamedTuple):
    """A surface cut by one stroke's sweep.

    Attributes:
        vertices: (V', 3) float64 rest positions, m: the input's (pushed ones moved), then the
            curve points' copies, then the cut faces' vertices.
        faces: (F', 3) int64, counter-clockwise seen from outside.
        face_materials: (F',) int64: the input's for skin faces, ``CUT_FACE`` for new ones.
        corner_uvs: (F', 3, 2) float64: the input's UVs (interpolated on split faces); on the
            new cut faces, their sweep parameters (m), for the cut texture's baking to replace.
        vertex_sources: (V',) int64 the input vertex each vertex is (-1 for new ones).
        moved: (V,) bool input vertices the push moved.
        new_cut_faces: (C,) int64 indices (into ``faces``) of this stroke's cut faces.
        rim_vertices: (R,) int64 the curve points' copies (on the lips).
        rim_params: (R, 2) float64 their sweep parameters, m.
        rim_uvs: (R, 2) float64 their UVs on the face they split, and
        rim_materials: (R,) int64 that face's material.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_materials: np.ndarray
    corner_uvs: np.ndarray
    vertex_sources: np.ndarray
    moved: np.ndarray
    new_cut_faces: np.ndarray
    rim_vertices: np.ndarray
    rim_params: np.ndarray
    rim_uvs: np.ndarray
    rim_materials: np.ndarray


class SweepGrid(NamedTuple):
    """One stroke's sweep as triangles with their 2-D parameters."""

    triangles: np.ndarray
    """(T, 3, 3) float64 rest triangles, m (degenerate ones included, never crossed)."""
    params: np.ndarray
    """(T, 3, 2) float64 the (u, v) of each corner, m."""
    edges: np.ndarray
    """(T, 3) int64 each triangle's edges (corner k to k + 1), into ``edge_params``."""
    edge_params: np.ndarray
    """(G, 2, 2) float64 the (u, v) of each edge's two ends."""
    edge_points: np.ndarray
    """(G, 2, 3) float64 rest positions of each edge's two ends, m."""
    boundary: np.ndarray
    """(G,) bool edges on the sweep's boundary (first and last polyline, tip and base path)."""
    u: np.ndarray
    """(N + 1,) float64 u of each polyline, m."""
    v: np.ndarray
    """(B + 1,) float64 v of each blade sample, m."""
    polylines: np.ndarray
    """(N + 1, B + 1, 3) the rest polylines (consecutive equal ones dropped), m."""


def sweep_grid(polylines: np.ndarray) -> SweepGrid:
    """The triangles, parameters and edges of the sweep between ``polylines`` ((N + 1, B + 1, 3)
    rest blade samples per frame, m); a polyline equal to the one before it is dropped."""
    polylines = np.asarray(polylines, dtype=np.float64)
    keep = np.ones(len(polylines), dtype=bool)
    keep[1:] = np.any(polylines[1:] != polylines[:-1], axis=(1, 2))
    p = polylines[keep]
    rows, cols = p.shape[0], p.shape[1]
    if rows < 2 or cols < 2:
        raise SurfaceCutError("a sweep needs two different blade polylines of two samples")
    step = np.linalg.norm(np.diff(p, axis=0), axis=2).mean(axis=1)
    u = np.concatenate([[0.0], np.cumsum(step)])
    v = np.linalg.norm(np.diff(p, axis=1), axis=2).mean(axis=0)
    v = np.concatenate([[0.0], np.cumsum(v)])
    f, b = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    f, b = f.ravel(), b.ravel()
    # corners of triangle A (f,b),(f,b+1),(f+1,b+1) and B (f,b),(f+1,b+1),(f+1,b)
    fa = np.stack([f, f, f + 1], axis=1)
    ba = np.stack([b, b + 1, b + 1], axis=1)
    fb = np.stack([f, f + 1, f + 1], axis=1)
    bb = np.stack([b, b + 1, b], axis=1)
    cf = np.stack([fa, fb], axis=1).reshape(-1, 3)
    cb = np.stack([ba, bb], axis=1).reshape(-1, 3)
    triangles = p[cf, cb]
    params = np.stack([u[cf], v[cb]], axis=2)
    node = cf * cols + cb  # grid node of each corner
    a = node
    c = np.roll(node, -1, axis=1)
    keys = np.sort(np.stack([a, c], axis=2), axis=2).reshape(-1, 2)
    unique, inverse = _unique_rows(keys, return_inverse=True)
    edges = inverse.reshape(-1, 3).astype(np.int64)
    count = np.bincount(inverse.ravel(), minlength=len(unique))
    nf, nb = unique // cols, unique % cols
    edge_params = np.stack([u[nf], v[nb]], axis=2)
    edge_points = p[nf, nb]
    return SweepGrid(
        triangles=triangles,
        params=params,
        edges=edges,
        edge_params=edge_params,
        edge_points=edge_points,
        boundary=count == 1,
        u=u,
        v=v,
        polylines=p,
    )


def sweep_points(grid: SweepGrid, params: np.ndarray) -> np.ndarray:
    """(M, 3) rest positions (m) of (M, 2) sweep parameters (clamped to the sweep)."""
    u, v = grid.u, grid.v
    cols = len(v)
    f = np.clip(np.searchsorted(u, params[:, 0], side="right") - 1, 0, len(u) - 2)
    b = np.clip(np.searchsorted(v, params[:, 1], side="right") - 1, 0, cols - 2)
    s = np.clip((params[:, 0] - u[f]) / (u[f + 1] - u[f]), 0.0, 1.0)
    t = np.clip((params[:, 1] - v[b]) / (v[b + 1] - v[b]), 0.0, 1.0)
    p = grid.polylines
    upper = t >= s  # triangle A: (f,b),(f,b+1),(f+1,b+1) holds t >= s
    p00, p11 = p[f, b], p[f + 1, b + 1]
    p01, p10 = p[f, b + 1], p[f + 1, b]
    return np.where(
        upper[:, None],
        p00 + t[:, None] * (p01 - p00) + s[:, None] * (p11 - p01),
        p00 + s[:, None] * (p10 - p00) + t[:, None] * (p11 - p10),
    )


def cut_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_materials: np.ndarray,
    corner_uvs: np.ndarray,
    polylines: np.ndarray,
    *,
    spacing: float,
    query: SurfaceQuery | None = None,
) -> SurfaceCut | None:
    """Cut the closed surface along the sweep between ``polylines`` (module docstring).

    Args:
        vertices: (V, 3) float64 rest surface, m. faces: (F, 3) int64, outward.
        face_materials: (F,) int64. corner_uvs: (F, 3, 2) float64.
        polylines: (N + 1, B + 1, 3) the stroke's rest blade polylines, m.
        spacing: cut-face point spacing, m.
        query: inside queries of this surface (built here when None).

    Returns:
        The cut surface, or None when the sweep does not meet the surface.

    Raises:
        SurfaceCutError: a crossing the rule cannot resolve (the message says where), even
            with the sweep moved by ``JITTER`` of its size (a blade sample lying exactly on
            a face's plane is such a crossing, as is a blade row along a face).
    """
    polylines = np.asarray(polylines, dtype=np.float64)
    size = float(np.ptp(polylines.reshape(-1, 3), axis=0).max())
    rng = np.random.default_rng(0)
    for attempt in range(JITTER_ATTEMPTS + 1):
        moved = polylines
        if attempt:
            moved = polylines + JITTER * size * rng.standard_normal(polylines.shape)
        try:
            return _cut_surface(vertices, faces, face_materials, corner_uvs, moved, spacing, query)
        except SurfaceCutError:
            if attempt == JITTER_ATTEMPTS:
                raise
    raise AssertionError("unreachable")


def _cut_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_materials: np.ndarray,
    corner_uvs: np.ndarray,
    polylines: np.ndarray,
    spacing: float,
    query: SurfaceQuery | None,
) -> SurfaceCut | None:
    if not np.any(polylines[1:] != polylines[:-1]):
        return None  # the blade did not move: no sweep
    grid = sweep_grid(polylines)
    normals, areas = _normals(grid.triangles)
    live = areas > 1e-12 * float(np.max(areas, initial=0.0))
    # the faces the cut can touch (boxes within reach of the sweep's): all the work is on
    # them, the rest of the surface is carried over as it is
    triangles = vertices[faces]
    all_edges = np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=2)
    reach = 2.0 * PUSH_FRACTION * float(all_edges.max(initial=0.0))
    sweep = grid.triangles[live]
    if len(sweep) == 0:
        return None
    lower, upper = sweep.min(axis=(0, 1)) - reach, sweep.max(axis=(0, 1)) + reach
    near = np.all((triangles.max(axis=1) >= lower) & (triangles.min(axis=1) <= upper), axis=1)
    sub = np.flatnonzero(near)
    if sub.size == 0:
        return None
    outside = np.flatnonzero(~near)
    all_faces_in = faces
    faces = faces[sub]
    edge_len = all_edges[sub]
    # each vertex by a tenth of its longest edge: a cut face's long triangles need more room
    # than the skin's (a crossing 0.3 mm from an 11 mm edge's end made a needle)
    longest = np.zeros(len(vertices))
    np.maximum.at(longest, faces.ravel(), np.repeat(edge_len.max(axis=1), 3))
    # the copies of a point (the two sides of an earlier cut) move together: by the largest
    used_here = np.unique(faces)
    _, same = np.unique(vertices[used_here], axis=0, return_inverse=True)
    same = same.reshape(-1)
    widest = np.zeros(same.max(initial=-1) + 1)
    np.maximum.at(widest, same, longest[used_here])
    push = np.zeros(len(vertices))
    push[used_here] = PUSH_FRACTION * widest[same]
    pushed, moved = _pushed(vertices, sweep, normals[live], push)
    pairs = _candidate_pairs(pushed, faces, grid.triangles, live, float(push.max()))
    if len(pairs) == 0:
        return None
    edges, face_edges = _edges(faces)
    merge = MERGE_FRACTION * float(np.median(edge_len))
    points = _crossings(pushed, faces, edges, face_edges, grid, pairs, merge)
    if points is None:
        return None
    points = _off_edges(points, pushed, faces)
    segments = points.segments
    # skin: split the crossed faces
    base = len(pushed)
    corner_uvs_all, face_materials_all = corner_uvs, face_materials
    corner_uvs, face_materials = corner_uvs[sub], face_materials[sub]
    split = _split_faces(pushed, faces, corner_uvs, face_edges, points, base)
    keep = np.ones(len(faces), dtype=bool)
    keep[split.parents_cut] = False
    all_faces = np.concatenate([faces[keep], split.faces])
    parents = np.concatenate([np.flatnonzero(keep), split.parents])
    all_uvs = np.concatenate([corner_uvs[keep], split.uvs])
    positions = np.concatenate([pushed, points.positions])
    curve_edges = segments[:, :2] + base
    copies, face_copy = _sectors(
        all_faces, curve_edges, base, len(points.positions), positions, segments, normals
    )
    # rewrite faces with their sector copies
    all_faces[face_copy[:, 0], face_copy[:, 1]] = face_copy[:, 2]
    vertex_count = base + len(points.positions) + len(copies.source_of_extra)
    vertex_positions = np.concatenate([positions, positions[copies.source_of_extra]])
    # cut faces
    if query is None:
        query = SurfaceQuery(vertices, all_faces_in)
    cut = _cut_faces(grid, points, query, spacing, pushed, faces, copies.front == copies.back)
    front_of = copies.front
    back_of = copies.back
    new_vertices = [vertex_positions]
    cut_faces = []
    cut_params = []
    next_vertex = vertex_count
    if cut is not None:
        tri, corner_point, cut_vertex_params, cut_vertex_positions, shared = cut
        count = len(cut_vertex_params)
        is_curve = np.zeros(count, dtype=bool)
        is_curve[tri[corner_point >= 0]] = True
        front_ids = np.full(count, -1, dtype=np.int64)
        back_ids = np.full(count, -1, dtype=np.int64)
        loose = np.flatnonzero(~is_curve)
        front_ids[loose] = next_vertex + np.arange(len(loose))
        next_vertex += len(loose)
        new_vertices.append(cut_vertex_positions[loose])
        doubled = loose[~shared[loose]]
        back_ids[loose] = front_ids[loose]
        back_ids[doubled] = next_vertex + np.arange(len(doubled))
        next_vertex += len(doubled)
        new_vertices.append(cut_vertex_positions[doubled])
        on_curve = corner_point >= 0
        point = np.maximum(corner_point, 0)
        front = np.where(on_curve, front_of[point], front_ids[tri])
        back = np.where(on_curve, back_of[point], back_ids[tri])[:, ::-1]
        cut_faces = [front, back]
        cut_params = [cut_vertex_params[tri], cut_vertex_params[tri][:, ::-1]]
    near_out = np.concatenate([all_faces, *cut_faces]) if cut_faces else all_faces
    _check_closed(faces, near_out)
    faces_out = np.concatenate([all_faces_in[outside], near_out])
    materials = np.concatenate(
        [
            face_materials_all[outside],
            face_materials[parents],
            np.full(sum(len(c) for c in cut_faces), CUT_FACE),
        ]
    ).astype(np.int64)
    uvs = np.concatenate([corner_uvs_all[outside], all_uvs, *cut_params])
    vertices_out = np.concatenate(new_vertices)
    sources = np.full(len(vertices_out), -1, dtype=np.int64)
    sources[:base] = np.arange(base)
    new_cut = np.arange(len(outside) + len(all_faces), len(faces_out), dtype=np.int64)
    rim = np.concatenate([copies.front, copies.back])
    rim_point = np.concatenate([np.arange(len(copies.front))] * 2)
    rim_point, rim = rim_point[rim >= 0], rim[rim >= 0]
    rim, first = np.unique(rim, return_index=True)
    rim_point = rim_point[first]
    # drop the curve points no face uses (kinks and merged crossings)
    used = np.zeros(len(vertices_out), dtype=bool)
    used[faces_out] = True
    used[:base] = True
    index = np.cumsum(used) - 1
    keep_rim = used[rim]
    rim, rim_point = rim[keep_rim], rim_point[keep_rim]
    return SurfaceCut(
        vertices=vertices_out[used],
        faces=index[faces_out].astype(np.int64),
        face_materials=materials,
        corner_uvs=uvs,
        vertex_sources=sources[used],
        moved=moved,
        new_cut_faces=new_cut,
        rim_vertices=index[rim].astype(np.int64),
        rim_params=points.params[rim_point],
        rim_uvs=split.point_uvs[rim_point],
        rim_materials=face_materials[points.face[rim_point]],  # the near faces' materials
    )


def _unique_rows(
    rows: np.ndarray,
    *,
    return_index: bool = False,
    return_inverse: bool = False,
    return_counts: bool = False,
) -> tuple[np.ndarray, ...] | np.ndarray:
    """``np.unique(rows, axis=0)`` for (M, 2) non-negative int64 rows, through one int64 key
    per row (a sort of M keys, where ``axis=0`` sorts M structured records: 10x slower)."""
    rows = np.asarray(rows, dtype=np.int64).reshape(-1, 2)
    width = int(rows[:, 1].max(initial=0)) + 1
    keys = rows[:, 0] * width + rows[:, 1]
    out = np.unique(
        keys, return_index=return_index, return_inverse=return_inverse, return_counts=return_counts
    )
    if not isinstance(out, tuple):
        out = (out,)
    unique = np.stack([out[0] // width, out[0] % width], axis=1)
    rest = tuple(a.reshape(-1) for a in out[1:])
    return (unique, *rest) if rest else unique


def _check_closed(before: np.ndarray, after: np.ndarray) -> None:
    """Refuse a cut of the faces ``before`` into the faces ``after`` that is not a consistently
    oriented 2-manifold with the same rim: every directed edge once, each inner one with its
    reverse, and the edges left without their reverse (where these faces meet the rest of the
    surface) those of ``before`` (a sweep running along an earlier cut at a small angle can
    give crossings this cutter cannot join up)."""
    rims = []
    for faces in (before, after):
        directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
        width = int(max(before.max(initial=0), after.max(initial=0))) + 1
        keys = np.sort(directed[:, 0] * width + directed[:, 1])
        if np.any(keys[1:] == keys[:-1]):
            raise SurfaceCutError("the cut surface would have an edge twice in one direction")
        reverse = (keys % width) * width + keys // width
        at = np.clip(np.searchsorted(keys, reverse), 0, len(keys) - 1)
        rims.append(np.sort(keys[keys[at] != reverse]))
    if len(rims[0]) != len(rims[1]) or np.any(rims[0] != rims[1]):
        raise SurfaceCutError("the cut surface would have an open edge")


# -- step 1: push -----------------------------------------------------------------------------


def _normals(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    area = np.linalg.norm(n, axis=1)
    return n / np.maximum(area, 1e-300)[:, None], 0.5 * area


def _pushed(
    vertices: np.ndarray, triangles: np.ndarray, normals: np.ndarray, push: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices within their ``push`` ((V,) m) of the triangles moved to it on their side
    (twice, for a vertex near two triangles), and which moved."""
    out = vertices.copy()
    moved = np.zeros(len(vertices), dtype=bool)
    if len(triangles) == 0:
        return out, moved
    centres = triangles.mean(axis=1)
    reach = float(np.linalg.norm(triangles - centres[:, None], axis=2).max()) + float(push.max())
    lower, upper = triangles.min(axis=(0, 1)) - reach, triangles.max(axis=(0, 1)) + reach
    near = np.flatnonzero(np.all((vertices >= lower) & (vertices <= upper), axis=1))
    if near.size == 0:
        return out, moved
    sweep_tree = cKDTree(centres)
    for _ in range(2):
        pairs = cKDTree(out[near]).sparse_distance_matrix(sweep_tree, reach, output_type="ndarray")
        if len(pairs) == 0:
            break
        vertex = near[pairs["i"].astype(np.int64)]
        triangle = pairs["j"].astype(np.int64)
        offset = _push_offsets(out, triangles, normals, vertex, triangle, push)
        hit = np.any(offset != 0.0, axis=1)
        if not hit.any():
            break
        out[hit] += offset[hit]
        moved |= hit
    return out, moved


@njit(cache=True)
def _push_offsets(points, triangles, normals, vertex, triangle, push):
    """(V, 3) move of each point: for its nearest triangle within its ``push``, along that
    triangle's normal to ``push`` on the point's side (the front for a point on it)."""
    count = points.shape[0]
    best = np.full(count, np.inf)
    which = np.full(count, -1, dtype=np.int64)
    for k in range(vertex.shape[0]):
        i, t = vertex[k], triangle[k]
        p = points[i]
        d = np.sqrt(point_triangle_distance_sq(p[0], p[1], p[2], triangles[t]))
        if d < best[i]:
            best[i] = d
            which[i] = t
    out = np.zeros((count, 3))
    for i in range(count):
        t = which[i]
        if t < 0 or best[i] >= push[i]:
            continue
        n = normals[t]
        side = (
            n[0] * (points[i, 0] - triangles[t, 0, 0])
            + n[1] * (points[i, 1] - triangles[t, 0, 1])
            + n[2] * (points[i, 2] - triangles[t, 0, 2])
        )
        target = push[i] if side >= 0.0 else -push[i]
        for a in range(3):
            out[i, a] = (target - side) * n[a]
    return out


# -- step 2: crossings ------------------------------------------------------------------------


def _candidate_pairs(
    vertices: np.ndarray, faces: np.ndarray, sweep: np.ndarray, live: np.ndarray, pad: float
) -> np.ndarray:
    """(M, 2) int64 (surface face, sweep triangle) whose bounding boxes overlap."""
    live_ids = np.flatnonzero(live)
    if live_ids.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    sw = sweep[live_ids]
    lo_s, hi_s = sw.min(axis=1), sw.max(axis=1)
    # faces with a vertex near the sweep's box (a face is smaller than the box's pad plus its
    # longest edge, which the box is widened by)
    tri = vertices[faces]
    lo_f, hi_f = tri.min(axis=1), tri.max(axis=1)
    inside = np.all((hi_f >= lo_s.min(axis=0) - pad) & (lo_f <= hi_s.max(axis=0) + pad), axis=1)
    near_faces = np.flatnonzero(inside)
    if near_faces.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    f, t = _box_overlaps(lo_f[near_faces], hi_f[near_faces], lo_s, hi_s)
    return np.stack([near_faces[f], live_ids[t]], axis=1)


@njit(cache=True)
def _box_overlaps(lo_a, hi_a, lo_b, hi_b):
    """Every (i, j) whose boxes ``[lo_a[i], hi_a[i]]`` and ``[lo_b[j], hi_b[j]]`` overlap
    (the b boxes sorted by their lower x, each a's scanned over those that can reach it)."""
    order = np.argsort(lo_b[:, 0])
    lower_x = lo_b[order, 0]
    width = 0.0
    for j in range(lo_b.shape[0]):
        width = max(width, hi_b[j, 0] - lo_b[j, 0])
    first = []
    second = []
    for i in range(lo_a.shape[0]):
        start = np.searchsorted(lower_x, lo_a[i, 0] - width)
        for r in range(start, lower_x.shape[0]):
            if lower_x[r] > hi_a[i, 0]:
                break
            j = order[r]
            if (
                hi_a[i, 0] >= lo_b[j, 0]
                and lo_a[i, 0] <= hi_b[j, 0]
                and hi_a[i, 1] >= lo_b[j, 1]
                and lo_a[i, 1] <= hi_b[j, 1]
                and hi_a[i, 2] >= lo_b[j, 2]
                and lo_a[i, 2] <= hi_b[j, 2]
            ):
                first.append(i)
                second.append(j)
    out_a = np.empty(len(first), dtype=np.int64)
    out_b = np.empty(len(first), dtype=np.int64)
    for k in range(len(first)):
        out_a[k] = first[k]
        out_b[k] = second[k]
    return out_a, out_b


def _edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(E, 2) undirected edges (low, high) and (F, 3) each face's edge from corner k to k+1."""
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    keys = np.sort(directed, axis=1)
    edges, inverse = _unique_rows(keys, return_inverse=True)
    return edges.astype(np.int64), inverse.reshape(-1, 3).astype(np.int64)


class _Points(NamedTuple):
    positions: np.ndarray  # (P, 3) m
    params: np.ndarray  # (P, 2) sweep (u, v), m
    face: np.ndarray  # (P,) a surface face the point lies on (its own for a sweep point)
    other_face: np.ndarray  # (P,) the edge's other face for an edge point, -1 otherwise
    sweep_edge: np.ndarray  # (P,) the sweep edge of a sweep point (or merged into it), else -1
    on_edge: np.ndarray  # (P,) surface edge of an edge point, -1 for a sweep point
    edge_param: np.ndarray  # (P,) parameter from the edge's low vertex to its high one
    segments: np.ndarray  # (Q, 4) int64: point, point, surface face, sweep triangle


@njit(cache=True)
def _segment_hits(starts, ends, triangles, segment_ids, triangle_ids):
    """For each (segment, triangle) pair: whether it crosses (the swept surface's rule), and
    the crossing's parameter along the segment."""
    count = segment_ids.shape[0]
    hit = np.zeros(count, dtype=np.bool_)
    param = np.zeros(count)
    for k in range(count):
        s = segment_ids[k]
        tri = triangles[triangle_ids[k]]
        p, q = starts[s], ends[s]
        if not segment_crosses_triangle(p[0], p[1], p[2], q[0], q[1], q[2], tri):
            continue
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        dp = n @ (p - tri[0])
        dq = n @ (q - tri[0])
        hit[k] = True
        param[k] = min(max(dp / (dp - dq), 0.0), 1.0) if dp != dq else 0.5
    return hit, param


def _crossings(
    vertices: np.ndarray,
    faces: np.ndarray,
    edges: np.ndarray,
    face_edges: np.ndarray,
    grid: SweepGrid,
    pairs: np.ndarray,
    merge: float,
) -> _Points | None:
    """The edge and sweep points of the face/sweep-triangle pairs, and the curve segments
    (points within ``merge`` m made one)."""
    face, tri = pairs[:, 0], pairs[:, 1]
    # edge points: surface edge x sweep triangle
    e_ids = face_edges[face].ravel()
    e_tri = np.repeat(tri, 3)
    key = _unique_rows(np.stack([e_ids, e_tri], axis=1))
    starts, ends = vertices[edges[:, 0]], vertices[edges[:, 1]]
    hit, s = _segment_hits(starts, ends, grid.triangles, key[:, 0], key[:, 1])
    e_key, e_s = key[hit], s[hit]
    e_pos = starts[e_key[:, 0]] + e_s[:, None] * (ends[e_key[:, 0]] - starts[e_key[:, 0]])
    e_param = _params_in_triangle(grid, e_key[:, 1], e_pos)
    # sweep points: sweep edge x surface face
    g_ids = grid.edges[tri].ravel()
    g_face = np.repeat(face, 3)
    key = _unique_rows(np.stack([g_ids, g_face], axis=1))
    tri_points = vertices[faces]
    g_start, g_end = grid.edge_points[:, 0], grid.edge_points[:, 1]
    hit, s = _segment_hits(g_start, g_end, tri_points, key[:, 0], key[:, 1])
    g_key, g_s = key[hit], s[hit]
    g_pos = g_start[g_key[:, 0]] + g_s[:, None] * (g_end[g_key[:, 0]] - g_start[g_key[:, 0]])
    ends_params = grid.edge_params[g_key[:, 0]]
    g_param = ends_params[:, 0] + g_s[:, None] * (ends_params[:, 1] - ends_params[:, 0])
    n_e, n_g = len(e_key), len(g_key)
    if n_e == 0:
        return None
    positions = np.concatenate([e_pos, g_pos])
    params = np.concatenate([e_param, g_param])
    # which (face, sweep triangle) pairs each point belongs to
    edge_faces = _edge_faces(face_edges, len(edges))
    owner_pairs = []
    owner_points = []
    for side in range(2):
        f = edge_faces[e_key[:, 0], side]
        ok = f >= 0
        owner_pairs.append(np.stack([f[ok], e_key[ok, 1]], axis=1))
        owner_points.append(np.flatnonzero(ok))
    sweep_edge_tris = _edge_faces(grid.edges, len(grid.edge_params))
    for side in range(2):
        t = sweep_edge_tris[g_key[:, 0], side]
        ok = t >= 0
        owner_pairs.append(np.stack([g_key[ok, 1], t[ok]], axis=1))
        owner_points.append(n_e + np.flatnonzero(ok))
    owner_pairs = np.concatenate(owner_pairs)
    owner_points = np.concatenate(owner_points)
    order = np.lexsort((owner_points, owner_pairs[:, 1], owner_pairs[:, 0]))
    owner_pairs, owner_points = owner_pairs[order], owner_points[order]
    unique, start, counts = _unique_rows(owner_pairs, return_index=True, return_counts=True)
    if np.any(counts != 2):
        bad = unique[counts != 2][0]
        raise SurfaceCutError(
            f"surface face {bad[0]} and sweep triangle {bad[1]} meet in "
            f"{counts[counts != 2][0]} crossings, not 2 (a degenerate crossing)"
        )
    segments = np.stack(
        [owner_points[start], owner_points[start + 1], unique[:, 0], unique[:, 1]], axis=1
    )
    point_face = np.concatenate([edge_faces[e_key[:, 0], 0], g_key[:, 1]])
    other_face = np.concatenate([edge_faces[e_key[:, 0], 1], np.full(n_g, -1, dtype=np.int64)])
    on_edge = np.concatenate([e_key[:, 0], np.full(n_g, -1, dtype=np.int64)])
    edge_param = np.concatenate([e_s, np.zeros(n_g)])
    sweep_edge = np.concatenate([np.full(n_e, -1, dtype=np.int64), g_key[:, 0]])
    points = _Points(
        positions,
        params,
        point_face,
        other_face,
        sweep_edge,
        on_edge,
        edge_param,
        segments.astype(np.int64),
    )
    return _split_lone_segments(_without_kinks(_merged(points, merge, grid), grid))


def _off_edges(points: _Points, vertices: np.ndarray, faces: np.ndarray) -> _Points:
    """Points inside a face (where the sweep's boundary crosses it) moved in from its edges to
    at least ``EDGE_CLEARANCE`` of each barycentric coordinate (by at most that fraction of
    the face): the blade's end a hair from an edge split the face into a needle of three
    points in a line (quality 1e-15). Their sweep parameters stay."""
    inner = np.flatnonzero(points.on_edge < 0)
    if inner.size == 0:
        return points
    tri = vertices[faces[points.face[inner]]]
    coords = _barycentric_all(tri, points.positions[inner])
    weights = np.column_stack([1.0 - coords.sum(axis=1), coords])
    close = weights.min(axis=1) < EDGE_CLEARANCE
    if not close.any():
        return points
    moved = (1.0 - 3.0 * EDGE_CLEARANCE) * weights[close] + EDGE_CLEARANCE
    positions = points.positions.copy()
    positions[inner[close]] = np.einsum("ik,ikd->id", moved, tri[close])
    return points._replace(positions=positions)


def _split_lone_segments(points: _Points) -> _Points:
    """A segment whose two ends are both the curve's ends (a blade corner poking through one
    face) split at its midpoint: with one copy at each end, the opened slit would be a single
    edge of four faces."""
    segs = points.segments
    degree = np.bincount(segs[:, :2].ravel(), minlength=len(points.positions))
    lone = np.flatnonzero((degree[segs[:, 0]] == 1) & (degree[segs[:, 1]] == 1))
    if lone.size == 0:
        return points
    a, b = segs[lone, 0], segs[lone, 1]
    first = len(points.positions)
    middle = first + np.arange(len(lone))
    halves = np.concatenate(
        [
            np.stack([a, middle, segs[lone, 2], segs[lone, 3]], axis=1),
            np.stack([middle, b, segs[lone, 2], segs[lone, 3]], axis=1),
        ]
    )
    rest = np.delete(segs, lone, axis=0)
    none = np.full(len(lone), -1, dtype=np.int64)
    return _Points(
        np.concatenate([points.positions, 0.5 * (points.positions[a] + points.positions[b])]),
        np.concatenate([points.params, 0.5 * (points.params[a] + points.params[b])]),
        np.concatenate([points.face, segs[lone, 2]]),
        np.concatenate([points.other_face, none]),
        np.concatenate([points.sweep_edge, none]),
        np.concatenate([points.on_edge, none]),
        np.concatenate([points.edge_param, np.zeros(len(lone))]),
        np.concatenate([rest, halves]),
    )


def _without_kinks(points: _Points, grid: SweepGrid) -> _Points:
    """The curve with its kinks inside faces (where an inner sweep edge crosses a face)
    dropped: the two segments through such a point become one chord of the face. A kink of a
    flat sweep lies on the chord, and kept, it made a cut-face triangle of three collinear
    points; the chord lies within 1/8 of the face's size of the curve for a sweep that turns
    less than 45 degrees across a face."""
    inner = (points.sweep_edge >= 0) & (points.on_edge < 0)
    inner &= ~grid.boundary[np.maximum(points.sweep_edge, 0)]
    if not inner.any():
        return points
    segs = [list(map(int, row)) for row in points.segments]
    alive = [True] * len(segs)
    at: dict[int, list[int]] = {}
    for q, (a, b, _, _) in enumerate(segs):
        at.setdefault(a, []).append(q)
        at.setdefault(b, []).append(q)
    for p in np.flatnonzero(inner):
        qs = [q for q in at.get(int(p), []) if alive[q]]
        if len(qs) != 2 or segs[qs[0]][2] != segs[qs[1]][2]:
            continue
        q0, q1 = qs
        a = segs[q0][0] if segs[q0][1] == p else segs[q0][1]
        b = segs[q1][0] if segs[q1][1] == p else segs[q1][1]
        if a == b:
            continue
        alive[q0] = alive[q1] = False
        segs.append([a, b, segs[q0][2], segs[q0][3]])
        alive.append(True)
        q = len(segs) - 1
        for end in (a, b):
            at[end] = [r for r in at[end] if alive[r]] + [q]
    kept = np.array([row for row, keep in zip(segs, alive, strict=True) if keep], dtype=np.int64)
    return points._replace(segments=kept.reshape(-1, 4))


def _merged(points: _Points, distance: float, grid: SweepGrid) -> _Points:
    """The points within ``distance`` of each other made one (an edge point where there is
    one: a blade row crossing the surface at an edge gives an edge point and a sweep point at
    the same place), the segments between them dropped."""
    pairs = cKDTree(points.positions).query_pairs(distance, output_type="ndarray")
    if len(pairs) == 0:
        return points
    # only points on one face or on its edges (coincident copies of an earlier cut face,
    # one per piece, stay apart)
    faces_of = np.stack([points.face, points.other_face], axis=1)
    a, b = faces_of[pairs[:, 0]], faces_of[pairs[:, 1]]
    share = (a[:, :1] == b) | ((a[:, 1:] == b) & (a[:, 1:] >= 0))
    pairs = pairs[share.any(axis=1)]
    if len(pairs) == 0:
        return points
    n = len(points.positions)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    # a cluster with crossings of two different edges (near a corner) is left as it is
    on = np.flatnonzero(points.on_edge >= 0)
    cluster_edges = np.unique(np.stack([labels[on], points.on_edge[on]], axis=1), axis=0)
    clusters, edge_counts = np.unique(cluster_edges[:, 0], return_counts=True)
    apart = np.isin(labels, clusters[edge_counts > 1])
    labels = np.where(apart, labels.max() + 1 + np.arange(n), labels)
    labels = np.unique(labels, return_inverse=True)[1].reshape(-1)
    # representative: the cluster's edge point (sweep points sort after edge points)
    rank = np.where(points.on_edge >= 0, 0, 1)
    order = np.lexsort((np.arange(n), rank, labels))
    first = np.ones(n, dtype=bool)
    first[1:] = labels[order][1:] != labels[order][:-1]
    representative = np.empty(labels.max() + 1, dtype=np.int64)
    representative[labels[order][first]] = order[first]
    kept = representative
    new_index = np.full(n, -1, dtype=np.int64)
    new_index[kept] = np.arange(len(kept))
    remap = new_index[representative[labels]]
    segs = points.segments.copy()
    segs[:, :2] = remap[segs[:, :2]]
    segs = segs[segs[:, 0] != segs[:, 1]]
    # a cluster's sweep parameters and sweep edge are a sweep point's where it has one (they
    # lie exactly on the sweep's edges, its boundary included)
    params = points.params[kept].copy()
    sweep_edge = points.sweep_edge[kept].copy()
    swept = np.flatnonzero(points.sweep_edge >= 0)
    on_boundary = grid.boundary[points.sweep_edge[swept]]
    swept = swept[np.argsort(on_boundary, kind="stable")]  # the boundary's last: they win
    params[remap[swept]] = points.params[swept]
    sweep_edge[remap[swept]] = points.sweep_edge[swept]
    return _Points(
        points.positions[kept],
        params,
        points.face[kept],
        points.other_face[kept],
        sweep_edge,
        points.on_edge[kept],
        points.edge_param[kept],
        segs,
    )


def _edge_faces(face_edges: np.ndarray, edge_count: int) -> np.ndarray:
    """(E, 2) the (at most two) faces of each edge, -1 where there is none."""
    out = np.full((edge_count, 2), -1, dtype=np.int64)
    flat = face_edges.ravel()
    owner = np.repeat(np.arange(len(face_edges)), face_edges.shape[1])
    order = np.argsort(flat, kind="stable")
    flat, owner = flat[order], owner[order]
    first = np.ones(len(flat), dtype=bool)
    first[1:] = flat[1:] != flat[:-1]
    out[flat[first], 0] = owner[first]
    out[flat[~first], 1] = owner[~first]
    return out


def _params_in_triangle(grid: SweepGrid, triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M, 2) sweep parameters of points lying on the given sweep triangles."""
    coords = _barycentric_all(grid.triangles[triangles], points)
    pr = grid.params[triangles]
    return pr[:, 0] + coords[:, :1] * (pr[:, 1] - pr[:, 0]) + coords[:, 1:] * (pr[:, 2] - pr[:, 0])


# -- step 3: the skin -------------------------------------------------------------------------


class _Split(NamedTuple):
    faces: np.ndarray  # (S, 3) new faces, vertex ids (curve points from ``base``)
    parents: np.ndarray  # (S,) the face each came from
    uvs: np.ndarray  # (S, 3, 2)
    parents_cut: np.ndarray  # the faces replaced
    point_uvs: np.ndarray  # (P, 2) each curve point's UV on its face


def _split_faces(
    vertices: np.ndarray,
    faces: np.ndarray,
    corner_uvs: np.ndarray,
    face_edges: np.ndarray,
    points: _Points,
    base: int,
) -> _Split:
    """Each crossed face triangulated again with its curve points and segments (pythoncdt in
    barycentric coordinates)."""
    segs = points.segments.tolist()
    by_face: dict[int, list[int]] = {}
    for q, (_, _, f, _) in enumerate(segs):
        by_face.setdefault(f, []).append(q)
    edge_points: dict[int, list[int]] = {}
    on_edge = points.on_edge.tolist()
    edge_param = points.edge_param.tolist()
    for p in np.flatnonzero(points.on_edge >= 0).tolist():
        edge_points.setdefault(on_edge[p], []).append(p)
        # both faces of the edge take the point, the one the curve does not enter too (a
        # blade's end on the edge): no T-junction
        for f in (int(points.face[p]), int(points.other_face[p])):
            if f >= 0:
                by_face.setdefault(f, [])
    inner = _barycentric_all(vertices[faces[points.face]], points.positions).tolist()
    split = np.array(sorted(by_face), dtype=np.int64)
    face_list = dict(zip(split.tolist(), faces[split].tolist(), strict=True))
    face_edge_list = dict(zip(split.tolist(), face_edges[split].tolist(), strict=True))
    all_ids: list[int] = []
    all_coords: list[tuple[float, float]] = []
    all_faces: list[np.ndarray] = []
    all_parents: list[np.ndarray] = []
    local_parent: list[int] = []
    for f, seg_ids in by_face.items():
        corners = face_list[f]
        # reference coordinates of every point on this face
        local: dict[int, int] = {}  # point -> local index
        coords = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]
        boundary: list[list[int]] = [[0], [1], [2]]  # per edge k (corner k -> k+1): local ids
        for k in range(3):
            lo = min(corners[k], corners[(k + 1) % 3])
            ts = []
            for p in edge_points.get(face_edge_list[f][k], ()):
                s = edge_param[p]
                ts.append((s if corners[k] == lo else 1.0 - s, p))  # from corner k
            ts.sort()
            for t, p in ts:
                local[p] = len(coords)
                coords.append(_edge_coordinate(k, t))
                boundary[k].append(local[p])
        for q in seg_ids:
            for p in segs[q][:2]:
                if p not in local:
                    local[p] = len(coords)
                    coords.append(inner[p])
        ring = boundary[0] + boundary[1] + boundary[2]
        constraint = [(ring[i], ring[(i + 1) % len(ring)]) for i in range(len(ring))]
        constraint += [(local[segs[q][0]], local[segs[q][1]]) for q in seg_ids]
        triangles = _triangulate(
            np.array(coords, dtype=np.float64), np.array(constraint, dtype=np.uint32), f
        )
        ids = [*corners, *(base + p for p in local)]
        offset = len(all_ids)
        all_ids.extend(ids)
        all_coords.extend(coords)
        all_faces.append(triangles + offset)
        all_parents.append(np.full(len(triangles), f, dtype=np.int64))
        local_parent.extend([f] * len(ids))
    # corner UVs: each corner's barycentric blend of its parent face's UVs
    ids = np.array(all_ids, dtype=np.int64)
    xy = np.array(all_coords, dtype=np.float64).reshape(-1, 2)
    weights = np.stack([1.0 - xy[:, 0] - xy[:, 1], xy[:, 0], xy[:, 1]], axis=1)
    local_uvs = np.einsum("ik,ikd->id", weights, corner_uvs[np.array(local_parent, dtype=np.int64)])
    local_faces = np.concatenate(all_faces)
    point_uvs = np.zeros((len(points.positions), 2))
    curve = ids >= base
    point_uvs[ids[curve] - base] = local_uvs[curve]
    return _Split(
        faces=ids[local_faces],
        parents=np.concatenate(all_parents),
        uvs=local_uvs[local_faces],
        parents_cut=split,
        point_uvs=point_uvs,
    )


def _edge_coordinate(k: int, t: float) -> tuple[float, float]:
    """Reference coordinates of the point at ``t`` from corner k on edge k -> k + 1, exact on
    the edge's line (on the third edge x + y = 1 holds exactly)."""
    if k == 0:
        return (t, 0.0)
    if k == 2:
        return (0.0, 1.0 - t)
    if t <= 0.5:  # from (1, 0) toward (0, 1)
        x = 1.0 - t
        return (x, 1.0 - x)
    y = t
    return (1.0 - y, y)


def _barycentric_all(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M, 2) the coordinates (along edges 0-1 and 0-2, clipped to [0, 1]) of (M, 3) points
    in their (M, 3, 3) triangles."""
    e1, e2 = triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    d = points - triangles[:, 0]
    d11 = np.einsum("ij,ij->i", e1, e1)
    d12 = np.einsum("ij,ij->i", e1, e2)
    d22 = np.einsum("ij,ij->i", e2, e2)
    d1 = np.einsum("ij,ij->i", d, e1)
    d2 = np.einsum("ij,ij->i", d, e2)
    det = d11 * d22 - d12 * d12
    beta = (d22 * d1 - d12 * d2) / det
    gamma = (d11 * d2 - d12 * d1) / det
    return np.clip(np.stack([beta, gamma], axis=1), 0.0, 1.0)


def _triangulate(xy: np.ndarray, constraints: np.ndarray, where: object) -> np.ndarray:
    """(T, 3) counter-clockwise triangles of the polygon bounded by the constraints."""
    t = cdt.Triangulation(
        cdt.VertexInsertionOrder.AS_PROVIDED, cdt.IntersectingConstraintEdges.NOT_ALLOWED, 0.0
    )
    try:
        t.insert_vertices(np.ascontiguousarray(xy))
        t.insert_edges(np.ascontiguousarray(constraints))
        t.erase_outer_triangles()
    except Exception as error:
        raise SurfaceCutError(f"triangulating {where} failed: {error}") from error
    if t.vertices_count() != len(xy):
        raise SurfaceCutError(f"triangulating {where} merged points (a degenerate crossing)")
    return np.asarray(t.triangles_array()["vertices"], dtype=np.int64)


class _Copies(NamedTuple):
    front: np.ndarray  # (P,) the copy of each curve point on the sweep's front side
    back: np.ndarray  # (P,) ... on its back side
    source_of_extra: np.ndarray  # (extra,) the vertex each extra copy copies


def _sectors(
    faces: np.ndarray,
    curve_edges: np.ndarray,
    base: int,
    point_count: int,
    positions: np.ndarray,
    segments: np.ndarray,
    sweep_normals: np.ndarray,
) -> tuple[_Copies, np.ndarray]:
    """Split the faces around each curve point into sectors at the curve's edges; each sector
    gets a copy of the point (the most frontal keeps the point itself).

    Returns the copies, and (C, 3) int64 rows (face, corner, vertex) of the face corners to
    rewrite with them."""
    vertex_count = len(positions) + 1
    flat = faces.ravel()
    corners = np.flatnonzero(flat >= base)
    face = corners // 3
    k = corners % 3
    v = flat[corners]
    # each corner's two edges at its curve point; a pair of corners sharing such an edge lie
    # in one sector unless it is a curve edge
    x = np.concatenate([faces[face, (k + 1) % 3], faces[face, (k + 2) % 3]])
    owner = np.tile(np.arange(len(corners)), 2)
    keys = np.tile(v, 2) * vertex_count + x
    a, b = curve_edges[:, 0], curve_edges[:, 1]
    curve_keys = np.concatenate([a * vertex_count + b, b * vertex_count + a])
    curve_segment = np.tile(np.arange(len(curve_edges)), 2)
    order = np.argsort(curve_keys, kind="stable")
    curve_keys, curve_segment = curve_keys[order], curve_segment[order]
    at = np.clip(np.searchsorted(curve_keys, keys), 0, max(len(curve_keys) - 1, 0))
    on_curve = (curve_keys[at] == keys) if len(curve_keys) else np.zeros(len(keys), bool)
    sort = np.argsort(keys, kind="stable")
    same = keys[sort][1:] == keys[sort][:-1]
    join = same & ~on_curve[sort][1:]
    left, right = owner[sort][:-1][join], owner[sort][1:][join]
    n = len(corners)
    graph = coo_matrix((np.ones(len(left)), (left, right)), shape=(n, n))
    sector_count, sector = connected_components(graph, directed=False)
    # side of each sector: its faces next to the curve, against the sweep's normal there
    votes = np.zeros(sector_count)
    voting = np.flatnonzero(on_curve)
    corner_of = owner[voting]
    normal = sweep_normals[segments[curve_segment[at[voting]], 3]]
    centre = positions[faces[face[corner_of]]].mean(axis=1)
    offset = centre - positions[v[corner_of]]
    np.add.at(votes, sector[corner_of], np.einsum("ij,ij->i", normal, offset))
    sector_vertex = np.zeros(sector_count, dtype=np.int64)
    sector_vertex[sector] = v
    rank_order = np.lexsort((-votes, sector_vertex))
    ordered_vertex = sector_vertex[rank_order]
    first = np.ones(sector_count, dtype=bool)
    first[1:] = ordered_vertex[1:] != ordered_vertex[:-1]
    last = np.ones(sector_count, dtype=bool)
    last[:-1] = first[1:]
    copy_id = np.empty(sector_count, dtype=np.int64)
    extra = rank_order[~first]
    copy_id[rank_order[first]] = ordered_vertex[first]
    copy_id[extra] = base + point_count + np.arange(len(extra))
    front = np.full(point_count, -1, dtype=np.int64)
    back = np.full(point_count, -1, dtype=np.int64)
    front[ordered_vertex[first] - base] = copy_id[rank_order[first]]
    back[ordered_vertex[last] - base] = copy_id[rank_order[last]]
    rewrite = copy_id[sector] != v
    copies = _Copies(
        front=front,
        back=back,
        source_of_extra=sector_vertex[extra],
    )
    return copies, np.stack([face[rewrite], k[rewrite], copy_id[sector][rewrite]], axis=1)


# -- step 4: cut faces ------------------------------------------------------------------------


def _cut_faces(
    grid: SweepGrid,
    points: _Points,
    query: SurfaceQuery,
    spacing: float,
    vertices: np.ndarray,
    faces: np.ndarray,
    single: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The sweep's part inside the surface, triangulated in (u, v) (``single``: (P,) bool the
    curve points with one copy, both sides').

    Returns (T, 3) CCW triangles over the cut-face points, each point's curve point (-1 if
    none), their (u, v) and rest positions, and whether each lies on the sweep's boundary
    (shared by both sides); None when nothing of the sweep is inside."""
    segs = points.segments
    # the curve's points (on a segment), merged where they coincide in (u, v); a crossing
    # whose segments merged away is no corner of a cut face
    in_curve = np.zeros(len(points.params), dtype=bool)
    in_curve[segs[:, :2].ravel()] = True
    u, v = grid.u, grid.v
    box = np.array([[u[0], v[0]], [u[-1], v[0]], [u[-1], v[-1]], [u[0], v[-1]]])
    on_boundary = (points.sweep_edge >= 0) & grid.boundary[np.maximum(points.sweep_edge, 0)]
    params, snapped = _snapped_to_box(points.params, box, SNAP_FRACTION * spacing)
    on_boundary |= snapped & in_curve
    ids = np.flatnonzero(in_curve)
    group = np.full(len(params), -1, dtype=np.int64)
    group[ids] = _merge(params[ids])
    g_count = int(group.max()) + 1
    g_param = np.zeros((g_count, 2))
    g_param[group[ids]] = params[ids]
    curve = _unique_rows(np.sort(group[segs[:, :2]], axis=1))
    curve = curve[curve[:, 0] != curve[:, 1]]
    # the sweep's boundary, split at the curve points on it
    degree = np.bincount(segs[:, :2].ravel(), minlength=len(params))
    if np.any((degree == 1) & ~on_boundary):
        raise SurfaceCutError(
            "the intersection curve ends inside the sweep (a degenerate crossing)"
        )
    boundary_points = np.flatnonzero(in_curve & on_boundary)
    nodes = _grid_boundary(u, v)
    ring = np.concatenate([nodes, params[boundary_points]])
    ring_ids = np.concatenate([np.full(len(nodes), -1), group[boundary_points]])
    order = np.argsort(_box_parameter(ring, box), kind="stable")
    ring, ring_ids = ring[order], ring_ids[order].astype(np.int64)
    # vertices: curve groups, then boundary grid points, then interior samples
    xy = [g_param]
    new_ring = np.where(ring_ids >= 0, ring_ids, 0)
    loose_ring = np.flatnonzero(ring_ids < 0)
    new_ring[loose_ring] = g_count + np.arange(len(loose_ring))
    xy.append(ring[loose_ring])
    ring_edges = np.stack([new_ring, np.roll(new_ring, -1)], axis=1)
    ring_edges = ring_edges[ring_edges[:, 0] != ring_edges[:, 1]]
    samples = _interior_samples(grid, spacing, np.concatenate([g_param, ring]), curve, g_param)
    if len(samples):
        inside = query.contains(sweep_points(grid, samples))
        samples = samples[inside]
    xy.append(samples)
    xy = np.concatenate(xy)
    xy_merged, remap = _dedupe(xy)
    constraints = np.concatenate([curve, ring_edges])
    constraints = remap[constraints]
    constraints = constraints[constraints[:, 0] != constraints[:, 1]]
    constraints = _unique_rows(np.sort(constraints, axis=1))
    triangles = _triangulate(xy_merged, constraints.astype(np.uint32), "a cut face")
    if len(triangles) == 0:
        return None
    # regions between constraints, kept where inside
    labels = _regions(triangles, constraints)
    centres = xy_merged[triangles].mean(axis=1)
    inside = query.contains(sweep_points(grid, centres))
    region_count = int(labels.max()) + 1
    votes = np.bincount(labels, weights=np.where(inside, 1.0, -1.0), minlength=region_count)
    keep = votes[labels] > 0.0
    triangles = triangles[keep]
    if len(triangles) == 0:
        return None
    used = np.unique(triangles)
    local = np.full(len(xy_merged), -1, dtype=np.int64)
    local[used] = np.arange(len(used))
    vertex_group = np.full(len(xy_merged), -1, dtype=np.int64)
    vertex_group[remap[:g_count]] = np.arange(g_count)
    corner_point = _corner_points(
        triangles, vertex_group, group, points, grid, xy_merged, vertices, faces
    )
    vertex_params = xy_merged[used]
    shared = np.zeros(len(used), dtype=bool)
    ring_vertices = np.unique(remap[new_ring])
    shared[np.isin(used, ring_vertices)] = True
    triangles, corner_point, vertex_params, shared = _split_shared_chords(
        local[triangles], corner_point, vertex_params, shared, single
    )
    positions = sweep_points(grid, vertex_params)
    return triangles, corner_point, vertex_params, positions, shared


def _split_shared_chords(
    triangles: np.ndarray,
    corner_point: np.ndarray,
    params: np.ndarray,
    shared: np.ndarray,
    single: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split at its midpoint every inner edge between two vertices both sides share (on the
    crack front, or a lip's end): its two copies would be one edge of four faces."""
    corner_shared = np.where(corner_point >= 0, single[np.maximum(corner_point, 0)], False)
    corner_shared |= (corner_point < 0) & shared[triangles]
    edges = np.stack([triangles, np.roll(triangles, -1, axis=1)], axis=2).reshape(-1, 2)
    both = (corner_shared & np.roll(corner_shared, -1, axis=1)).ravel()
    keys = np.sort(edges[both], axis=1)
    keys, counts = _unique_rows(keys, return_counts=True)
    chords = keys[counts == 2]
    if len(chords) == 0:
        return triangles, corner_point, params, shared
    tris = triangles.tolist()
    points = corner_point.tolist()
    new_params = [params]
    count = len(params)
    for a, b in chords:
        m = count
        count += 1
        new_params.append(0.5 * (params[a] + params[b])[None])
        for t in range(len(tris)):
            tri = tris[t]
            for k in range(3):
                x, y = tri[k], tri[(k + 1) % 3]
                if {x, y} == {a, b}:
                    z = tri[(k + 2) % 3]
                    pz = points[t][(k + 2) % 3]
                    px, py = points[t][k], points[t][(k + 1) % 3]
                    tris[t] = [x, m, z]
                    points[t] = [px, -1, pz]
                    tris.append([m, y, z])
                    points.append([-1, py, pz])
                    break
    return (
        np.array(tris, dtype=np.int64),
        np.array(points, dtype=np.int64),
        np.concatenate(new_params),
        np.concatenate([shared, np.zeros(count - len(shared), dtype=bool)]),
    )


def _corner_points(
    triangles: np.ndarray,
    vertex_group: np.ndarray,
    group: np.ndarray,
    points: _Points,
    grid: SweepGrid,
    xy: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
) -> np.ndarray:
    """(T, 3) the curve point at each corner of the kept cut-face triangles (-1 where none).

    Where the sweep crosses an earlier cut face, the two coincident copies of that face (one
    per side of the earlier cut) give two curve points at one (u, v): each triangle takes the
    copy whose face (both faces, for a point on a lip) its centre lies most behind."""
    corner_group = vertex_group[triangles]
    members = np.argsort(group, kind="stable")
    starts = np.searchsorted(group[members], np.arange(group.max() + 2))
    sizes = np.diff(starts)
    safe = np.maximum(corner_group, 0)
    corner_point = np.where(corner_group >= 0, members[starts[safe]], -1)
    doubled = (corner_group >= 0) & (sizes[safe] > 1)
    if not doubled.any():
        return corner_point
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1), 1e-300)[:, None]
    rows = np.flatnonzero(doubled.any(axis=1))
    centres = sweep_points(grid, xy[triangles[rows]].mean(axis=1))
    centre_of = dict(zip(rows.tolist(), centres, strict=True))
    for t, k in zip(*np.nonzero(doubled), strict=True):
        g = corner_group[t, k]
        candidates = members[starts[g] : starts[g + 1]]
        offset = centre_of[int(t)] - points.positions[candidates]
        side = np.einsum("ij,ij->i", normals[points.face[candidates]], offset)
        other = points.other_face[candidates]
        # on an edge (a lip), inside lies behind both of its faces
        beyond = np.einsum("ij,ij->i", normals[np.maximum(other, 0)], offset)
        side = np.where(other >= 0, np.maximum(side, beyond), side)
        corner_point[t, k] = candidates[int(np.argmin(side))]
    return corner_point


def _snapped_to_box(
    params: np.ndarray, box: np.ndarray, distance: float
) -> tuple[np.ndarray, np.ndarray]:
    """(P, 2) parameters with those within ``distance`` of the sweep's boundary moved onto it,
    and which moved: a crossing a hair from the boundary made a cut-face triangle of three
    points in a line with two of the boundary's."""
    out = params.copy()
    gaps = np.stack(
        [
            params[:, 1] - box[0, 1],
            box[1, 0] - params[:, 0],
            box[2, 1] - params[:, 1],
            params[:, 0] - box[0, 0],
        ],
        axis=1,
    )
    side = np.argmin(gaps, axis=1)
    near = (gaps[np.arange(len(params)), side] < distance) & (
        gaps[np.arange(len(params)), side] > 0.0
    )
    for k, (axis, value) in enumerate(
        ((1, box[0, 1]), (0, box[1, 0]), (1, box[2, 1]), (0, box[0, 0]))
    ):
        move = near & (side == k)
        out[move, axis] = value
    return out, near


def _grid_boundary(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(M, 2) the grid's boundary nodes in (u, v)."""
    bottom = np.stack([u, np.full(len(u), v[0])], axis=1)
    right = np.stack([np.full(len(v) - 2, u[-1]), v[1:-1]], axis=1)
    top = np.stack([u[::-1], np.full(len(u), v[-1])], axis=1)
    left = np.stack([np.full(len(v) - 2, u[0]), v[-2:0:-1]], axis=1)
    return np.concatenate([bottom, right, top, left])


def _box_parameter(params: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Position of boundary points along the box's counter-clockwise perimeter (0 at its
    lower-left corner)."""
    w = box[1, 0] - box[0, 0]
    h = box[2, 1] - box[1, 1]
    x = params[:, 0] - box[0, 0]
    y = params[:, 1] - box[0, 1]
    dist = np.stack([np.abs(y), np.abs(x - w), np.abs(y - h), np.abs(x)], axis=1)
    side = np.argmin(dist, axis=1)
    along = np.choose(side, [x, w + y, w + h + (w - x), 2 * w + h + (h - y)])
    return along


def _interior_samples(
    grid: SweepGrid, spacing: float, fixed: np.ndarray, curve: np.ndarray, g_param: np.ndarray
) -> np.ndarray:
    """A grid of (u, v) points of ``spacing`` over the sweep, none nearer than half a spacing
    to a fixed point or to a curve segment."""
    u, v = grid.u, grid.v
    nu = max(int(np.ceil((u[-1] - u[0]) / spacing)), 1)
    nv = max(int(np.ceil((v[-1] - v[0]) / spacing)), 1)
    if nu < 2 or nv < 2:
        return np.zeros((0, 2))
    gu = np.linspace(u[0], u[-1], nu + 1)[1:-1]
    gv = np.linspace(v[0], v[-1], nv + 1)[1:-1]
    samples = np.stack(np.meshgrid(gu, gv, indexing="ij"), axis=-1).reshape(-1, 2)
    if len(samples) == 0:
        return samples
    a, b = g_param[curve[:, 0]], g_param[curve[:, 1]]
    lengths = np.linalg.norm(b - a, axis=1)
    steps = np.maximum(np.ceil(lengths / (0.25 * spacing)).astype(np.int64), 1)
    t = np.concatenate([np.arange(n) / n for n in steps])
    along = np.repeat(a, steps, axis=0) + t[:, None] * np.repeat(b - a, steps, axis=0)
    blockers = np.concatenate([fixed, along])
    distance, _ = cKDTree(blockers).query(samples)
    return samples[distance >= 0.5 * spacing]


def _merge(params: np.ndarray) -> np.ndarray:
    """(P,) group of each point: points within ``MERGE_DISTANCE`` share one (numbered from 0)."""
    pairs = cKDTree(params).query_pairs(MERGE_DISTANCE, output_type="ndarray")
    n = len(params)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64)


def _dedupe(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points merged where within ``MERGE_DISTANCE``: the kept ones and the map to them."""
    labels = _merge(xy)
    _, first = np.unique(labels, return_index=True)
    return xy[first], labels


def _regions(triangles: np.ndarray, constraints: np.ndarray) -> np.ndarray:
    """(T,) region of each triangle: triangles joined across edges that are no constraint."""
    edges = np.sort(np.stack([triangles, np.roll(triangles, -1, axis=1)], axis=2), axis=2)
    width = int(triangles.max(initial=0)) + 1
    keys = (edges[..., 0] * width + edges[..., 1]).ravel()
    fixed = constraints[:, 0] * width + constraints[:, 1]
    owner = np.repeat(np.arange(len(triangles)), 3)
    free = ~np.isin(keys, fixed)
    keys, owner = keys[free], owner[free]
    order = np.argsort(keys, kind="stable")
    keys, owner = keys[order], owner[order]
    same = keys[1:] == keys[:-1]
    a, b = owner[:-1][same], owner[1:][same]
    n = len(triangles)
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64)
