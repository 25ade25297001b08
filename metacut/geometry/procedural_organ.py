"""The built-in default organ: a liver-like closed surface, UV atlas and texture from a seed.

Shape: a thick curved sheet with rounded rims. A footprint ``Omega`` in the x-z plane (a smooth
union of ellipses with a notch) carries a dome-shaped mid-surface ``y = mid(x, z)`` and a core
lens, ``mid - bottom <= y <= mid + top``, whose half-thicknesses are sums of bumps easing to
zero at the outline (a big right lobe, a thin left lobe, a caudate bump, a gallbladder fossa).
The organ is that lens dilated by a ball of radius ``_ROUNDING``: every rim is rounded with at
least that radius and the organ is nowhere thinner than about twice it (1.1 cm). Its distance
field is sampled on a 1.6 mm grid (Euclidean distance transform, sub-voxel corrected, lightly
smoothed), meshed by marching cubes at the spacing that gives the requested face count,
smoothed (Taubin) and checked to be a closed 2-manifold of genus 0.

Frame (docs/conventions.md): the organ lies as in a supine patient seen by the surgeon: y up
(anterior; the organ's thickness and smallest extent), x towards the patient's right (the big
right lobe at +x, the thin left lobe at -x), z cranial. Lengths in metres.

UVs: a two-chart atlas without overlap, seam along the rim. Faces above the mid-surface form
the upper chart, faces below it the lower chart; each is flattened by a least-squares conformal
map (LSCM, Levy et al. 2002) and placed, at one common scale, in the upper and lower half of
the texture. Corner UVs are per face, so the welded vertices stay shared across the seam.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import scipy.sparse.linalg
from scipy.ndimage import distance_transform_edt, gaussian_filter, map_coordinates
from skimage.measure import marching_cubes

from metacut.errors import BuildError
from metacut.geometry.procedural_texture import procedural_tissue_texture

# Nominal shape, metres. Footprint lobes: (centre x, centre z, radius x, radius z, angle rad).
_LOBES = np.array(
    [
        [0.036, 0.002, 0.052, 0.076, 0.0],  # right lobe
        [-0.005, 0.017, 0.040, 0.047, 0.0],  # medial part (caudate and quadrate region)
        [-0.041, 0.017, 0.047, 0.034, -0.30],  # left lobe, tip turned cranially
    ]
)
_LOBE_BLEND = 0.030  # smooth-min width between the lobes' outlines, m
_NOTCH = np.array([-0.016, -0.042, 0.011])  # umbilical notch on the caudal border: x, z, radius
_NOTCH_BLEND = 0.016
_DOME = np.array([0.010, 0.010, 0.0, 0.22, 0.16])  # mid-surface apex x, z, y; radii x, z
# Core half-thickness bumps, m: (centre x, centre z, sigma x, sigma z, amplitude, power p),
# amplitude * exp(-q^p) with q = ((x - cx) / sx)^2 + ((z - cz) / sz)^2; p = 2 is flat-topped.
_TOP_BUMPS = np.array(
    [
        [0.045, 0.015, 0.085, 0.110, 0.036, 2.0],  # right lobe, dome under the diaphragm
        [-0.036, 0.018, 0.050, 0.036, 0.010, 2.0],  # left lobe
    ]
)
_BOTTOM_BUMPS = np.array(
    [
        [0.045, 0.015, 0.080, 0.105, 0.030, 2.0],  # right lobe
        [-0.036, 0.018, 0.050, 0.036, 0.006, 2.0],  # left lobe
        [0.002, 0.030, 0.020, 0.018, 0.005, 1.0],  # caudate lobe, posterior-cranial
        [0.048, -0.028, 0.018, 0.015, -0.007, 1.0],  # gallbladder fossa on the right lobe
    ]
)
_RISE = 0.020  # depth inside the outline at which the core reaches full thickness, m
_ROUNDING = 0.0055  # radius of the ball the core is dilated by: half the least thickness, m
_SMOOTHING = 0.003  # standard deviation of the Gaussian smoothing of the distance field, m

_GRID_SPACING = 1.6e-3  # sampling grid of the distance field, m
_TAUBIN_ITERATIONS = 8
_SPACING_STEPS = 3  # marching-cubes runs to home in on the target face count
_UV_MARGIN = 0.02  # free border around the atlas charts, fraction of the texture


@dataclass(frozen=True)
class _LiverShape:
    """Seed-perturbed shape parameters, rows as in the nominal tables above, metres."""

    lobes: np.ndarray
    notch: np.ndarray
    dome: np.ndarray
    top_bumps: np.ndarray
    bottom_bumps: np.ndarray


def procedural_liver(
    seed: int = 0, *, target_faces: int = 16000, texture_size: int = 1024
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Generate the default organ, a liver about 18 cm across, deterministically from ``seed``.

    Args:
        seed: seeds ``numpy.random.default_rng``; the same seed gives identical arrays, another
            seed a slightly different shape and texture.
        target_faces: triangle count to mesh with, 2000 to 40000 (the result is within about
            0.5 % of it).
        texture_size: texture width and height in pixels, 64 to 8192.

    Returns:
        vertices: (V, 3) float64, m. A closed 2-manifold of genus 0, welded.
        faces: (F, 3) int64, counter-clockwise seen from outside (positive volume).
        corner_uvs: (F, 3, 2) float64 in [0, 1], v up; see the module docstring.
        texture: (texture_size, texture_size, 3) uint8, row 0 at the top.
    """
    if not _is_integer_in(seed, 0, 2**63 - 1):
        raise BuildError(f"seed must be a non-negative integer, got {seed!r}")
    if not _is_integer_in(target_faces, 2000, 40000):
        raise BuildError(
            f"target_faces must be an integer from 2000 to 40000, got {target_faces!r}"
        )
    if not _is_integer_in(texture_size, 64, 8192):
        raise BuildError(f"texture_size must be an integer from 64 to 8192, got {texture_size!r}")
    shape = _perturbed_shape(np.random.default_rng(seed))
    field, origin = _liver_field(shape)
    vertices, faces = _marching_surface(field, origin, target_faces)
    vertices = _taubin_smooth(vertices, faces, iterations=_TAUBIN_ITERATIONS)
    if not _is_closed_manifold(faces, len(vertices)):
        raise BuildError(
            f"the default organ for seed {seed} is not a closed manifold; this is a bug in "
            "metacut, please report it (another seed or target_faces avoids it)"
        )
    above = vertices[:, 1] - _mid_height(shape, vertices[:, 0], vertices[:, 2])
    corner_uvs = _atlas_corner_uvs(vertices, faces, above)
    texture = procedural_tissue_texture(seed, size=texture_size)
    return vertices, faces, corner_uvs, texture


