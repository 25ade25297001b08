"""The built-in default organ: a liver-like closed surface, UV atlas and texture from a seed.

The shape is a thick curved sheet. A 2D footprint outline ``Omega`` (a smooth union of ellipses
in the x-z plane, with a notch) carries a mid-surface height ``mid(x, z)`` and two half-thickness
maps, ``h_top`` above and ``h_bottom`` below it. Around the outline the sheet ends in a round
bead of radius ``h_edge(x, z)`` centred on the mid-surface, so the organ is nowhere thinner than
``2 * min(h_edge)``. The implicit field is sampled on a grid, meshed by marching cubes, smoothed
(Taubin), decimated (fast-simplification) and checked to be a closed 2-manifold of genus 0.

Frame (docs/conventions.md): the organ lies as in a supine patient seen by the surgeon: y up
(anterior, the organ's thickness and smallest extent), x towards the patient's right (the big
right lobe at +x, the thin left lobe at -x), z cranial. Lengths in metres.

UVs: a two-chart atlas without overlap. Faces above the mid-surface map to the upper half of
the texture, faces below it to the lower half, both by the footprint position (x, z); on the
bead the position is unfolded by arc length. The seam runs along the rim (the bead's equator),
where the two charts meet as mirror images about v = 0.5; the texture returned is mirrored the
same way, so the seam shows no break.
"""

from __future__ import annotations

from dataclasses import dataclass

import fast_simplification
import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree
from skimage.measure import find_contours, marching_cubes

from metacut.errors import BuildError
from metacut.geometry.procedural_texture import procedural_tissue_texture

# Nominal shape, metres. Footprint lobes: (centre x, centre z, radius x, radius z, angle rad).
_LOBES = np.array(
    [
        [0.036, 0.002, 0.048, 0.066, 0.0],  # right lobe
        [-0.005, 0.018, 0.035, 0.038, 0.0],  # medial part (caudate, quadrate region)
        [-0.042, 0.016, 0.044, 0.030, -0.30],  # left lobe, tip turned cranially
    ]
)
_LOBE_BLEND = 0.030  # smooth-min width between the lobes' outlines, m
_NOTCH = np.array([-0.012, -0.028, 0.011])  # umbilical notch on the caudal border: x, z, radius
_NOTCH_BLEND = 0.008
# Mid-surface: a dome, apex (x, z, y), curvature radii (x, z), m.
_DOME = np.array([0.010, 0.010, 0.0, 0.22, 0.16])
# Gaussian bumps (centre x, centre z, sigma x, sigma z, amplitude), m.
_TOP_BUMPS = np.array(
    [
        [0.030, 0.006, 0.090, 0.090, 0.034],  # right lobe dome
        [-0.038, 0.018, 0.040, 0.030, 0.008],  # left lobe
    ]
)
_BOTTOM_BUMPS = np.array(
    [
        [0.032, 0.006, 0.085, 0.085, 0.028],  # right lobe
        [-0.038, 0.018, 0.040, 0.030, 0.005],  # left lobe
        [0.002, 0.030, 0.016, 0.014, 0.010],  # caudate lobe, posterior-cranial
        [0.048, -0.028, 0.014, 0.012, -0.008],  # gallbladder fossa on the right lobe
    ]
)
_EDGE_BASE = 0.0065  # rim bead radius where no bump lifts it: minimum half-thickness, m
_EDGE_BUMPS = np.array(
    [
        [0.075, 0.012, 0.030, 0.060, 0.016],  # rounded lateral wall of the right lobe
        [0.025, 0.065, 0.050, 0.022, 0.014],  # rounded cranial border (under the diaphragm)
    ]
)
_RISE = 0.024  # depth at which the slab reaches its full thickness, m

_GRID_SPACING = 1.6e-3  # marching-cubes voxel, m
_OUTLINE_SPACING = 2.5e-4  # 2D sampling of the footprint outline, m
_TAUBIN_ITERATIONS = 8
_DECIMATION_AGGRESSION = (7.0, 5.0, 3.0, 8.0)  # tried in turn until the result is manifold
_UV_MARGIN = 0.02  # free border of each atlas chart, fraction of the texture


