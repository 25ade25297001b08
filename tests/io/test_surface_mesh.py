"""load_surface_mesh on the shared real meshes, on small bad files and on random junk."""

from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from metacut.errors import MeshError
from metacut.io.surface_mesh import SurfaceMesh, load_surface_mesh
from metacut.io.validate import shell_ids
from tests.conftest import edge_face_counts, make_box

TETRA_VERTICES = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
TETRA_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])  # outward


def write_obj(path: Path, vertices, faces, *, corner_uvs=None, header: str = "") -> Path:
    """An OBJ with 1-based faces; with ``corner_uvs`` (F, 3, 2) one ``vt`` per face corner."""
    lines = [header] if header else []
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, dtype=float).tolist()]
    if corner_uvs is None:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    else:
        lines += [f"vt {u!r} {v!r}" for u, v in np.asarray(corner_uvs).reshape(-1, 2).tolist()]
        lines += [
            f"f {a + 1}/{3 * f + 1} {b + 1}/{3 * f + 2} {c + 1}/{3 * f + 3}"
            for f, (a, b, c) in enumerate(faces)
        ]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_off(path: Path, vertices, faces) -> Path:
    lines = ["OFF", f"{len(vertices)} {len(faces)} 0"]
    lines += [f"{x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, dtype=float).tolist()]
    lines += [f"3 {a} {b} {c}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def file_corners(path: Path) -> set[tuple[float, ...]]:
    """{(x, y, z, u, v)} of every face corner as the OBJ file writes it (v/vt indices)."""
    positions, uvs, corners = [], [], set()
    for line in path.read_text().splitlines():
        words = line.split()
        if words and words[0] == "v":
            positions.append(tuple(map(float, words[1:4])))
        elif words and words[0] == "vt":
            uvs.append(tuple(map(float, words[1:3])))
        elif words and words[0] == "f":
            for corner in words[1:]:
                v, vt = corner.split("/")[:2]
                corners.add(positions[int(v) - 1] + uvs[int(vt) - 1])
    return corners


def loaded_corners(mesh: SurfaceMesh) -> set[tuple[float, ...]]:
    rows = np.concatenate([mesh.vertices[mesh.faces], mesh.corner_uvs], axis=2).reshape(-1, 5)
    return set(map(tuple, rows.tolist()))


def seam_vertex_count(mesh: SurfaceMesh) -> int:
    """Welded vertices whose corners carry more than one distinct UV."""
    rows = np.column_stack([mesh.faces.reshape(-1), mesh.corner_uvs.reshape(-1, 2)])
    vertex_of_distinct_uv = np.unique(rows, axis=0)[:, 0].astype(np.int64)
    return int(np.sum(np.bincount(vertex_of_distinct_uv) > 1))


def assert_closed_outward(mesh: SurfaceMesh) -> None:
    assert mesh.vertices.dtype == np.float64 and mesh.vertices.flags.c_contiguous
    assert mesh.faces.dtype == np.int64
    assert (edge_face_counts(mesh.faces) == 2).all()
    assert mesh.volume() > 0


# --- the shared real meshes ---------------------------------------------------------------------


def test_sofa_liver_is_closed_only_after_welding(shared_data):
    path = shared_data / "sofa" / "liver-smoothUV.obj"
    raw = trimesh.load(path, process=False, force="mesh")
    assert (edge_face_counts(np.asarray(raw.faces)) == 1).any()  # seams split the file's mesh
    mesh = load_surface_mesh(path, scale=0.03)
    assert (mesh.vertex_count, mesh.face_count) == (2194, 4384)
    assert_closed_outward(mesh)
    assert mesh.notes == (
        "welded 5712 loaded vertices into 2194 by position",
        "scaled coordinates by 0.03 to metres",
    )
    assert mesh.volume() == pytest.approx(1.060e-3, rel=0.01)
    assert mesh.bbox_diagonal() == pytest.approx(0.2755, rel=1e-3)
    assert mesh.name == "liver-smoothUV"
    # The file has three vt only: every corner keeps one of them.
    assert np.unique(mesh.corner_uvs.reshape(-1, 2), axis=0).tolist() == [[0, 0], [1, 0], [1, 1]]


def test_openhelp_liver_in_millimetres(shared_data):
    mesh = load_surface_mesh(shared_data / "sofa_env" / "OpenHELP" / "Liver.stl", units="mm")
    assert (mesh.vertex_count, mesh.face_count) == (15365, 30726)
    extents = mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)
    assert extents == pytest.approx([0.1815, 0.1906, 0.1730], abs=1e-3)
    assert "welded 92178 loaded vertices into 15365 by position" in mesh.notes
    assert mesh.corner_uvs is None and mesh.texture is None
    assert_closed_outward(mesh)


@pytest.mark.parametrize(
    ("relative", "counts", "seams"),
    [
        ("sofa/tongue.obj", (2544, 5084), 69),  # quads, one vt per corner
        ("hubmap_ccf/VH_M_gallbladder.obj", (997, 1990), 54),
    ],
)
def test_real_unwraps_keep_every_corner_uv_at_the_seams(shared_data, relative, counts, seams):
    path = shared_data / relative
    mesh = load_surface_mesh(path)
    assert (mesh.vertex_count, mesh.face_count) == counts
    assert_closed_outward(mesh)
    assert seam_vertex_count(mesh) == seams
    assert loaded_corners(mesh) == file_corners(path)


def test_tongue_without_its_mtl_says_so(shared_data):
    mesh = load_surface_mesh(shared_data / "sofa" / "tongue.obj")
    assert "material library tongue.mtl not found; loaded without texture" in mesh.notes
    assert mesh.texture is None


def test_texture_option_loads_the_image(shared_data):
    folder = shared_data / "sofa_env" / "tissue_retraction"
    image = folder / "tissue_surface_texture.png"
    mesh = load_surface_mesh(folder / "tissue_surface.obj", texture=image)
    assert mesh.texture.shape == (1024, 1024, 3) and mesh.texture.dtype == np.uint8
    assert np.array_equal(mesh.texture, np.asarray(Image.open(image).convert("RGB")))
    assert mesh.corner_uvs.shape == (892, 3, 2)


def test_open_ply_skin_is_refused_and_too_large_to_repair(shared_data):
    path = shared_data / "opensurgsim" / "wound_deformable_with_texture.ply"
    with pytest.raises(MeshError, match=r"open: 41 boundary edges in 2 loops.*repair=True"):
        load_surface_mesh(path)
    with pytest.raises(MeshError, match=r"opening of 38 edges .* too large to fill"):
        load_surface_mesh(path, repair=True)


def test_pancreas_has_two_shells(shared_data):
    mesh = load_surface_mesh(shared_data / "sofa_env" / "OpenHELP" / "Pancreas.stl", units="mm")
    assert "2 shells (disconnected closed surfaces), built one by one" in mesh.notes
    assert np.bincount(shell_ids(mesh.faces)).tolist() == [6182, 8]


def test_off_aneurysm_loads_unchanged(shared_data):
    mesh = load_surface_mesh(shared_data / "sofa" / "aneurysm3D_1.off")
    assert (mesh.vertex_count, mesh.face_count, mesh.notes) == (7095, 14186, ())


# --- UVs and textures in small files ----------------------------------------------------------


def test_obj_mtl_texture_is_loaded_with_row_zero_at_the_top(tmp_path):
    Image.fromarray(np.array([[[255, 0, 0]], [[0, 0, 255]]], dtype=np.uint8)).save(
        tmp_path / "skin.png"
    )
    (tmp_path / "tetra.mtl").write_text("newmtl skin\nmap_Kd skin.png\n")
    uvs = np.random.default_rng(0).random((4, 3, 2))
    path = write_obj(
        tmp_path / "tetra.obj",
        TETRA_VERTICES,
        TETRA_FACES,
        corner_uvs=uvs,
        header="mtllib tetra.mtl\nusemtl skin",
    )
    mesh = load_surface_mesh(path)
    assert mesh.texture.tolist() == [[[255, 0, 0]], [[0, 0, 255]]]  # red on top
    assert np.array_equal(mesh.corner_uvs, uvs)
    assert mesh.notes == ("welded 12 loaded vertices into 4 by position", "texture from skin.png")


def test_inverted_obj_flips_corner_uvs_with_its_faces(tmp_path):
    uvs = np.random.default_rng(1).random((4, 3, 2))
    path = write_obj(tmp_path / "t.obj", TETRA_VERTICES, TETRA_FACES[:, ::-1], corner_uvs=uvs)
    mesh = load_surface_mesh(path)
    assert mesh.volume() == pytest.approx(1 / 6)
    assert loaded_corners(mesh) == file_corners(path)
    # each face is the file's face reversed, and its UVs moved with its corners
    for face, face_uvs in zip(mesh.faces, mesh.corner_uvs, strict=True):
        source = next(f for f in range(4) if set(TETRA_FACES[f]) == set(face))
        original = dict(zip(TETRA_FACES[source][::-1], uvs[source], strict=True))
        assert np.array_equal(face_uvs, [original[v] for v in face])


def test_ply_vertex_uvs_become_corner_uvs_and_its_texture_file_is_loaded(tmp_path):
    Image.fromarray(np.full((2, 3, 4), 7, dtype=np.uint8)).save(tmp_path / "skin.png")
    uvs = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    rows = [f"{x} {y} {z} {s} {t}" for (x, y, z), (s, t) in zip(TETRA_VERTICES, uvs, strict=True)]
    header = [
        "ply",
        "format ascii 1.0",
        "comment TextureFile skin.png",
        "element vertex 4",
        *[f"property double {name}" for name in "xyzst"],
        "element face 4",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    path = tmp_path / "tetra.ply"
    faces = [f"3 {a} {b} {c}" for a, b, c in TETRA_FACES]
    path.write_text("\n".join(header + rows + faces) + "\n")
    mesh = load_surface_mesh(path)
    assert np.array_equal(mesh.corner_uvs, uvs[mesh.faces])
    assert mesh.volume() == pytest.approx(1 / 6)
    assert mesh.texture.shape == (2, 3, 4) and mesh.notes[-1] == "texture from skin.png"


def test_obj_whose_mtl_names_a_missing_image_says_so(tmp_path):
    (tmp_path / "t.mtl").write_text("newmtl skin\nmap_Kd -s 1 1 1 gone.png\n")
    uvs = np.zeros((4, 3, 2))
    header = "mtllib t.mtl\nusemtl skin"
    path = write_obj(tmp_path / "t.obj", TETRA_VERTICES, TETRA_FACES, corner_uvs=uvs, header=header)
    mesh = load_surface_mesh(path)
    assert mesh.texture is None
    assert mesh.notes[-1] == "texture gone.png named by t.mtl not found; loaded without it"


@pytest.mark.parametrize(
    ("image_name", "content", "expected"),
    [
        ("missing.png", None, "missing.png: cannot be read as a texture image"),
        ("broken.png", b"not a png", "broken.png: cannot be read as a texture image"),
    ],
)
def test_bad_texture_option_is_refused(tmp_path, image_name, content, expected):
    if content is not None:
        (tmp_path / image_name).write_bytes(content)
    uvs = np.zeros((4, 3, 2))
    path = write_obj(tmp_path / "t.obj", TETRA_VERTICES, TETRA_FACES, corner_uvs=uvs)
    with pytest.raises(MeshError, match=expected):
        load_surface_mesh(path, texture=tmp_path / image_name)


def test_texture_option_needs_uvs(tmp_path):
    path = write_obj(tmp_path / "t.obj", TETRA_VERTICES, TETRA_FACES)
    with pytest.raises(MeshError, match=r"t\.obj: has no texture coordinates, so texture="):
        load_surface_mesh(path, texture=tmp_path / "any.png")


# --- scale and units ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "volume"),
    [
        ({}, 1.0),
        ({"scale": 0.5}, 0.125),
        ({"units": "cm"}, 1e-6),
        ({"units": "mm", "scale": 1e-3}, 1e-9),
    ],
)
def test_scale_and_units(tmp_path, options, volume):
    mesh = load_surface_mesh(write_off(tmp_path / "box.off", *make_box()), **options)
    assert mesh.volume() == pytest.approx(volume)


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        ({"scale": -1.0}, "scale must be a positive finite number (metres per unit), got -1.0"),
        ({"scale": 0}, "got 0"),
        ({"scale": float("nan")}, "got nan"),
        ({"scale": float("inf")}, "got inf"),
        ({"scale": "0.03"}, "got '0.03'"),
        ({"scale": True}, "got True"),
        ({"units": "inch"}, "units must be one of ['cm', 'm', 'mm'], got 'inch'"),
        ({"units": "mm", "scale": 0.03}, "scale=0.03 and units='mm' (scale 0.001) disagree"),
        ({"scale": 1e300}, "scale 1e+300 takes the coordinates out of floating-point range"),
    ],
)
def test_bad_scale_or_units_is_refused(tmp_path, options, expected):
    path = write_off(tmp_path / "box.off", *make_box(offset=(1e10, 0, 0)))
    with pytest.raises(MeshError) as error:
        load_surface_mesh(path, **options)
    assert expected in str(error.value)


