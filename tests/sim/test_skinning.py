"""Per-frame skinning kernels against slow numpy references and closed-form motions.

References (style rule 14): :func:`reference_skin` evaluates ``v = sum_j w_j (c_j + s_j R_j
(v0 - c0_j))`` one vertex and one sphere at a time; :func:`reference_normals` scatters each
face's ``(b - a) x (c - a)`` to its corners and normalises. Tolerances are relative to the size of
the coordinates: the kernels evaluate the same sums in another order (and through the
displacement maps ``A_j v0 + b_j``), so they differ by a few ulps (~1e-16 relative), far inside
1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from metacut.geometry.skin_binding import blend_skin
from metacut.sim.skinning import (
    eval_skin,
    kernels,
    locality_order,
    vertex_face_csr,
    vertex_normals,
)

EPS = np.finfo(np.float64).eps


def reference_skin(rest_vertices, indices, weights, rest_centers, centers, rotations, scale):
    """Slow, readable ``v = sum_j w_j (c_j + s_j R_j (v0 - c0_j))``."""
    out = np.zeros_like(rest_vertices)
    for v in range(len(rest_vertices)):
        for j, w in zip(indices[v], weights[v], strict=True):
            offset = rest_vertices[v] - rest_centers[j]
            out[v] += w * (centers[j] + scale[j] * rotations[j] @ offset)
    return out


def reference_normals(vertices, faces):
    """Slow, readable area-weighted vertex normals (zero where the sum vanishes)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    face_normals = np.cross(b - a, c - a)  # |.| = 2 area, direction = outward for CCW faces
    summed = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(summed, faces[:, k], face_normals)
    length = np.linalg.norm(summed, axis=1, keepdims=True)
    return np.divide(summed, length, out=np.zeros_like(summed), where=length > 0.0)


