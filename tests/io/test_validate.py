"""Checks and repairs of metacut.io.validate on small hand-made surfaces and on random junk."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from metacut.errors import MeshError
from metacut.io.validate import (
    HOLE_EDGE_LIMIT,
    CheckedSurface,
    degenerate_faces,
    shell_ids,
    shell_volumes,
    validate_surface,
    weld_vertices,
)
from tests.conftest import edge_face_counts, make_box


def rotated_to_smallest(faces: np.ndarray) -> np.ndarray:
    """Each face cyclically rotated to start at its smallest index (same winding)."""
    shift = np.argmin(faces, axis=1)
    return np.take_along_axis(faces, (shift[:, None] + np.arange(3)) % 3, axis=1)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """V = (1/6) sum v0 . (v1 x v2), the divergence theorem for a closed surface."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->", v0, np.cross(v1, v2)) / 6.0)


def assert_valid(result: CheckedSurface, input_faces: np.ndarray) -> None:
    """The invariants every accepted surface must satisfy."""
    vertices, faces = result.vertices, result.faces
    assert vertices.dtype == np.float64 and faces.dtype == np.int64
    assert np.isfinite(vertices).all()
    assert np.array_equal(np.unique(faces), np.arange(vertices.shape[0]))
    assert (edge_face_counts(faces) == 2).all()
    assert not degenerate_faces(vertices, faces).any()
    assert (shell_volumes(vertices, faces, shell_ids(faces)) > 0).all()
    assert result.corner_sources.shape == faces.shape
    assert result.corner_sources.min() >= 0 and result.corner_sources.max() < input_faces.size


def cone(sides: int, height: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """An open cone: apex 0 over a ring of ``sides`` unit-radius vertices, base left open."""
    angles = 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([np.cos(angles), np.sin(angles), np.zeros(sides)], axis=1)
    vertices = np.vstack([[0.0, 0.0, height], ring])
    i = np.arange(sides)
    return vertices, np.stack([np.zeros(sides, dtype=np.int64), 1 + i, 1 + (i + 1) % sides], axis=1)


def test_clean_box_passes_unchanged():
    vertices, faces = make_box()
    result = validate_surface(vertices, faces, source="box.obj")
    assert result.notes == ()
    assert np.array_equal(result.faces, faces)
    assert np.array_equal(result.corner_sources, np.arange(36).reshape(12, 3))
    assert_valid(result, faces)


def test_weld_merges_identical_positions_and_drops_unused_vertices():
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [-0.0, 0, 0], [9, 9, 9]])
    welded, faces = weld_vertices(vertices, np.array([[3, 1, 2], [0, 2, 1]]))
    assert np.array_equal(welded, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert np.array_equal(faces, [[0, 1, 2], [0, 2, 1]])


def test_degenerate_faces_flags_repeated_index_and_zero_area():
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0, 0]])
    faces = np.array([[0, 1, 2], [0, 0, 2], [0, 1, 3]])  # fine, repeated, collinear
    assert degenerate_faces(vertices, faces).tolist() == [False, True, True]


def test_inverted_box_is_flipped_and_corners_follow():
    vertices, faces = make_box()
    result = validate_surface(vertices, faces[:, ::-1], source="inverted.obj")
    assert result.notes == ("reversed 12 faces of 1 inside-out shell (normals pointed inward)",)
    assert signed_volume(result.vertices, result.faces) == pytest.approx(1.0)
    # Each output corner must still come from an input corner at the same vertex.
    assert np.array_equal(faces[:, ::-1].reshape(-1)[result.corner_sources], result.faces)


def test_one_reversed_face_is_made_consistent():
    vertices, faces = make_box()
    faces[5] = faces[5, ::-1]
    result = validate_surface(vertices, faces, source="box.obj")
    assert result.notes == (
        "made the winding consistent: reversed 1 of 12 faces that disagreed with their neighbours",
    )
    assert np.array_equal(rotated_to_smallest(result.faces), rotated_to_smallest(make_box()[1]))


def test_open_box_is_refused_without_repair():
    vertices, faces = make_box()
    with pytest.raises(MeshError) as error:
        validate_surface(vertices, faces[2:], source="open.obj")
    message = str(error.value)
    assert message.startswith("open.obj: the surface is open: 4 boundary edges in 1 loop")
    assert "repair=True" in message