# --- bad files -----------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match=r"nothing\.obj: no such file"):
        load_surface_mesh(tmp_path / "nothing.obj")


def test_unknown_extension(tmp_path):
    path = tmp_path / "points.xyz"
    path.write_text("0 0 0\n")
    with pytest.raises(MeshError) as error:
        load_surface_mesh(path)
    assert str(error.value) == (
        f"{path}: unknown surface format '.xyz'; supported: .obj, .ply, .stl, .off"
    )


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".off"])
def test_empty_file(tmp_path, suffix):
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    with pytest.raises(MeshError, match=rf"empty\{suffix}: (contains no triangles|cannot be read)"):
        load_surface_mesh(path)


def test_obj_with_only_points_has_no_triangles(tmp_path):
    path = tmp_path / "points.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(MeshError, match=r"points\.obj: contains no triangles"):
        load_surface_mesh(path)


def test_nan_coordinate(tmp_path):
    vertices, faces = make_box()
    vertices[3, 1] = np.nan
    with pytest.raises(MeshError, match=r"box\.obj: vertices with NaN or infinite coordinates"):
        load_surface_mesh(write_obj(tmp_path / "box.obj", vertices, faces))


def test_face_index_out_of_range(tmp_path):
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n")
    with pytest.raises(MeshError, match=r"bad\.obj: cannot be read as OBJ \(IndexError"):
        load_surface_mesh(path)


