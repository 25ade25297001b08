"""Per-frame skinning: the surface follows the spheres, then its normals are recomputed.

The blend is Bai 2018's rotation-aware linear blend with Pan 2015's bulging factor (Pan et al.
2015 Sect. 5.4; the reference algorithms, section 3):

    v = sum_j w_j (c_j + s_j R_j (v0 - c0_j)),    s_j = r_j / r0_j,

over the K spheres ``j`` bound to the vertex (``metacut.geometry.skin_binding.bind_skin``). The
binding is made once at rest. :func:`eval_skin` and :func:`vertex_normals` are the checked entry
points: they write into arrays the caller allocated (``vertices_out``, ``normals_out`` and the
scratch ``sphere_maps_out``, ``face_normals_out``). The per-frame path is
:func:`metacut.sim.skinning.kernels.skin_frame`, one unchecked numba call over arrays validated
once through these, allocating nothing. The vertex -> face table the normals need is built once
with :func:`vertex_face_csr`.

Every array must already have its documented dtype and be C-contiguous: these functions refuse
anything else (``ValueError`` naming the parameter) rather than copy it every frame. Index
ranges are not re-checked per frame; they are validated when the binding is made or loaded.
"""

from __future__ import annotations

import numpy as np

from metacut.sim.skinning.kernels import (
    face_area_normals,
    gather_vertex_normals,
    skin_vertices,
    sphere_displacement_maps,
)

_FLOAT = np.dtype(np.float64)
_INDEX = np.dtype(np.int64)


def eval_skin(
    rest_vertices: np.ndarray,
    skin_indices: np.ndarray,
    skin_weights: np.ndarray,
    rest_centers: np.ndarray,
    centers: np.ndarray,
    rotations: np.ndarray,
    radius_scale: np.ndarray,
    vertices_out: np.ndarray,
    *,
    sphere_maps_out: np.ndarray | None = None,
) -> None:
    """Skinned surface vertices ``v = sum_j w_j (c_j + s_j R_j (v0 - c0_j))``, written in place.

    At rest (``centers = rest_centers``, identity rotations, ``radius_scale = 1``) it writes
    ``rest_vertices`` exactly; a rigid motion of all spheres (``R_j = Q``, ``c_j = Q c0_j + t``)
    moves the surface rigidly (``Q v0 + t``) up to rounding.

    Two passes (``metacut.sim.skinning.kernels``): each sphere's term minus ``v0`` is the affine
    map ``A_j v0 + b_j`` (``A_j = s_j R_j - I``, ``b_j = c_j - c0_j - A_j c0_j``), written to
    ``sphere_maps_out``; then ``v = v0 + sum_j w_j (A_j v0 + b_j)``, each vertex independent.

    Args:
        rest_vertices: (V, 3) float64 rest surface vertices, m.
        skin_indices: (V, K) int64 spheres each vertex follows (unused slots have weight 0).
        skin_weights: (V, K) float64 weights, each row summing to 1.
        rest_centers: (S, 3) float64 rest sphere centres, m.
        centers: (S, 3) float64 current sphere centres, m.
        rotations: (S, 3, 3) float64 current per-sphere rotation matrices.
        radius_scale: (S,) float64 current radius over rest radius (1 at rest).
        vertices_out: (V, 3) float64, m; overwritten with the skinned vertices. Must not share
            memory with ``rest_vertices``.
        sphere_maps_out: (S, 3, 4) float64 scratch, overwritten with ``[A_j | b_j]`` (b in m);
            allocate it once next to ``vertices_out``. None allocates a temporary per call.

    Raises:
        ValueError: an array has the wrong dtype, shape or layout (the message names it).
    """
    vertex_count = _size(rest_vertices, "rest_vertices", 0)
    sphere_count = _size(rest_centers, "rest_centers", 0)
    slot_count = _size(skin_indices, "skin_indices", 1)
    _require(rest_vertices, "rest_vertices", _FLOAT, (vertex_count, 3))
    _require(skin_indices, "skin_indices", _INDEX, (vertex_count, slot_count))
    _require(skin_weights, "skin_weights", _FLOAT, (vertex_count, slot_count))
    _require(rest_centers, "rest_centers", _FLOAT, (sphere_count, 3))
    _require(centers, "centers", _FLOAT, (sphere_count, 3))
    _require(rotations, "rotations", _FLOAT, (sphere_count, 3, 3))
    _require(radius_scale, "radius_scale", _FLOAT, (sphere_count,))
    _require(vertices_out, "vertices_out", _FLOAT, (vertex_count, 3), out=True)
    if sphere_maps_out is None:
        sphere_maps_out = np.empty((sphere_count, 3, 4), dtype=np.float64)
    _require(sphere_maps_out, "sphere_maps_out", _FLOAT, (sphere_count, 3, 4), out=True)
    if np.may_share_memory(vertices_out, rest_vertices):
        raise ValueError("vertices_out must not share memory with rest_vertices.")
    sphere_displacement_maps(rest_centers, centers, rotations, radius_scale, sphere_maps_out)
    identity = np.arange(vertex_count, dtype=np.int64)
    skin_vertices(
        rest_vertices, skin_indices, skin_weights, sphere_maps_out, identity, vertices_out
    )