def test_open_box_is_filled_with_repair_and_new_corners_sit_at_their_vertex():
    vertices, faces = make_box()
    result = validate_surface(vertices, faces[2:], source="open.obj", repair=True)
    assert result.notes == ("filled 1 hole (boundary loops of 4 edges) with 2 triangles",)
    assert signed_volume(result.vertices, result.faces) == pytest.approx(1.0)
    assert np.array_equal(faces[2:].reshape(-1)[result.corner_sources], result.faces)
    assert_valid(result, faces[2:])


def test_hole_fill_respects_the_edge_limit():
    vertices, faces = cone(HOLE_EDGE_LIMIT)
    result = validate_surface(vertices, faces, source="cone.obj", repair=True)
    assert result.faces.shape[0] == 2 * HOLE_EDGE_LIMIT - 2
    vertices, faces = cone(HOLE_EDGE_LIMIT + 1)
    with pytest.raises(MeshError, match=r"opening of 65 edges .* too large to fill"):
        validate_surface(vertices, faces, source="cone.obj", repair=True)


def test_hole_fill_respects_the_area_limit():
    vertices, faces = cone(8, height=0.1)  # the missing base is most of the area
    with pytest.raises(MeshError, match=r"cone.obj: an opening of 8 edges .* 25% of the surface"):
        validate_surface(vertices, faces, source="cone.obj", repair=True)


def test_non_manifold_edge_is_refused():
    vertices, faces = make_box()
    vertices = np.vstack([vertices, [[0.5, -1.0, -1.0]]])
    faces = np.vstack([faces, [[0, 1, 8]]])  # a fin on the bottom-front edge
    with pytest.raises(MeshError) as error:
        validate_surface(vertices, faces, source="fin.obj")
    message = str(error.value)
    assert message.startswith("fin.obj: 1 non-manifold edge (shared by more than 2 faces)")
    assert "(0, 0, 0)-(1, 0, 0) in 3 faces" in message or "(1, 0, 0)-(0, 0, 0) in 3" in message


def test_boxes_touching_at_a_corner_are_refused():
    first, faces = make_box()
    second, _ = make_box(offset=(1.0, 1.0, 1.0))
    with pytest.raises(MeshError, match=r"1 non-manifold vertex .* at \(1, 1, 1\)"):
        validate_surface(np.vstack([first, second]), np.vstack([faces, faces + 8]), source="x")


def test_two_disjoint_boxes_are_two_shells():
    first, faces = make_box()
    second, _ = make_box(offset=(3.0, 0.0, 0.0))
    result = validate_surface(np.vstack([first, second]), np.vstack([faces, faces + 8]), source="x")
    assert result.notes == ("2 shells (disconnected closed surfaces), built one by one",)
    assert np.array_equal(shell_ids(result.faces), np.repeat([0, 1], 12))


def test_shell_volume_is_exact_far_from_the_origin():
    vertices, faces = make_box(offset=(1e6, -2e6, 3e6))
    assert shell_volumes(vertices, faces, np.zeros(12, dtype=np.int64)) == pytest.approx([1.0])


def test_moebius_strip_is_refused():
    sides = 12
    top, bottom = np.arange(sides), sides + np.arange(sides)
    following_top = np.r_[top[1:], bottom[0]]  # the half twist: the last quad joins top to bottom
    following_bottom = np.r_[bottom[1:], top[0]]
    faces = np.vstack(
        [
            np.stack([top, bottom, following_bottom], axis=1),
            np.stack([top, following_bottom, following_top], axis=1),
        ]
    )
    angle = 2 * np.pi * np.arange(sides) / sides
    twist = angle / 2
    center = np.stack([np.cos(angle), np.sin(angle), np.zeros(sides)], axis=1) * 3
    radial = np.stack([np.cos(angle), np.sin(angle), np.zeros(sides)], axis=1)
    across = np.cos(twist)[:, None] * radial + np.sin(twist)[:, None] * [0.0, 0.0, 1.0]
    vertices = np.vstack([center + across, center - across])
    with pytest.raises(MeshError, match="non-orientable"):
        validate_surface(vertices, faces, source="moebius.obj")