@dataclass(frozen=True)
class _LiverShape:
    """Seed-perturbed shape parameters (rows as the nominal tables above), metres."""

    lobes: np.ndarray
    notch: np.ndarray
    dome: np.ndarray
    top_bumps: np.ndarray
    bottom_bumps: np.ndarray
    edge_bumps: np.ndarray


def procedural_liver(
    seed: int = 0, *, target_faces: int = 16000, texture_size: int = 1024
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Generate the default organ, a liver about 18 cm across, deterministically from ``seed``.

    Args:
        seed: seeds ``numpy.random.default_rng``; the same seed gives identical arrays, another
            seed a slightly different shape and texture.
        target_faces: triangle count the decimation aims at (the result is within a few
            faces of it), 2000 to 60000.
        texture_size: texture width and height in pixels, an even number from 64 to 8192.

    Returns:
        vertices: (V, 3) float64, m. A closed 2-manifold of genus 0, welded.
        faces: (F, 3) int64, counter-clockwise seen from outside (positive volume).
        corner_uvs: (F, 3, 2) float64 in [0, 1], v up; see the module docstring.
        texture: (texture_size, texture_size, 3) uint8, row 0 at the top.
    """
    if not 2000 <= target_faces <= 60000:
        raise BuildError(
            f"target_faces must be an integer from 2000 to 60000, got {target_faces!r}"
        )
    if not (64 <= texture_size <= 8192 and texture_size % 2 == 0):
        raise BuildError(
            f"texture_size must be an even integer from 64 to 8192, got {texture_size!r}"
        )
    rng = np.random.default_rng(seed)
    shape = _perturbed_shape(rng)
    outline = cKDTree(_footprint_outline(shape))
    vertices, faces = _marching_surface(shape, outline)
    vertices = _taubin_smooth(vertices, faces, iterations=_TAUBIN_ITERATIONS)
    vertices, faces = _decimate(vertices, faces, target_faces)
    corner_uvs = _atlas_corner_uvs(shape, outline, vertices, faces)
    tissue = procedural_tissue_texture(seed, size=texture_size)
    half = tissue[: texture_size // 2]
    texture = np.concatenate([half, half[::-1]], axis=0)
    return vertices, faces, corner_uvs, texture


def _perturbed_shape(rng: np.random.Generator) -> _LiverShape:
    """Nominal shape with small seed-driven changes: centres by up to 4 mm, sizes by up to 5 %."""

    def jitter(table: np.ndarray, centre_cols: int, size_cols: slice) -> np.ndarray:
        out = table.copy()
        out[:, :centre_cols] += rng.uniform(-0.004, 0.004, (len(table), centre_cols))
        out[:, size_cols] *= rng.uniform(0.95, 1.05, out[:, size_cols].shape)
        return out

    return _LiverShape(
        lobes=jitter(_LOBES, 2, slice(2, 4)),
        notch=jitter(_NOTCH[None], 2, slice(2, 3))[0],
        dome=jitter(_DOME[None], 2, slice(3, 5))[0],
        top_bumps=jitter(_TOP_BUMPS, 2, slice(2, 5)),
        bottom_bumps=jitter(_BOTTOM_BUMPS, 2, slice(2, 5)),
        edge_bumps=jitter(_EDGE_BUMPS, 2, slice(2, 5)),
    )


def _smooth_min(a: np.ndarray, b: np.ndarray, width: float) -> np.ndarray:
    """Polynomial smooth minimum (C1): equals min(a, b) where |a - b| >= width."""
    h = np.maximum(width - np.abs(a - b), 0.0) / width
    return np.minimum(a, b) - 0.25 * width * h * h


def _ellipse_field(x: np.ndarray, z: np.ndarray, lobe: np.ndarray) -> np.ndarray:
    """Smooth field of a rotated ellipse, m: ~signed distance near it, -radius_x at its centre.

    First-order distance (k^2 - 1) / |grad k^2| with k^2 = |p / r|^2, its gradient norm kept
    above 1 / radius_x so the field stays smooth at the centre.
    """
    cx, cz, rx, rz, angle = lobe
    c, s = np.cos(angle), np.sin(angle)
    px = (c * (x - cx) + s * (z - cz)) / rx
    pz = (-s * (x - cx) + c * (z - cz)) / rz
    gradient = 2.0 * np.sqrt((px / rx) ** 2 + (pz / rz) ** 2 + 0.25 / max(rx, rz) ** 2)
    return (px * px + pz * pz - 1.0) / gradient


def _footprint_field(shape: _LiverShape, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Smooth (C1) field of the footprint ``Omega``, m: negative inside, ~distance near it."""
    field = _ellipse_field(x, z, shape.lobes[0])
    for lobe in shape.lobes[1:]:
        field = _smooth_min(field, _ellipse_field(x, z, lobe), _LOBE_BLEND)
    nx, nz, radius = shape.notch
    notch = np.hypot(x - nx, z - nz) - radius
    return -_smooth_min(-field, notch, _NOTCH_BLEND)


def _footprint_outline(shape: _LiverShape) -> np.ndarray:
    """(P, 2) float64 points (x, z), m, densely on the outline of ``Omega`` (its zero set)."""
    lo = np.min(shape.lobes[:, :2] - shape.lobes[:, 2:4].max(axis=1, keepdims=True), axis=0)
    hi = np.max(shape.lobes[:, :2] + shape.lobes[:, 2:4].max(axis=1, keepdims=True), axis=0)
    step = 4.0 * _OUTLINE_SPACING
    xs = np.arange(lo[0] - 4 * step, hi[0] + 4 * step, step)
    zs = np.arange(lo[1] - 4 * step, hi[1] + 4 * step, step)
    field = _footprint_field(shape, xs[:, None], zs[None, :])
    contours = find_contours(field, 0.0)
    if len(contours) != 1:
        raise BuildError(f"the footprint outline has {len(contours)} loops, expected 1")
    polyline = contours[0] * step + (xs[0], zs[0])
    # Resample each segment finely so nearest-point distances are accurate to ~1e-6 m.
    seg = np.diff(polyline, axis=0)
    counts = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / _OUTLINE_SPACING), 1).astype(int)
    t = np.concatenate([np.arange(n) / n for n in counts])
    starts = np.repeat(np.arange(len(seg)), counts)
    return polyline[starts] + t[:, None] * seg[starts]