def test_degenerate_face_is_refused_then_removed(tmp_path):
    vertices, faces = make_box()
    path = write_obj(tmp_path / "box.obj", vertices, np.vstack([faces, [[0, 0, 1]]]))
    with pytest.raises(MeshError, match=r"box\.obj: 1 degenerate face .*repair=True"):
        load_surface_mesh(path)
    mesh = load_surface_mesh(path, repair=True)
    assert mesh.notes == ("removed 1 degenerate face (repeated vertex or zero area)",)
    assert mesh.face_count == 12


def test_non_manifold_edge(tmp_path):
    vertices, faces = make_box()
    vertices = np.vstack([vertices, [[0.5, -1.0, -1.0]]])
    path = write_obj(tmp_path / "fin.obj", vertices, np.vstack([faces, [[0, 1, 8]]]))
    with pytest.raises(MeshError, match=r"fin\.obj: 1 non-manifold edge .* in 3 faces"):
        load_surface_mesh(path, repair=True)


def test_open_box_is_refused_then_filled(tmp_path):
    vertices, faces = make_box()
    path = write_off(tmp_path / "open.off", vertices, faces[2:])  # bottom side removed
    with pytest.raises(MeshError) as error:
        load_surface_mesh(path)
    assert str(error.value).startswith(f"{path}: the surface is open: 4 boundary edges in 1 loop")
    assert "repair=True (CLI: --repair)" in str(error.value)
    mesh = load_surface_mesh(path, repair=True)
    assert mesh.notes == ("filled 1 hole (boundary loops of 4 edges) with 2 triangles",)
    assert_closed_outward(mesh)
    assert mesh.volume() == pytest.approx(1.0)