def test_doubled_triangle_is_a_flat_shell():
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    with pytest.raises(MeshError, match="1 shell enclosing no volume"):
        validate_surface(vertices, np.array([[0, 1, 2], [0, 2, 1]]), source="flat.obj")


def test_degenerate_face_is_refused_then_removed_with_repair():
    vertices, faces = make_box()
    faces = np.vstack([faces, [[0, 0, 1]]])
    with pytest.raises(MeshError, match=r"x.obj: 1 degenerate face .* repair=True"):
        validate_surface(vertices, faces, source="x.obj")
    result = validate_surface(vertices, faces, source="x.obj", repair=True)
    assert result.notes == ("removed 1 degenerate face (repeated vertex or zero area)",)
    assert np.array_equal(result.corner_sources, np.arange(36).reshape(12, 3))


@pytest.mark.parametrize(
    ("vertices", "faces", "expected"),
    [
        (
            [[0.0, 0, 0], [1, 0, 0], [np.nan, 1, 0]],
            [[0, 1, 2]],
            "vertices with NaN or infinite coordinates: 1 of 3",
        ),
        ([[0.0, 0, 0], [1, 0, 0], [0, np.inf, 0]], [[0, 1, 2]], "NaN or infinite"),
        ([[0.0, 0, 0], [1, 0, 0], [0, 1e300, 0]], [[0, 1, 2]], "a coordinate is 1e+300"),
        ([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]], "face corners index a vertex outside"),
        ([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, -1, 2]], "outside 0..2 (e.g. face 0"),
        ([[0.0, 0], [1, 0], [0, 1]], [[0, 1, 2]], "vertices must be an (N, 3) array"),
        ([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0.0, 1.0, 2.0]], "faces must be an (F, 3) array"),
        (np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), "the mesh is empty"),
    ],
)
def test_bad_arrays_are_refused(vertices, faces, expected):
    with pytest.raises(MeshError, match=r"^bad\.off: ") as error:
        validate_surface(np.array(vertices), np.array(faces), source="bad.off")
    assert expected in str(error.value)


SPECIAL_VALUES = [np.nan, np.inf, -np.inf, 1e300, -1e-300, 1e16]


@st.composite
def junk_vertices(draw: st.DrawFn) -> np.ndarray:
    """(N, 3 or 2) small-integer coordinates, some replaced by NaN, infinities or huge values."""
    shape = (draw(st.integers(0, 10)), draw(st.sampled_from([3, 3, 3, 2])))
    vertices = draw(arrays(np.float64, shape, elements=st.integers(-2, 2).map(float)))
    if vertices.size:
        spots = st.tuples(st.integers(0, vertices.size - 1), st.sampled_from(SPECIAL_VALUES))
        for spot, value in draw(st.lists(spots, max_size=2)):
            vertices.flat[spot] = value
    return vertices


junk_faces = arrays(
    np.int64, st.tuples(st.integers(0, 16), st.just(3)), elements=st.integers(-1, 10)
)


@settings(max_examples=100, deadline=None)
@given(vertices=junk_vertices(), faces=junk_faces, repair=st.booleans())
def test_random_arrays_give_a_valid_surface_or_mesh_error(vertices, faces, repair):
    try:
        result = validate_surface(vertices, faces, source="junk", repair=repair)
    except MeshError as error:
        assert str(error).startswith("junk: ")
        return
    assert_valid(result, faces)


@settings(max_examples=100, deadline=None)
@given(
    kept=st.lists(st.booleans(), min_size=12, max_size=12),
    flipped=st.lists(st.booleans(), min_size=12, max_size=12),
    order=st.permutations(range(12)),
    repair=st.booleans(),
)
def test_damaged_boxes_give_a_valid_surface_or_mesh_error(kept, flipped, order, repair):
    vertices, faces = make_box()
    faces = np.where(np.array(flipped)[:, None], faces[:, ::-1], faces)[np.array(order)]
    faces = faces[np.array(kept)[np.array(order)]]
    try:
        result = validate_surface(vertices, faces, source="box", repair=repair)
    except MeshError as error:
        assert str(error).startswith("box: ")
        return
    assert_valid(result, faces)
    assert signed_volume(result.vertices, result.faces) == pytest.approx(1.0)