def _gauss_sum(bumps: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Sum of anisotropic Gaussians, rows (cx, cz, sx, sz, amplitude), m."""
    total = np.zeros(np.broadcast_shapes(np.shape(x), np.shape(z)))
    for cx, cz, sx, sz, amplitude in bumps:
        total = total + amplitude * np.exp(-(((x - cx) / sx) ** 2) - ((z - cz) / sz) ** 2)
    return total


@dataclass(frozen=True)
class _SurfaceMaps:
    """The shape's 2D maps at footprint points (x, z), arrays of one broadcast shape, m."""

    outline_distance: np.ndarray  # signed distance to the outline (negative inside Omega)
    mid: np.ndarray  # mid-surface height y
    h_edge: np.ndarray  # radius of the rim tube around the outline
    h_top: np.ndarray  # slab half-thickness above the mid-surface
    h_bottom: np.ndarray  # slab half-thickness below it
    wall_top: np.ndarray  # outline distance where the slab's top meets the tube tangentially
    wall_bottom: np.ndarray  # the same for its bottom


def _surface_maps(
    shape: _LiverShape, outline: cKDTree, x: np.ndarray, z: np.ndarray
) -> _SurfaceMaps:
    """Evaluate the 2D maps at points (x, z) (broadcastable arrays, m).

    Each face of the slab runs from height h_edge / cos(theta) at the outline to its full
    half-thickness h_edge + bumps at depth _RISE (ease-out cubic in depth, C2); outwards it
    continues straight with slope tan(theta), chosen so that this line touches the rim tube, at
    outline distance h_edge sin(theta).
    """
    x, z = np.broadcast_arrays(x, z)
    footprint = _footprint_field(shape, x, z)
    distance, _ = outline.query(np.stack([x.ravel(), z.ravel()], axis=1))
    outline_distance = np.where(footprint > 0.0, 1.0, -1.0) * distance.reshape(x.shape)
    ax, az, ay, rx, rz = shape.dome
    mid = ay - 0.5 * ((x - ax) ** 2 / rx + (z - az) ** 2 / rz)
    h_edge = _EDGE_BASE + _gauss_sum(shape.edge_bumps, x, z)
    t = -footprint / _RISE
    ease = np.where(t < 0.0, 3.0 * t, 1.0 - (1.0 - np.minimum(t, 1.0)) ** 3)
    faces = []
    for bumps in (shape.top_bumps, shape.bottom_bumps):
        full = h_edge + _gauss_sum(bumps, x, z)
        # Rim slope angle theta of the face h0 + (full - h0) * ease with h0 = h_edge / cos(theta):
        # solves tan(theta) = 3 (full - h_edge / cos(theta)) / _RISE.
        a, b = 3.0 * h_edge / _RISE, 3.0 * full / _RISE
        theta = np.arctan(b) - np.arcsin(a / np.sqrt(1.0 + b * b))
        start = h_edge / np.cos(theta)
        faces.append((start + (full - start) * ease, h_edge * np.sin(theta)))
    (h_top, wall_top), (h_bottom, wall_bottom) = faces
    return _SurfaceMaps(outline_distance, mid, h_edge, h_top, h_bottom, wall_top, wall_bottom)


def _liver_field(maps: _SurfaceMaps, y: np.ndarray) -> np.ndarray:
    """Implicit field (negative inside), ~m, at heights ``y`` over the maps' footprint points.

    The union of a tube of radius h_edge around the outline lifted onto the mid-surface (the
    rounded rim) and the slab mid - h_bottom <= y <= mid + h_top, each face of which is cut
    where it touches the tube; the two meet tangentially, so the surface is smooth (G1).
    """
    above = y - maps.mid
    tube = np.hypot(maps.outline_distance, above) - maps.h_edge
    top = np.maximum(above - maps.h_top, maps.outline_distance - maps.wall_top)
    bottom = np.maximum(-above - maps.h_bottom, maps.outline_distance - maps.wall_bottom)
    return np.minimum(tube, np.where(above >= 0.0, top, bottom))


def _marching_surface(shape: _LiverShape, outline: cKDTree) -> tuple[np.ndarray, np.ndarray]:
    """Mesh the field's zero set: (V, 3) float64 m and (F, 3) int64, outward."""
    h = _GRID_SPACING
    reach = _EDGE_BASE + shape.edge_bumps[:, 4].sum() + 2 * h
    points = outline.data
    xs = np.arange(points[:, 0].min() - reach, points[:, 0].max() + reach, h)
    zs = np.arange(points[:, 1].min() - reach, points[:, 1].max() + reach, h)
    maps = _surface_maps(shape, outline, xs[:, None], zs[None, :])
    y_lo = np.min(maps.mid - np.maximum(maps.h_bottom, maps.h_edge)) - 2 * h
    y_hi = np.max(maps.mid + np.maximum(maps.h_top, maps.h_edge)) + 2 * h
    ys = np.arange(y_lo, y_hi, h)
    maps_3d = _SurfaceMaps(*(a[:, None, :] for a in vars(maps).values()))
    field = _liver_field(maps_3d, ys[None, :, None])
    # A positive border guarantees a closed surface.
    field = np.pad(field, 1, constant_values=h)
    vertices, faces, _, _ = marching_cubes(
        field, 0.0, spacing=(h, h, h), gradient_direction="descent", allow_degenerate=False
    )
    origin = np.array([xs[0], ys[0], zs[0]]) - h
    return vertices.astype(np.float64) + origin, faces.astype(np.int64)


def _taubin_smooth(vertices: np.ndarray, faces: np.ndarray, *, iterations: int) -> np.ndarray:
    """Taubin lambda|mu smoothing with the uniform Laplacian; (V, 3) float64 m, barely shrinks."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    n = len(vertices)
    adjacency = scipy.sparse.coo_matrix(
        (np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n)
    ).tocsr()
    adjacency = ((adjacency + adjacency.T) > 0).astype(np.float64)
    mean = scipy.sparse.diags(1.0 / np.asarray(adjacency.sum(axis=1)).ravel()) @ adjacency
    out = vertices.copy()
    for _ in range(iterations):
        out = out + 0.5 * (mean @ out - out)
        out = out - 0.53 * (mean @ out - out)
    return out


def _decimate(
    vertices: np.ndarray, faces: np.ndarray, target_faces: int
) -> tuple[np.ndarray, np.ndarray]:
    """Decimate to about ``target_faces`` and clean; re-run with other settings until manifold."""
    for aggression in _DECIMATION_AGGRESSION:
        v, f = fast_simplification.simplify(
            vertices, faces.astype(np.int32), target_count=target_faces, agg=aggression
        )
        v, f = _drop_degenerate(np.asarray(v, np.float64), np.asarray(f, np.int64))
        if _is_closed_manifold(f, len(v)):
            return v, f
    raise BuildError(
        f"decimating the organ to {target_faces} faces gave no closed manifold; "
        "try another target_faces"
    )


def _drop_degenerate(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove faces with a repeated index or (near) zero area, then unreferenced vertices."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    double_area = np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2])
    repeated |= faces[:, 2] == faces[:, 0]
    faces = faces[~repeated & (double_area > 1e-12)]
    used, inverse = np.unique(faces, return_inverse=True)
    return vertices[used], inverse.reshape(faces.shape).astype(np.int64)


def _is_closed_manifold(faces: np.ndarray, vertex_count: int) -> bool:
    """True for a closed, oriented 2-manifold of genus 0 in one piece.

    Every directed edge appears once and its twin once; each vertex's faces form a single fan;
    the faces are connected; V - E + F = 2.
    """
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = directed[:, 0] * vertex_count + directed[:, 1]
    twin = directed[:, 1] * vertex_count + directed[:, 0]
    order = np.argsort(key)
    if np.any(np.diff(key[order]) == 0):
        return False
    slot = np.searchsorted(key[order], twin)
    slot = np.minimum(slot, len(key) - 1)
    if not np.array_equal(key[order][slot], twin):
        return False
    twin_of = order[slot]  # half-edge index of each half-edge's twin
    # Around a vertex: the half-edge leaving v in face f is followed (rotating about v) by the
    # half-edge leaving v in the face across the edge that enters v in f.
    f_count = len(faces)
    half = np.arange(3 * f_count)
    face_of, corner = half % f_count, half // f_count
    entering = ((corner + 2) % 3) * f_count + face_of
    next_around = twin_of[entering]
    fans = scipy.sparse.coo_matrix(
        (np.ones(len(half)), (half, next_around)), shape=(len(half), len(half))
    )
    fan_count = scipy.sparse.csgraph.connected_components(fans, directed=False)[0]
    face_graph = scipy.sparse.coo_matrix(
        (np.ones(len(half)), (face_of, twin_of % f_count)), shape=(f_count, f_count)
    )
    pieces = scipy.sparse.csgraph.connected_components(face_graph, directed=False)[0]
    used = len(np.unique(faces))
    euler = used - len(key) // 2 + f_count
    return fan_count == vertex_count == used and pieces == 1 and euler == 2


def _atlas_corner_uvs(
    shape: _LiverShape, outline: cKDTree, vertices: np.ndarray, faces: np.ndarray
) -> np.ndarray:
    """(F, 3, 2) float64 UVs in [0, 1]: the two-chart atlas of the module docstring."""
    x, y, z = vertices.T
    maps = _surface_maps(shape, outline, x, z)
    above = y - maps.mid
    # Unfold the bead: a point at angle alpha from the top of the bead moves out to arc length.
    beyond = np.maximum(maps.outline_distance, 0.0)
    radius = np.hypot(beyond, above)
    alpha = np.arctan2(beyond, np.abs(above))
    _, nearest = outline.query(np.stack([x, z], axis=1))
    away = np.stack([x, z], axis=1) - outline.data[nearest]
    away /= np.maximum(np.linalg.norm(away, axis=1, keepdims=True), 1e-12)
    flat = np.stack([x, z], axis=1) + away * (radius * alpha - beyond)[:, None]
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    scale = (0.5 - 2 * _UV_MARGIN) / max(hi[1] - lo[1], 0.5 * (hi[0] - lo[0]))
    u = 0.5 + scale * (flat[:, 0] - 0.5 * (lo[0] + hi[0]))
    dv = scale * (flat[:, 1] - 0.5 * (lo[1] + hi[1]))
    upper = above[faces].mean(axis=1) > 0.0  # chart of each face
    v = np.where(upper[:, None], 0.75 - dv[faces], 0.25 + dv[faces])
    return np.stack([u[faces], v], axis=-1)