def random_rotations(rng, count):
    """(count, 3, 3) proper rotations (QR of Gaussian matrices, sign-fixed, det +1)."""
    q, r = np.linalg.qr(rng.standard_normal((count, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0
    return np.ascontiguousarray(q)


def rotation(axis, angle):
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def organ_like_setup(seed=0, vertex_count=400, sphere_count=25, k=4):
    """Vertices of a stretched, shifted icosphere (~0.1 m, away from the origin) bound to random
    spheres with random weights summing to 1, some slots padded with weight 0 as ``bind_skin``
    does."""
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    stretch, shift = np.array([1.6, 1.0, 0.7]), np.array([0.11, -0.03, 0.2])
    vertices = np.ascontiguousarray(mesh.vertices[:vertex_count] * stretch + shift)
    centers = vertices[rng.choice(len(vertices), sphere_count, replace=False)] * 0.9
    indices = rng.integers(0, sphere_count, size=(len(vertices), k)).astype(np.int64)
    weights = rng.random((len(vertices), k))
    weights[rng.random((len(vertices), k)) < 0.2] = 0.0
    weights[:, 0] += 0.1
    weights /= weights.sum(axis=1, keepdims=True)
    return vertices, indices, weights, np.ascontiguousarray(centers)


def closed_mesh():
    """A closed, outward, non-convex surface: a capsule bent by a smooth displacement."""
    mesh = trimesh.creation.capsule(height=0.1, radius=0.02, count=[24, 24])
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    vertices = vertices + 0.01 * np.sin(40.0 * vertices[:, [2, 0, 1]])
    return np.ascontiguousarray(vertices), np.asarray(mesh.faces, dtype=np.int64)


def skin(rest_vertices, indices, weights, rest_centers, centers, rotations, scale):
    out = np.empty_like(rest_vertices)
    eval_skin(rest_vertices, indices, weights, rest_centers, centers, rotations, scale, out)
    return out


def normals_of(vertices, faces):
    offsets, face_ids = vertex_face_csr(faces, len(vertices))
    out = np.empty_like(vertices)
    vertex_normals(vertices, faces, offsets, face_ids, out)
    return out


# --- skinning ---------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_skinning_matches_the_reference_on_random_data(seed):
    rng = np.random.default_rng(seed)
    v0, idx, w, c0 = organ_like_setup(seed)
    centers = c0 + 0.02 * rng.standard_normal(c0.shape)
    rotations = random_rotations(rng, len(c0))
    scale = rng.uniform(0.7, 1.4, len(c0))
    got = skin(v0, idx, w, c0, centers, rotations, scale)
    expected = reference_skin(v0, idx, w, c0, centers, rotations, scale)
    size = np.abs(expected).max()
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * size)


def test_skinning_matches_blend_skin_without_bulging():
    rng = np.random.default_rng(5)
    v0, idx, w, c0 = organ_like_setup(5)
    centers = c0 + 0.01 * rng.standard_normal(c0.shape)
    rotations = random_rotations(rng, len(c0))
    got = skin(v0, idx, w, c0, centers, rotations, np.ones(len(c0)))
    expected = blend_skin(idx, w, v0, c0, centers, rotations)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_rest_pose_is_reproduced_bit_for_bit():
    # At rest every displacement map is exactly zero (A = 1*I - I, b = (c0 - c0) - 0 c0), so
    # v = v0 + 0 exactly: stronger than the 1e-15 relative the design asks for.
    v0, idx, w, c0 = organ_like_setup(7)
    identity = np.ascontiguousarray(np.broadcast_to(np.eye(3), (len(c0), 3, 3)))
    got = skin(v0, idx, w, c0, c0.copy(), identity, np.ones(len(c0)))
    np.testing.assert_array_equal(got, v0)


def test_rigid_motion_of_all_spheres_moves_the_surface_rigidly():
    # R_j = Q, c_j = Q c0_j + t  =>  v = sum_j w_j (Q c0_j + t + Q (v0 - c0_j)) = Q v0 + t.
    v0, idx, w, c0 = organ_like_setup(8)
    q = rotation([1.0, 2.0, 0.5], 2.3)
    t = np.array([0.3, -0.1, 0.2])
    rotations = np.ascontiguousarray(np.broadcast_to(q, (len(c0), 3, 3)))
    got = skin(v0, idx, w, c0, c0 @ q.T + t, rotations, np.ones(len(c0)))
    expected = v0 @ q.T + t
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9 * np.abs(expected).max())
    # In fact it is far tighter: rounding only (a few ulps of the coordinates).
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-14 * np.abs(expected).max())


def test_pure_translation_is_exact_to_rounding():
    # c_j = c0_j + t, R = I, s = 1  =>  A_j = 0 exactly, b_j = fl(fl(c0_j + t) - c0_j) ~ t.
    v0, idx, w, c0 = organ_like_setup(9)
    t = np.array([-0.25, 0.125, 0.7])
    identity = np.ascontiguousarray(np.broadcast_to(np.eye(3), (len(c0), 3, 3)))
    got = skin(v0, idx, w, c0, c0 + t, identity, np.ones(len(c0)))
    size = np.abs(v0).max() + np.abs(t).max()
    np.testing.assert_allclose(got, v0 + t, rtol=0, atol=8 * EPS * size)


def test_uniform_radius_scale_about_one_sphere_scales_the_surface():
    # All vertices bound to one sphere j with s = 2, R = I, c = c0: v = c0 + 2 (v0 - c0).
    v0, _, _, c0 = organ_like_setup(10)
    idx = np.full((len(v0), 4), 3, dtype=np.int64)
    w = np.array([[1.0, 0.0, 0.0, 0.0]]).repeat(len(v0), axis=0)
    identity = np.ascontiguousarray(np.broadcast_to(np.eye(3), (len(c0), 3, 3)))
    got = skin(v0, idx, w, c0, c0.copy(), identity, np.full(len(c0), 2.0))
    np.testing.assert_allclose(got, c0[3] + 2.0 * (v0 - c0[3]), rtol=0, atol=1e-15)