def test_inverted_box_is_flipped(tmp_path):
    vertices, faces = make_box()
    mesh = load_surface_mesh(write_off(tmp_path / "inside_out.off", vertices, faces[:, ::-1]))
    assert mesh.notes == ("reversed 12 faces of 1 inside-out shell (normals pointed inward)",)
    assert mesh.volume() == pytest.approx(1.0)


def test_two_disjoint_boxes_are_two_shells(tmp_path):
    first, faces = make_box()
    second, _ = make_box(offset=(2.0, 0.0, 0.0))
    path = write_off(
        tmp_path / "two.off", np.vstack([first, second]), np.vstack([faces, faces + 8])
    )
    mesh = load_surface_mesh(path)
    assert mesh.notes == ("2 shells (disconnected closed surfaces), built one by one",)
    assert np.bincount(shell_ids(mesh.faces)).tolist() == [12, 12]
    assert mesh.volume() == pytest.approx(2.0)


# --- random junk ---------------------------------------------------------------------------------

NUMBERS = st.one_of(
    st.integers(-3, 3).map(str),
    st.sampled_from(["nan", "inf", "-inf", "1e308", "1e-320", "0.5", "x"]),
)


@st.composite
def obj_like_text(draw: st.DrawFn) -> bytes:
    """OBJ lines with random numbers: vertices on a small grid, faces with random indices."""
    vertex = st.lists(NUMBERS, min_size=2, max_size=4).map(lambda w: "v " + " ".join(w))
    face = st.lists(st.integers(-9, 9).map(str), min_size=2, max_size=5).map(
        lambda w: "f " + " ".join(w)
    )
    lines = draw(st.lists(st.one_of(vertex, face, st.just("vt 0.5 0.5")), max_size=30))
    return "\n".join(lines).encode()


def _load_or_mesh_error(path: Path) -> None:
    try:
        mesh = load_surface_mesh(path, repair=True)
    except MeshError as error:
        assert str(path) in str(error)
        return
    assert isinstance(mesh, SurfaceMesh)
    assert_closed_outward(mesh)


@settings(max_examples=100, deadline=None)
@given(content=st.binary(max_size=600), suffix=st.sampled_from([".obj", ".ply", ".stl", ".off"]))
def test_random_bytes_give_a_surface_or_mesh_error(tmp_path_factory, content, suffix):
    path = tmp_path_factory.getbasetemp() / f"junk{suffix}"
    path.write_bytes(content)
    _load_or_mesh_error(path)


@settings(max_examples=100, deadline=None)
@given(content=obj_like_text())
def test_random_obj_text_gives_a_surface_or_mesh_error(tmp_path_factory, content):
    path = tmp_path_factory.getbasetemp() / "junk_text.obj"
    path.write_bytes(content)
    _load_or_mesh_error(path)