def _is_integer_in(value: object, low: int, high: int) -> bool:
    """True for an int (not a bool) from ``low`` to ``high`` inclusive."""
    is_int = isinstance(value, int | np.integer) and not isinstance(value, bool)
    return is_int and low <= value <= high


def _perturbed_shape(rng: np.random.Generator) -> _LiverShape:
    """Nominal shape with small seed-driven changes: centres by up to 4 mm, sizes by up to 5 %."""

    def jitter(table: np.ndarray, size_columns: slice) -> np.ndarray:
        out = np.array(table, dtype=np.float64, ndmin=2)
        out[:, :2] += rng.uniform(-0.004, 0.004, (len(out), 2))
        out[:, size_columns] *= rng.uniform(0.95, 1.05, out[:, size_columns].shape)
        return out

    return _LiverShape(
        lobes=jitter(_LOBES, slice(2, 4)),
        notch=jitter(_NOTCH, slice(2, 3))[0],
        dome=jitter(_DOME, slice(3, 5))[0],
        top_bumps=jitter(_TOP_BUMPS, slice(2, 5)),
        bottom_bumps=jitter(_BOTTOM_BUMPS, slice(2, 5)),
    )


def _smooth_min(a: np.ndarray, b: np.ndarray, width: float) -> np.ndarray:
    """Polynomial smooth minimum (C1): equals min(a, b) where |a - b| >= width."""
    h = np.maximum(width - np.abs(a - b), 0.0) / width
    return np.minimum(a, b) - 0.25 * width * h * h