def test_sphere_maps_out_is_reused_and_holds_the_affine_maps():
    rng = np.random.default_rng(11)
    v0, idx, w, c0 = organ_like_setup(11)
    centers = c0 + 0.01 * rng.standard_normal(c0.shape)
    rotations = random_rotations(rng, len(c0))
    scale = rng.uniform(0.9, 1.1, len(c0))
    maps = np.full((len(c0), 3, 4), np.nan)
    out = np.full_like(v0, np.nan)
    eval_skin(v0, idx, w, c0, centers, rotations, scale, out, sphere_maps_out=maps)
    a = scale[:, None, None] * rotations - np.eye(3)
    np.testing.assert_allclose(maps[:, :, :3], a, rtol=0, atol=1e-15)
    b = centers - c0 - np.einsum("sab,sb->sa", a, c0)
    np.testing.assert_allclose(maps[:, :, 3], b, rtol=0, atol=1e-15)
    np.testing.assert_allclose(out, skin(v0, idx, w, c0, centers, rotations, scale), atol=0)


# --- normals ----------------------------------------------------------------------------------


def test_vertex_face_csr_lists_each_vertex_faces_in_ascending_order():
    vertices, faces = closed_mesh()
    offsets, face_ids = vertex_face_csr(faces, len(vertices) + 1)  # one extra, isolated vertex
    assert offsets.dtype == face_ids.dtype == np.int64
    assert offsets[0] == 0 and offsets[-1] == 3 * len(faces) and len(face_ids) == 3 * len(faces)
    for v in range(len(vertices) + 1):
        expected = np.flatnonzero((faces == v).any(axis=1))
        np.testing.assert_array_equal(face_ids[offsets[v] : offsets[v + 1]], expected)


def test_normals_match_the_reference():
    rng = np.random.default_rng(12)
    vertices, faces = closed_mesh()
    vertices = vertices + 0.002 * rng.standard_normal(vertices.shape)  # irregular triangles
    np.testing.assert_allclose(
        normals_of(vertices, faces), reference_normals(vertices, faces), rtol=0, atol=1e-12
    )


def test_normals_are_unit_and_outward():
    vertices, faces = closed_mesh()
    normals = normals_of(vertices, faces)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=0, atol=4 * EPS)
    # Closed form on a sphere: the area-weighted normal of a symmetric icosphere vertex is the
    # radial direction up to the discretisation (measured 0.012 rad at most at 642 vertices,
    # edges ~0.15 rad long); 0.02 rad leaves margin.
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    sv = np.asarray(sphere.vertices, dtype=np.float64)
    sn = normals_of(sv, np.asarray(sphere.faces, dtype=np.int64))
    radial = sv / np.linalg.norm(sv, axis=1, keepdims=True)
    assert np.einsum("ij,ij->i", sn, radial).min() > np.cos(0.02)


def test_normals_of_a_rigidly_moved_closed_mesh_are_the_rotated_rest_normals():
    vertices, faces = closed_mesh()
    q = rotation([0.3, -1.0, 0.8], 1.1)
    moved = vertices @ q.T + np.array([0.5, 0.2, -0.4])
    np.testing.assert_allclose(
        normals_of(moved, faces), normals_of(vertices, faces) @ q.T, rtol=0, atol=1e-12
    )


def test_skinned_rigid_motion_gives_rotated_normals():
    """eval_skin then vertex_normals, the per-frame pair, on a closed surface bound to spheres."""
    rng = np.random.default_rng(13)
    vertices, faces = closed_mesh()
    c0 = vertices[rng.choice(len(vertices), 12, replace=False)] * 0.8
    idx = rng.integers(0, 12, size=(len(vertices), 4)).astype(np.int64)
    w = rng.random((len(vertices), 4))
    w /= w.sum(axis=1, keepdims=True)
    q = rotation([1.0, 0.0, 1.0], -0.9)
    t = np.array([0.01, 0.02, 0.03])
    rotations = np.ascontiguousarray(np.broadcast_to(q, (12, 3, 3)))
    moved = skin(vertices, idx, w, c0, c0 @ q.T + t, rotations, np.ones(12))
    np.testing.assert_allclose(
        normals_of(moved, faces), normals_of(vertices, faces) @ q.T, rtol=0, atol=1e-12
    )


