"""Numba kernels of the per-frame skinning: blended vertex positions and area-weighted normals.

Private to ``metacut.sim.skinning``; call them through :mod:`metacut.sim.skinning.eval_skin`,
which checks shapes and dtypes. Parameters come in groups: model arrays (no suffix), state inputs
(``_in``), outputs (``_out``, preallocated by the caller). No allocation, no Python objects.

Skinning runs in two passes. Per sphere, the blend term ``c_j + s_j R_j (v0 - c0_j) - v0`` is an
affine map of ``v0``, the sphere's displacement map ``u_j(v0) = A_j v0 + b_j`` with
``A_j = s_j R_j - I`` and ``b_j = (c_j - c0_j) - A_j c0_j``; per vertex, with weights summing to
1, ``v = v0 + sum_j w_j u_j(v0)``. The split halves the per-vertex work (one 3x4 map of 12
contiguous numbers per sphere instead of four arrays), and both ``A_j`` and ``b_j`` are exactly
zero at rest (``s = 1``, ``R = I``, ``c = c0``), so the rest pose comes back bit for bit.
"""

from __future__ import annotations

import math

from numba import njit, prange

from metacut.sim.parallel import prange_only


@njit(cache=True)
def sphere_displacement_maps(rest_centers, centers_in, rotations_in, radius_scale_in, maps_out):
    """Each sphere's displacement map ``[A_j | b_j]``, ``A_j = s_j R_j - I``,
    ``b_j = (c_j - c0_j) - A_j c0_j``.

    Serial: S is small (hundreds to a few thousand spheres, microseconds).

    Args:
        rest_centers: (S, 3) float64 rest sphere centres, m.
        centers_in: (S, 3) float64 current sphere centres, m.
        rotations_in: (S, 3, 3) float64 per-sphere rotations.
        radius_scale_in: (S,) float64 current radius / rest radius.
        maps_out: (S, 3, 4) float64: ``A_j`` (dimensionless) in columns 0-2, ``b_j`` (m) in
            column 3 (written).
    """
    for j in range(rest_centers.shape[0]):
        s = radius_scale_in[j]
        for a in range(3):
            for b in range(3):
                identity = 1.0 if a == b else 0.0
                maps_out[j, a, b] = s * rotations_in[j, a, b] - identity
        for a in range(3):
            moved = maps_out[j, a, 0] * rest_centers[j, 0]
            moved += maps_out[j, a, 1] * rest_centers[j, 1]
            moved += maps_out[j, a, 2] * rest_centers[j, 2]
            maps_out[j, a, 3] = (centers_in[j, a] - rest_centers[j, a]) - moved


@njit(cache=True, parallel=prange_only())
def skin_vertices(rest_vertices, skin_indices, skin_weights, maps_in, vertex_slots, vertices_out):
    """``v = v0 + sum_k w_k (A_j v0 + b_j)``, ``j = skin_indices[v, k]``, written to row
    ``vertex_slots[v]`` of ``vertices_out`` (the binding may be stored in another vertex order,
    e.g. a space-filling one that keeps each thread's vertices and faces together).

    Args:
        rest_vertices: (V, 3) float64 rest surface vertices, m.
        skin_indices: (V, K) int64 spheres each vertex follows.
        skin_weights: (V, K) float64, rows sum to 1 (padding slots have weight 0).
        maps_in: (S, 3, 4) float64 displacement maps from :func:`sphere_displacement_maps`.
        vertex_slots: (V,) int64 output row of each binding row (a permutation).
        vertices_out: (V, 3) float64 skinned vertices, m (written).
    """
    vertex_count, slot_count = skin_indices.shape
    for v in prange(vertex_count):
        x = rest_vertices[v, 0]
        y = rest_vertices[v, 1]
        z = rest_vertices[v, 2]
        dx = 0.0
        dy = 0.0
        dz = 0.0
        for k in range(slot_count):
            w = skin_weights[v, k]
            j = skin_indices[v, k]
            dx += w * (
                maps_in[j, 0, 0] * x
                + maps_in[j, 0, 1] * y
                + maps_in[j, 0, 2] * z
                + maps_in[j, 0, 3]
            )
            dy += w * (
                maps_in[j, 1, 0] * x
                + maps_in[j, 1, 1] * y
                + maps_in[j, 1, 2] * z
                + maps_in[j, 1, 3]
            )
            dz += w * (
                maps_in[j, 2, 0] * x
                + maps_in[j, 2, 1] * y
                + maps_in[j, 2, 2] * z
                + maps_in[j, 2, 3]
            )
        slot = vertex_slots[v]
        vertices_out[slot, 0] = x + dx
        vertices_out[slot, 1] = y + dy
        vertices_out[slot, 2] = z + dz