def _ellipse_field(x: np.ndarray, z: np.ndarray, lobe: np.ndarray) -> np.ndarray:
    """Smooth field of a rotated ellipse, m: ~signed distance near it, -radius_x at its centre.

    First-order distance (k^2 - 1) / |grad k^2| with k^2 = |p / r|^2, its gradient norm kept
    above 1 / radius_x so that the field stays smooth at the centre.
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


def _bump_sum(bumps: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Sum of bumps over footprint points (x, z), m; rows as in _TOP_BUMPS."""
    total = np.zeros(np.broadcast_shapes(np.shape(x), np.shape(z)))
    for cx, cz, sx, sz, amplitude, power in bumps:
        q = ((x - cx) / sx) ** 2 + ((z - cz) / sz) ** 2
        total = total + amplitude * np.exp(-(q**power))
    return total


def _mid_height(shape: _LiverShape, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Height y of the mid-surface over footprint points (x, z), m: a dome."""
    ax, az, ay, rx, rz = shape.dome
    return ay - 0.5 * ((x - ax) ** 2 / rx + (z - az) ** 2 / rz)


def _liver_field(shape: _LiverShape) -> tuple[np.ndarray, np.ndarray]:
    """Sample the organ's field on a grid of spacing _GRID_SPACING.

    The organ is the core lens dilated by a ball of radius _ROUNDING: its rims are rounded with
    at least that radius and it is nowhere thinner than twice that. The field is the Euclidean
    distance to the nearest core voxel, corrected by that voxel's own depth (the core's
    approximate signed distance) to sub-voxel accuracy, minus _ROUNDING.

    Returns:
        field: (nx, ny, nz) float64, ~signed distance to the surface, m (negative inside).
        origin: (3,) float64, m, position of sample [0, 0, 0].
    """
    h = _GRID_SPACING
    pad = _ROUNDING + 3.0 * h
    reach = shape.lobes[:, 2:4].max(axis=1)
    lo = np.min(shape.lobes[:, :2] - reach[:, None], axis=0) - pad
    hi = np.max(shape.lobes[:, :2] + reach[:, None], axis=0) + pad
    x = np.arange(lo[0], hi[0], h)[:, None]
    z = np.arange(lo[1], hi[1], h)[None, :]
    footprint = _footprint_field(shape, x, z)
    mid = _mid_height(shape, x, z)
    depth = np.clip(-footprint / _RISE, 0.0, 1.0)
    ease = 1.0 - (1.0 - depth) ** 3  # 0 at the outline, levels off (C2) at depth _RISE
    top = ease * _bump_sum(shape.top_bumps, x, z)
    bottom = ease * _bump_sum(shape.bottom_bumps, x, z)
    y = np.arange(np.min(mid - bottom) - pad, np.max(mid + top) + pad, h)[None, :, None]
    above = y - mid[:, None, :]
    core = np.maximum(above - top[:, None, :], -above - bottom[:, None, :])
    core = np.maximum(core, footprint[:, None, :])  # ~signed distance to the lens, m
    distance, nearest = distance_transform_edt(core >= 0.0, sampling=h, return_indices=True)
    field = distance + core[tuple(nearest)] - _ROUNDING
    # Smooth away the voxel steps of the nearest-voxel choice.
    field = gaussian_filter(field, _SMOOTHING / h, mode="nearest")
    return field, np.array([x[0, 0], y[0, 0, 0], z[0, 0]])


def _marching_surface(
    field: np.ndarray, origin: np.ndarray, target_faces: int
) -> tuple[np.ndarray, np.ndarray]:
    """Mesh the field's zero set with about ``target_faces`` triangles.

    Marching cubes runs on the field resampled (trilinear) at the spacing that gives the target:
    the face count goes as 1 / spacing^2, measured first on the sampling grid itself. Meshing
    at the final resolution keeps marching cubes' even triangles (quality >= 0.3), which
    decimating a fine mesh with fast-simplification turned into slivers (quality 0.01) and
    folded faces.

    Returns:
        (V, 3) float64 vertices, m, and (F, 3) int64 faces, counter-clockwise seen from outside.
    """
    h = _GRID_SPACING
    padded = np.pad(field, 1, constant_values=h)  # a positive (outside) border closes the surface
    spacing, face_count = h, None
    for _ in range(_SPACING_STEPS):
        if face_count is not None:
            spacing *= np.sqrt(face_count / target_faces)
        axes = [np.arange(0.0, n - 1 + 1e-9, spacing / h) for n in padded.shape]
        grid = np.stack(np.meshgrid(*axes, indexing="ij")).reshape(3, -1)
        samples = map_coordinates(padded, grid, order=1).reshape([len(a) for a in axes])
        samples = np.pad(samples, 1, constant_values=h)
        vertices, faces, _, _ = marching_cubes(
            samples,
            0.0,
            spacing=(spacing,) * 3,
            gradient_direction="descent",
            allow_degenerate=False,
        )
        face_count = len(faces)
    return vertices.astype(np.float64) + (origin - h - spacing), faces.astype(np.int64)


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


def _half_edge_twins(faces: np.ndarray, vertex_count: int) -> np.ndarray | None:
    """(3F,) index of each half-edge's opposite half-edge, or None if the mesh is not a closed,
    consistently oriented edge-manifold. Half-edge ``k * F + f`` runs from corner k of face f
    to corner k + 1."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = directed[:, 0] * vertex_count + directed[:, 1]
    order = np.argsort(key)
    if np.any(np.diff(key[order]) == 0):
        return None
    twin_key = directed[:, 1] * vertex_count + directed[:, 0]
    slot = np.minimum(np.searchsorted(key[order], twin_key), len(key) - 1)
    if not np.array_equal(key[order][slot], twin_key):
        return None
    return order[slot]