def test_isolated_and_degenerate_vertices_get_zero_normals():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [2, 0, 0], [3, 0, 0]], float)
    faces = np.array([[0, 1, 2], [1, 4, 5]], dtype=np.int64)  # face 1 is collinear: zero area
    normals = normals_of(vertices, faces)
    np.testing.assert_array_equal(normals[[0, 1, 2]], [[0, 0, 1]] * 3)
    np.testing.assert_array_equal(normals[[3, 4, 5]], np.zeros((3, 3)))


def test_face_normals_out_holds_twice_the_area_times_the_normal():
    vertices, faces = closed_mesh()
    offsets, face_ids = vertex_face_csr(faces, len(vertices))
    face_normals = np.empty((len(faces), 3))
    normals = np.empty_like(vertices)
    vertex_normals(vertices, faces, offsets, face_ids, normals, face_normals_out=face_normals)
    areas = trimesh.Trimesh(vertices, faces, process=False).area_faces
    np.testing.assert_allclose(np.linalg.norm(face_normals, axis=1), 2.0 * areas, rtol=1e-12)


# --- the Python source of the kernels (numba off) ---------------------------------------------


def python_source(kernel):
    """The kernel's Python function (itself when the suite runs under NUMBA_DISABLE_JIT=1)."""
    return getattr(kernel, "py_func", kernel)


def test_kernels_python_source_matches_the_compiled_kernels():
    """Each kernel's ``py_func`` (its Python source, prange run as range) gives what the compiled
    kernel gives, so the source stays debuggable with NUMBA_DISABLE_JIT=1."""
    rng = np.random.default_rng(14)
    v0, idx, w, c0 = organ_like_setup(14, vertex_count=60, sphere_count=8)
    centers = c0 + 0.01 * rng.standard_normal(c0.shape)
    rotations = random_rotations(rng, len(c0))
    scale = rng.uniform(0.9, 1.1, len(c0))
    maps_jit, maps_py = np.empty((len(c0), 3, 4)), np.empty((len(c0), 3, 4))
    kernels.sphere_displacement_maps(c0, centers, rotations, scale, maps_jit)
    python_source(kernels.sphere_displacement_maps)(c0, centers, rotations, scale, maps_py)
    np.testing.assert_allclose(maps_py, maps_jit, rtol=0, atol=1e-15)
    out_jit, out_py = np.empty_like(v0), np.empty_like(v0)
    slots = rng.permutation(len(v0)).astype(np.int64)
    kernels.skin_vertices(v0, idx, w, maps_jit, slots, out_jit)
    python_source(kernels.skin_vertices)(v0, idx, w, maps_jit, slots, out_py)
    np.testing.assert_allclose(out_py, out_jit, rtol=0, atol=1e-15)
    in_order = np.empty_like(v0)
    kernels.skin_vertices(v0, idx, w, maps_jit, np.arange(len(v0)), in_order)
    np.testing.assert_array_equal(out_jit[slots], in_order)

    vertices, faces = closed_mesh()
    offsets, face_ids = vertex_face_csr(faces, len(vertices))
    fn_jit, fn_py = np.empty((len(faces), 3)), np.empty((len(faces), 3))
    kernels.face_area_normals(faces, vertices, fn_jit)
    python_source(kernels.face_area_normals)(faces, vertices, fn_py)
    np.testing.assert_allclose(fn_py, fn_jit, rtol=0, atol=1e-18)
    n_jit, n_py = np.empty_like(vertices), np.empty_like(vertices)
    slots = rng.permutation(len(vertices)).astype(np.int64)
    kernels.gather_vertex_normals(offsets, face_ids, fn_jit, slots, n_jit)
    python_source(kernels.gather_vertex_normals)(offsets, face_ids, fn_jit, slots, n_py)
    np.testing.assert_allclose(n_py, n_jit, rtol=0, atol=1e-15)
    in_order = np.empty_like(vertices)
    kernels.gather_vertex_normals(offsets, face_ids, fn_jit, np.arange(len(vertices)), in_order)
    np.testing.assert_array_equal(n_jit[slots], in_order)


# --- boundary checks --------------------------------------------------------------------------