def vertex_face_csr(faces: np.ndarray, vertex_count: int) -> tuple[np.ndarray, np.ndarray]:
    """The faces around each vertex, as CSR: built once (at bind time) for :func:`vertex_normals`.

    Args:
        faces: (F, 3) int64 triangles, indices in ``[0, vertex_count)``.
        vertex_count: V, number of vertices (vertices in no face get an empty row).

    Returns:
        ``(offsets, face_ids)``: (V + 1,) int64 and (3 F,) int64; the faces of vertex ``v`` are
        ``face_ids[offsets[v]:offsets[v + 1]]``, in ascending order (a face appears once per
        corner it has at ``v``).

    Raises:
        ValueError: ``faces`` is not (F, 3) integer, or an index is outside ``[0, vertex_count)``.
    """
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(
            f"faces must be an (F, 3) integer array, got shape {faces.shape} dtype {faces.dtype}."
        )
    vertex_count = int(vertex_count)
    corners = faces.reshape(-1).astype(np.int64)
    if len(corners) and (corners.min() < 0 or corners.max() >= vertex_count):
        raise ValueError(
            f"faces index vertices in [{corners.min()}, {corners.max()}], outside "
            f"[0, vertex_count={vertex_count})."
        )
    order = np.argsort(corners, kind="stable")
    face_ids = np.ascontiguousarray(order // 3, dtype=np.int64)
    offsets = np.zeros(vertex_count + 1, dtype=np.int64)
    np.cumsum(np.bincount(corners, minlength=vertex_count), out=offsets[1:])
    return offsets, face_ids


def locality_order(vertices: np.ndarray) -> np.ndarray:
    """(V,) int64 vertex indices in Morton (Z-curve) order of their positions.

    Storing a skin binding in this order keeps each thread's vertices, and the faces around
    them, close in space, so the per-frame passes seldom touch data another core wrote (the
    99k-triangle surface skins in 1.2 instead of 1.7 ms on two threads). Ties keep index order.

    Args:
        vertices: (V, 3) float64 positions, m.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if len(vertices) == 0:
        return np.zeros(0, dtype=np.int64)
    low = vertices.min(axis=0)
    extent = max(float(np.ptp(vertices, axis=0).max()), 1e-300)
    cells = np.minimum(((vertices - low) / extent * 1024.0).astype(np.int64), 1023)
    code = np.zeros(len(vertices), dtype=np.int64)
    for bit in range(10):
        for axis in range(3):
            code |= ((cells[:, axis] >> bit) & 1) << (3 * bit + axis)
    return np.argsort(code, kind="stable").astype(np.int64)


def vertex_normals(
    vertices: np.ndarray,
    faces: np.ndarray,
    vertex_face_offsets: np.ndarray,
    vertex_face_ids: np.ndarray,
    normals_out: np.ndarray,
    *,
    face_normals_out: np.ndarray | None = None,
) -> None:
    """Unit area-weighted vertex normals of a triangle surface, written in place.

    ``n_v = sum_f (b_f - a_f) x (c_f - a_f)``, normalised, over the faces ``f = (a, b, c)`` around
    ``v`` (each cross product is twice the face area times its unit normal). Counter-clockwise
    faces give outward normals. A vertex in no face, or whose sum vanishes, gets (0, 0, 0).

    Args:
        vertices: (V, 3) float64 current (e.g. skinned) vertices, m.
        faces: (F, 3) int64 counter-clockwise triangles.
        vertex_face_offsets, vertex_face_ids: the CSR of :func:`vertex_face_csr` for ``faces``.
        normals_out: (V, 3) float64; overwritten with the unit normals. Must not share memory
            with ``vertices``.
        face_normals_out: (F, 3) float64 scratch, overwritten with each face's
            ``(b - a) x (c - a)`` (m^2; half its length is the face area); allocate it once.
            None allocates a temporary per call.

    Raises:
        ValueError: an array has the wrong dtype, shape or layout (the message names it).
    """
    vertex_count = _size(vertices, "vertices", 0)
    face_count = _size(faces, "faces", 0)
    _require(vertices, "vertices", _FLOAT, (vertex_count, 3))
    _require(faces, "faces", _INDEX, (face_count, 3))
    _require(vertex_face_offsets, "vertex_face_offsets", _INDEX, (vertex_count + 1,))
    _require(vertex_face_ids, "vertex_face_ids", _INDEX, (3 * face_count,))
    _require(normals_out, "normals_out", _FLOAT, (vertex_count, 3), out=True)
    if face_normals_out is None:
        face_normals_out = np.empty((face_count, 3), dtype=np.float64)
    _require(face_normals_out, "face_normals_out", _FLOAT, (face_count, 3), out=True)
    if np.may_share_memory(normals_out, vertices):
        raise ValueError("normals_out must not share memory with vertices.")
    face_area_normals(faces, vertices, face_normals_out)
    identity = np.arange(vertex_count, dtype=np.int64)
    gather_vertex_normals(
        vertex_face_offsets, vertex_face_ids, face_normals_out, identity, normals_out
    )


def _size(array: np.ndarray, name: str, axis: int) -> int:
    """``array.shape[axis]``, refusing a non-array or one with too few axes."""
    if not isinstance(array, np.ndarray):
        raise ValueError(f"{name} must be a numpy array, got {type(array).__name__}.")
    if array.ndim <= axis:
        raise ValueError(f"{name} must have at least {axis + 1} axes, got shape {array.shape}.")
    return array.shape[axis]


def _require(
    array: np.ndarray,
    name: str,
    dtype: np.dtype,
    shape: tuple[int, ...],
    *,
    out: bool = False,
) -> None:
    """Refuse an array that is not ``dtype``, C-contiguous, of ``shape`` and, for an output
    (``out``), writeable. The first test is the whole check (about 1 us); messages come after."""
    if (
        isinstance(array, np.ndarray)
        and array.dtype == dtype
        and array.shape == shape
        and array.flags.c_contiguous
        and (array.flags.writeable or not out)
    ):
        return
    if not isinstance(array, np.ndarray):
        raise ValueError(f"{name} must be a numpy array, got {type(array).__name__}.")
    if array.dtype != dtype:
        raise ValueError(f"{name} must have dtype {dtype}, got {array.dtype}.")
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}.")
    if not array.flags.c_contiguous:
        raise ValueError(f"{name} must be C-contiguous (np.ascontiguousarray once, not per frame).")
    raise ValueError(f"{name} must be writeable.")