def _is_closed_manifold(faces: np.ndarray, vertex_count: int) -> bool:
    """True for a closed, oriented 2-manifold of genus 0 in one piece using every vertex.

    Each directed edge appears once and its twin once; each vertex's faces form a single fan;
    the faces are connected; V - E + F = 2.
    """
    twin = _half_edge_twins(faces, vertex_count)
    if twin is None:
        return False
    face_count = len(faces)
    half = np.arange(3 * face_count)
    face_of, corner = half % face_count, half // face_count
    # Rotating about a vertex v: from the half-edge leaving v in face f to the half-edge that
    # leaves v in the face across f's edge entering v.
    entering = ((corner + 2) % 3) * face_count + face_of
    ring = scipy.sparse.coo_matrix((np.ones(len(half)), (half, twin[entering])))
    fans = scipy.sparse.csgraph.connected_components(ring, directed=False)[0]
    across = scipy.sparse.coo_matrix((np.ones(len(half)), (face_of, twin % face_count)))
    pieces = scipy.sparse.csgraph.connected_components(across, directed=False)[0]
    used = len(np.unique(faces))
    euler = used - len(half) // 2 + face_count
    return fans == vertex_count == used and pieces == 1 and euler == 2


def _chart_of_faces(faces: np.ndarray, above: np.ndarray) -> np.ndarray:
    """(F,) bool, True for faces of the upper chart.

    A face belongs to the upper chart when the mean height of its corners above the mid-surface
    is positive; a face outside the largest connected piece of its chart then changes chart, so
    that each chart is one piece (and two pinned vertices fix its flattening).
    """
    upper = above[faces].mean(axis=1) > 0.0
    face_count = len(faces)
    twin = _half_edge_twins(faces, int(faces.max()) + 1)
    neighbour = (twin % face_count).reshape(3, face_count).T  # (F, 3) faces across the edges
    for side in (True, False):
        same = (upper[:, None] == side) & (upper[neighbour] == side)
        rows = np.repeat(np.arange(face_count), 3)[same.ravel()]
        graph = scipy.sparse.coo_matrix(
            (np.ones(len(rows)), (rows, neighbour.ravel()[same.ravel()])),
            shape=(face_count, face_count),
        )
        _, piece = scipy.sparse.csgraph.connected_components(graph, directed=False)
        members = upper == side
        largest = np.bincount(piece[members]).argmax()
        upper[members & (piece != largest)] = not side
    return upper