def skin_arguments():
    v0, idx, w, c0 = organ_like_setup(15, vertex_count=30, sphere_count=5)
    identity = np.ascontiguousarray(np.broadcast_to(np.eye(3), (5, 3, 3)))
    return {
        "rest_vertices": v0,
        "skin_indices": idx,
        "skin_weights": w,
        "rest_centers": c0,
        "centers": c0.copy(),
        "rotations": identity,
        "radius_scale": np.ones(5),
        "vertices_out": np.empty_like(v0),
    }


@pytest.mark.parametrize(
    ("name", "bad", "message"),
    [
        ("rest_vertices", lambda a: a.astype(np.float32), "rest_vertices must have dtype float64"),
        ("skin_indices", lambda a: a.astype(np.int32), "skin_indices must have dtype int64"),
        ("skin_weights", lambda a: a[:, :3].copy(), r"skin_weights must have shape \(30, 4\)"),
        ("centers", lambda a: a[:4].copy(), r"centers must have shape \(5, 3\), got \(4, 3\)"),
        ("rotations", lambda a: a[:, :2].copy(), r"rotations must have shape \(5, 3, 3\)"),
        ("radius_scale", lambda a: np.ones((5, 1)), r"radius_scale must have shape \(5,\)"),
        ("vertices_out", lambda a: np.asfortranarray(a), "vertices_out must be C-contiguous"),
        ("rest_centers", lambda a: a.tolist(), "rest_centers must be a numpy array, got list"),
    ],
)
def test_eval_skin_refuses_bad_arrays_naming_them(name, bad, message):
    arguments = skin_arguments()
    arguments[name] = bad(arguments[name])
    with pytest.raises(ValueError, match=message):
        eval_skin(*arguments.values())


def test_eval_skin_refuses_read_only_or_aliased_output():
    arguments = skin_arguments()
    arguments["vertices_out"].flags.writeable = False
    with pytest.raises(ValueError, match="vertices_out must be writeable"):
        eval_skin(*arguments.values())
    arguments = skin_arguments()
    arguments["vertices_out"] = arguments["rest_vertices"]
    with pytest.raises(ValueError, match="vertices_out must not share memory with rest_vertices"):
        eval_skin(*arguments.values())
    arguments = skin_arguments()
    with pytest.raises(ValueError, match=r"sphere_maps_out must have shape \(5, 3, 4\)"):
        eval_skin(*arguments.values(), sphere_maps_out=np.empty((5, 3, 3)))


def test_vertex_normals_and_csr_refuse_bad_input():
    vertices, faces = closed_mesh()
    offsets, face_ids = vertex_face_csr(faces, len(vertices))
    out = np.empty_like(vertices)
    with pytest.raises(ValueError, match="faces must have dtype int64, got int32"):
        vertex_normals(vertices, faces.astype(np.int32), offsets, face_ids, out)
    with pytest.raises(ValueError, match=r"vertex_face_offsets must have shape"):
        vertex_normals(vertices, faces, offsets[:-1].copy(), face_ids, out)
    with pytest.raises(ValueError, match="normals_out must not share memory with vertices"):
        vertex_normals(vertices, faces, offsets, face_ids, vertices)
    with pytest.raises(ValueError, match=r"outside \[0, vertex_count=10\)"):
        vertex_face_csr(faces, 10)
    with pytest.raises(ValueError, match=r"faces must be an \(F, 3\) integer array"):
        vertex_face_csr(faces.astype(np.float64), len(vertices))


def test_locality_order_is_a_permutation_that_keeps_neighbours_close():
    rng = np.random.default_rng(3)
    points = rng.uniform(-0.1, 0.1, (2000, 3))
    order = locality_order(points)
    assert sorted(order.tolist()) == list(range(len(points)))
    # Consecutive vertices in Morton order are far closer than in the input order.
    step = np.linalg.norm(np.diff(points[order], axis=0), axis=1).mean()
    assert step < 0.3 * np.linalg.norm(np.diff(points, axis=0), axis=1).mean()
    assert locality_order(np.zeros((0, 3))).shape == (0,)