@njit(cache=True, parallel=prange_only())
def face_area_normals(faces, vertices_in, face_normals_out):
    """``(b - a) x (c - a)`` per face ``(a, b, c)``: twice the area times the unit normal.

    Args:
        faces: (F, 3) int64 counter-clockwise triangles.
        vertices_in: (V, 3) float64 current vertices, m.
        face_normals_out: (F, 3) float64, m^2 (written).
    """
    for f in prange(faces.shape[0]):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        ax = vertices_in[a, 0]
        ay = vertices_in[a, 1]
        az = vertices_in[a, 2]
        ux = vertices_in[b, 0] - ax
        uy = vertices_in[b, 1] - ay
        uz = vertices_in[b, 2] - az
        wx = vertices_in[c, 0] - ax
        wy = vertices_in[c, 1] - ay
        wz = vertices_in[c, 2] - az
        face_normals_out[f, 0] = uy * wz - uz * wy
        face_normals_out[f, 1] = uz * wx - ux * wz
        face_normals_out[f, 2] = ux * wy - uy * wx


@njit(cache=True, parallel=prange_only())
def gather_vertex_normals(
    vertex_face_offsets, vertex_face_ids, face_normals_in, vertex_slots, normals_out
):
    """Unit vertex normals: the normalised sum of the incident faces' area normals; CSR row v
    is written to row ``vertex_slots[v]`` of ``normals_out``.

    Gathering over the vertex -> face CSR (instead of scattering from faces) makes every vertex
    independent (the loop is a ``prange`` without races or thread-dependent results) and
    fixes the summation order (ascending face id). A vertex in no face, or whose sum vanishes, gets the zero vector.

    Args:
        vertex_face_offsets: (V + 1,) int64 CSR offsets into ``vertex_face_ids``.
        vertex_face_ids: (3 F,) int64 faces around each vertex, ascending.
        face_normals_in: (F, 3) float64 area normals from :func:`face_area_normals`, m^2.
        vertex_slots: (V,) int64 output row of each CSR row (a permutation).
        normals_out: (V, 3) float64 unit normals (written).
    """
    for v in prange(vertex_face_offsets.shape[0] - 1):
        nx = 0.0
        ny = 0.0
        nz = 0.0
        for p in range(vertex_face_offsets[v], vertex_face_offsets[v + 1]):
            f = vertex_face_ids[p]
            nx += face_normals_in[f, 0]
            ny += face_normals_in[f, 1]
            nz += face_normals_in[f, 2]
        slot = vertex_slots[v]
        length_squared = nx * nx + ny * ny + nz * nz
        if length_squared > 0.0:
            inverse = 1.0 / math.sqrt(length_squared)  # one division instead of three (-8 %)
            normals_out[slot, 0] = nx * inverse
            normals_out[slot, 1] = ny * inverse
            normals_out[slot, 2] = nz * inverse
        else:
            normals_out[slot, 0] = 0.0
            normals_out[slot, 1] = 0.0
            normals_out[slot, 2] = 0.0


@njit(cache=True)
def skin_frame(
    rest_vertices,
    skin_indices,
    skin_weights,
    faces,
    vertex_face_offsets,
    vertex_face_ids,
    rest_centers,
    rest_radii,
    point_positions_in,
    centre_points,
    rotations_in,
    radii_in,
    vertex_slots,
    centers_work,
    radius_scale_work,
    maps_work,
    face_normals_work,
    vertices_out,
    normals_out,
):
    """One frame of skinning in one call: sphere centres and radius factors from the point
    state, the displacement maps, the vertices, then the normals (no per-frame dispatch or
    checks: validate the arrays once through :func:`metacut.sim.skinning.eval_skin` and
    :func:`metacut.sim.skinning.vertex_normals`).

    Args:
        rest_vertices, skin_indices, skin_weights: the binding, as for :func:`skin_vertices`.
        faces, vertex_face_offsets, vertex_face_ids: triangles and their vertex -> face CSR.
        rest_centers: (S, 3) float64 rest sphere centres, m; rest_radii: (S,) float64, m.
        point_positions_in: (P, 3) float64 material points, m; centre_points: (S,) int64 the
            point at each sphere's centre.
        rotations_in: (S, 3, 3) float64 sphere rotations; radii_in: (S,) float64 radii, m.
        vertex_slots: (V,) int64 output row of each binding row and CSR row.
        centers_work (S, 3), radius_scale_work (S,), maps_work (S, 3, 4), face_normals_work
            (F, 3): float64 scratch.
        vertices_out, normals_out: (V, 3) float64 (written).
    """
    for j in range(centre_points.shape[0]):
        for a in range(3):
            centers_work[j, a] = point_positions_in[centre_points[j], a]
        radius_scale_work[j] = radii_in[j] / rest_radii[j]
    sphere_displacement_maps(rest_centers, centers_work, rotations_in, radius_scale_work, maps_work)
    skin_vertices(rest_vertices, skin_indices, skin_weights, maps_work, vertex_slots, vertices_out)
    face_area_normals(faces, vertices_out, face_normals_work)
    gather_vertex_normals(
        vertex_face_offsets, vertex_face_ids, face_normals_work, vertex_slots, normals_out
    )