def _conformal_map(
    vertices: np.ndarray, faces: np.ndarray, pinned: np.ndarray, pinned_uv: np.ndarray
) -> np.ndarray:
    """Least-squares conformal map (LSCM) of a triangle chart with pinned vertices.

    Minimises sum over faces of |sum_j w_j U_j|^2 / area with U = u + iv and w_j the opposite
    edge of corner j in the face's own plane (zero for an orientation-preserving similarity).

    Args:
        vertices: (n, 3) float64, m.
        faces: (m, 3) int64 into ``vertices``, counter-clockwise seen from outside.
        pinned: (k,) int64 vertex indices, k >= 2, with fixed coordinates ``pinned_uv`` (k, 2).

    Returns:
        (n, 2) float64 coordinates, counter-clockwise for counter-clockwise faces.
    """
    n = len(vertices)
    p = vertices[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    normal = np.cross(e1, e2)
    double_area = np.linalg.norm(normal, axis=1)
    x_axis = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    y_axis = np.cross(normal / double_area[:, None], x_axis)
    local = np.stack([np.einsum("fkd,fd->fk", p - p[:, :1], a) for a in (x_axis, y_axis)], -1)
    w = np.roll(local, -2, axis=1) - np.roll(local, -1, axis=1)  # (m, 3, 2) opposite edges
    w /= np.sqrt(double_area)[:, None, None]
    rows = np.repeat(np.arange(len(faces)), 3)
    # Real part: a u - b v; imaginary part: b u + a v (w = a + ib).
    a, b = w[..., 0].ravel(), w[..., 1].ravel()
    u_cols, v_cols = faces.ravel(), faces.ravel() + n
    system = scipy.sparse.coo_matrix(
        (
            np.concatenate([a, -b, b, a]),
            (
                np.concatenate([rows, rows, rows + len(faces), rows + len(faces)]),
                np.concatenate([u_cols, v_cols, u_cols, v_cols]),
            ),
        ),
        shape=(2 * len(faces), 2 * n),
    ).tocsc()
    known = np.zeros(2 * n, dtype=bool)
    known[pinned] = known[pinned + n] = True
    solution = np.zeros(2 * n)
    solution[pinned], solution[pinned + n] = pinned_uv[:, 0], pinned_uv[:, 1]
    free = system[:, ~known]
    rhs = -(system[:, known] @ solution[known])
    solution[~known] = scipy.sparse.linalg.spsolve((free.T @ free).tocsc(), free.T @ rhs)
    return np.stack([solution[:n], solution[n:]], axis=1)


def _atlas_corner_uvs(vertices: np.ndarray, faces: np.ndarray, above: np.ndarray) -> np.ndarray:
    """(F, 3, 2) float64 UVs in [0, 1]: the two-chart atlas of the module docstring.

    Args:
        vertices: (V, 3) float64, m. faces: (F, 3) int64.
        above: (V,) float64, m, height of each vertex above the mid-surface.
    """
    upper = _chart_of_faces(faces, above)
    flattened = []
    # Each chart is pinned at its two extreme vertices along x, placed as seen from outside:
    # (x, -z) from above and (x, z) from below are counter-clockwise for faces facing that way.
    for chart, z_sign in ((upper, -1.0), (~upper, 1.0)):
        used, local_faces = np.unique(faces[chart], return_inverse=True)
        local_faces = local_faces.reshape(-1, 3)
        ends = np.array([vertices[used, 0].argmin(), vertices[used, 0].argmax()])
        pinned_flat = vertices[used[ends]][:, [0, 2]] * (1.0, z_sign)
        flat = _conformal_map(vertices[used], local_faces, ends, pinned_flat)
        flattened.append(flat[local_faces])
    # One scale for both charts (even texel density), each centred in its half.
    sizes = [np.ptp(corners.reshape(-1, 2), axis=0) for corners in flattened]
    scale = min(min((1 - 2 * _UV_MARGIN) / w, (0.5 - 2 * _UV_MARGIN) / h) for w, h in sizes)
    corner_uvs = np.empty((len(faces), 3, 2))
    for chart, corners, v_centre in zip((upper, ~upper), flattened, (0.75, 0.25), strict=True):
        points = corners.reshape(-1, 2)
        middle = 0.5 * (points.min(axis=0) + points.max(axis=0))
        corner_uvs[chart] = (0.5, v_centre) + scale * (corners - middle)
    return corner_uvs
