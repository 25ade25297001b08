"""Exports: SOFA .sph spheres and textured OBJs (organ surfaces, pieces with cut faces), checked
by reading them back as other tools do."""

from __future__ import annotations

import dataclasses
import errno
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from metacut.errors import MetacutError
from metacut.io.export import read_sph, write_piece_obj, write_sph, write_surface_obj
from metacut.io.surface_mesh import CAPSULE, CUT_FACE, SurfaceMesh
from metacut.sim.cutting.pieces import PieceSurface
from tests.conftest import SHARED_DATA

LIVER_SPH = SHARED_DATA / "sofa" / "liver.sph"


def parse_like_sofa(text: str) -> tuple[list[list[float]], list[str]]:
    """Spheres and warnings as SOFA's SphereLoader::doLoad reads them (token by token).

    The first line is skipped; then ``nums`` takes one integer, ``sphe`` takes an index and four
    floats, a token starting with ``#`` skips the rest of its line, anything else is warned about.
    """
    tokens = []
    for line in text.splitlines()[1:]:
        for token in line.split():
            if token.startswith("#"):
                break
            tokens.append(token)
    spheres, warnings, at = [], [], 0
    while at < len(tokens):
        keyword = tokens[at]
        if keyword == "nums":
            int(tokens[at + 1])
            at += 2
        elif keyword == "sphe":
            int(tokens[at + 1])
            spheres.append([float(t) for t in tokens[at + 2 : at + 6]])
            at += 6
        else:
            warnings.append(keyword)
            at += 1
    return spheres, warnings


def random_spheres(count: int = 40) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(11)
    centers = rng.normal(scale=0.05, size=(count, 3))
    centers[0] = [1e-300, -0.0, 0.1 + 0.2]  # awkward values that must survive exactly
    radii = rng.uniform(1e-4, 5e-3, size=count)
    return centers, radii


def test_read_sph_parses_the_sofa_liver() -> None:
    centers, radii = read_sph(LIVER_SPH)

    # The file's header says "#nums 27", but that line is a comment and 34 spheres follow.
    assert centers.shape == (34, 3) and radii.shape == (34,)
    assert centers.dtype == radii.dtype == np.float64
    assert centers[0].tolist() == [-4.0, 1.25, 0.0] and radii[0] == 0.85
    assert centers[-1].tolist() == [1.0, 4.25, 1.0] and radii[-1] == 0.85
    assert set(radii.tolist()) == {0.35, 0.85}
    expected, warnings = parse_like_sofa(LIVER_SPH.read_text())
    assert np.column_stack([centers, radii]).tolist() == expected and warnings == []


def test_sph_round_trip_is_exact_and_sofa_reads_it(tmp_path: Path) -> None:
    path = tmp_path / "spheres.sph"
    centers, radii = random_spheres()

    write_sph(path, centers, radii)
    loaded_centers, loaded_radii = read_sph(path)

    assert loaded_centers.tobytes() == centers.tobytes()
    assert loaded_radii.tobytes() == radii.tobytes()
    lines = path.read_text().splitlines()
    assert lines[0] == "sph 1.0"
    assert "nums 40" in lines
    sphere_lines = [line.split() for line in lines if line.startswith("sphe ")]
    assert [int(fields[1]) for fields in sphere_lines] == list(range(1, 41))
    sofa_spheres, warnings = parse_like_sofa(path.read_text())
    assert warnings == []
    assert np.array_equal(np.array(sofa_spheres), np.column_stack([centers, radii]))


def test_sph_with_no_spheres(tmp_path: Path) -> None:
    path = tmp_path / "none.sph"
    write_sph(path, np.zeros((0, 3)), np.zeros(0))

    centers, radii = read_sph(path)

    assert centers.shape == (0, 3) and radii.shape == (0,)


@pytest.mark.parametrize(
    ("centers", "radii", "message"),
    [
        (np.zeros((2, 2)), np.ones(2), r"must be \(S, 3\) .* got \(2, 2\) and \(2,\)"),
        (np.zeros((2, 3)), np.ones(3), r"must be \(S, 3\) .* got \(2, 3\) and \(3,\)"),
        (np.zeros((1, 3)), np.zeros(1), "every radius finite and > 0"),
        (np.full((1, 3), np.nan), np.ones(1), "every centre must be finite"),
    ],
)
def test_write_sph_refuses_bad_spheres(
    tmp_path: Path, centers: np.ndarray, radii: np.ndarray, message: str
) -> None:
    with pytest.raises(MetacutError, match=message):
        write_sph(tmp_path / "bad.sph", centers, radii)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("sphere 2.0\nsphe 1 0 0 0 1\n", "first line is not 'sph 1.0'"),
        ("", "first line is not 'sph 1.0'"),
        ("sph 1.0\nsphe 1 0 0 0\n", r"line 2: 'sphe 1 0 0 0': 4 fields after 'sphe', expected 5"),
        ("sph 1.0\n\nsphe 1 0 0 x 1\n", "line 3: 'sphe 1 0 0 x 1': could not convert"),
        ("sph 1.0\nsphe a 0 0 0 1\n", "line 2: 'sphe a 0 0 0 1': invalid literal for int"),
        ("sph 1.0\nsphr 1 0 0 0 1\n", "line 2: 'sphr 1 0 0 0 1' is not 'sphe i x y z r'"),
        ("sph 1.0\nnums 2\nsphe 1 0 0 0 1\n", "says 'nums 2' but holds 1 'sphe' lines"),
        ("sph 1.0\nsphe 1 0 0 0 -1\n", "every radius finite and > 0"),
        ("sph 1.0\nsphe 1 0 inf 0 1\n", "every centre must be finite"),
    ],
)
def test_read_sph_refuses_bad_files(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.sph"
    path.write_text(text)

    with pytest.raises(MetacutError, match=message) as caught:
        read_sph(path)

    assert str(path) in str(caught.value)


def test_read_sph_accepts_comments_crlf_and_trailing_comments(tmp_path: Path) -> None:
    path = tmp_path / "commented.sph"
    path.write_bytes(b"sph 1.0\r\n# a comment\r\n#nums 9\r\nsphe 1 1 2 3 0.5 # tail\r\n")

    centers, radii = read_sph(path)

    assert centers.tolist() == [[1.0, 2.0, 3.0]] and radii.tolist() == [0.5]


def test_read_sph_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MetacutError, match=r"absent\.sph: cannot be read .*; check the path"):
        read_sph(tmp_path / "absent.sph")


def test_failed_sph_write_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "spheres.sph"
    write_sph(path, np.zeros((1, 3)), np.ones(1))
    old = path.read_bytes()

    def disk_full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)
    with pytest.raises(MetacutError, match=r"spheres\.sph: cannot be written .*No space left"):
        write_sph(path, *random_spheres())
    monkeypatch.undo()

    assert path.read_bytes() == old
    assert [p.name for p in tmp_path.iterdir()] == ["spheres.sph"]


def seamed_mesh(*, channels: int = 3, uvs: bool = True, texture: bool = True) -> SurfaceMesh:
    """An icosphere (0.1 m) with per-corner UVs that repeat (seams) and a random texture."""
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=0.1)
    rng = np.random.default_rng(5)
    faces = np.asarray(sphere.faces, dtype=np.int64)
    corner_uvs = rng.integers(0, 5, size=(len(faces), 3, 2)) / 4.0 + 1.0 / 3.0
    image = rng.integers(0, 256, size=(8, 16, channels), dtype=np.uint8)
    return SurfaceMesh(
        vertices=np.asarray(sphere.vertices, dtype=np.float64),
        faces=faces,
        corner_uvs=corner_uvs if uvs else None,
        texture=image if texture else None,
        name="ico",
    )


def test_textured_obj_loads_back_in_trimesh(tmp_path: Path) -> None:
    mesh = seamed_mesh()

    written = write_surface_obj(tmp_path / "ico.obj", mesh)
    loaded = trimesh.load(written[0], process=False)

    assert written == [tmp_path / "ico.obj", tmp_path / "ico.mtl", tmp_path / "ico.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ico.mtl", "ico.obj", "ico.png"]
    assert len(loaded.faces) == mesh.face_count
    # trimesh splits vertices at UV seams; welded by position they are the original ones.
    assert np.array_equal(np.unique(loaded.vertices, axis=0), np.unique(mesh.vertices, axis=0))
    assert np.array_equal(loaded.vertices[loaded.faces], mesh.vertices[mesh.faces])
    assert np.array_equal(loaded.visual.uv[loaded.faces], mesh.corner_uvs)
    assert np.array_equal(np.asarray(loaded.visual.material.image), mesh.texture)


def test_obj_text_layout(tmp_path: Path) -> None:
    mesh = seamed_mesh()

    obj_path, mtl_path, _ = write_surface_obj(tmp_path / "ico.obj", mesh)

    lines = obj_path.read_text().splitlines()
    distinct_uvs = np.unique(mesh.corner_uvs.reshape(-1, 2), axis=0)
    assert "mtllib ico.mtl" in lines and "usemtl ico" in lines
    assert sum(line.startswith("v ") for line in lines) == mesh.vertex_count
    assert sum(line.startswith("vt ") for line in lines) == len(distinct_uvs) < 3 * mesh.face_count
    face_lines = [line for line in lines if line.startswith("f ")]
    assert len(face_lines) == mesh.face_count
    assert all(len(corner.split("/")) == 2 for corner in face_lines[0].split()[1:])
    assert "map_Kd ico.png" in mtl_path.read_text().splitlines()


@pytest.mark.parametrize("channels", [3, 4])
def test_png_pixels_equal_the_texture(tmp_path: Path, channels: int) -> None:
    mesh = seamed_mesh(channels=channels)

    png_path = write_surface_obj(tmp_path / "ico.obj", mesh)[2]

    with Image.open(png_path) as image:
        assert np.array_equal(np.asarray(image), mesh.texture)


def test_obj_without_uvs_or_texture(tmp_path: Path) -> None:
    mesh = seamed_mesh(uvs=False, texture=False)

    written = write_surface_obj(tmp_path / "plain.obj", mesh)
    loaded = trimesh.load(written[0], process=False)

    assert written == [tmp_path / "plain.obj", tmp_path / "plain.mtl"]
    text = written[0].read_text()
    assert "\nvt " not in text and "/" not in text.split("usemtl plain", 1)[1]
    assert "map_Kd" not in written[1].read_text()
    assert np.array_equal(loaded.vertices, mesh.vertices)
    assert np.array_equal(loaded.faces, mesh.faces)


@pytest.mark.parametrize(
    ("name", "mesh", "message"),
    [
        ("my organ.obj", seamed_mesh(), "must end in .obj and contain no spaces"),
        ("organ.stl", seamed_mesh(), "must end in .obj and contain no spaces"),
        (
            "organ.obj",
            SurfaceMesh(vertices=np.full((3, 3), np.nan), faces=np.array([[0, 1, 2]])),
            "non-finite vertex positions or UVs",
        ),
        (
            "organ.obj",
            SurfaceMesh(
                vertices=np.eye(3), faces=np.array([[0, 1, 2]]), texture=np.zeros((2, 2, 3))
            ),
            r"texture of mesh 'organ' is float64 \(2, 2, 3\), expected",
        ),
    ],
)
def test_obj_export_refuses_bad_input(
    tmp_path: Path, name: str, mesh: SurfaceMesh, message: str
) -> None:
    with pytest.raises(MetacutError, match=message):
        write_surface_obj(tmp_path / name, mesh)
    assert list(tmp_path.iterdir()) == []


def cut_piece(*, uvs: bool = True, images: bool = True, cut: bool = True) -> PieceSurface:
    """The seamed icosphere as a piece: faces with x > 3 cm are cut faces (when ``cut``), with
    a capsule texture and a smaller cut-face texture (when ``images``)."""
    mesh = seamed_mesh(uvs=uvs, texture=images)
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    materials = np.where(cut & (centres[:, 0] > 0.03), CUT_FACE, CAPSULE).astype(np.int64)
    rng = np.random.default_rng(8)
    return PieceSurface(
        vertices=mesh.vertices + 1e-3,
        rest_vertices=mesh.vertices,
        faces=mesh.faces,
        corner_uvs=mesh.corner_uvs,
        face_materials=materials,
        texture=mesh.texture,
        cut_texture=rng.integers(0, 256, size=(4, 6, 3), dtype=np.uint8) if images else None,
        source_vertices=np.arange(mesh.vertex_count),
        source_faces=np.arange(mesh.face_count),
    )


def parse_obj(path: Path) -> dict[str, list[tuple[np.ndarray, np.ndarray | None]]]:
    """Per ``usemtl`` group, each face's (3, 3) corner positions and (3, 2) corner UVs."""
    vertices, uvs, groups, current = [], [], {}, None
    for line in path.read_text().splitlines():
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if fields[0] == "v":
            vertices.append([float(x) for x in fields[1:]])
        elif fields[0] == "vt":
            uvs.append([float(x) for x in fields[1:]])
        elif fields[0] == "usemtl":
            current = groups.setdefault(fields[1], [])
        elif fields[0] == "f":
            corners = [[int(i) - 1 for i in corner.split("/")] for corner in fields[1:]]
            positions = np.array([vertices[c[0]] for c in corners])
            uv = np.array([uvs[c[1]] for c in corners]) if len(corners[0]) == 2 else None
            current.append((positions, uv))
    return groups


def test_piece_obj_groups_faces_by_material_with_exact_positions_and_uvs(tmp_path: Path) -> None:
    piece = cut_piece()

    written = write_piece_obj(piece, tmp_path / "piece_1.obj")
    groups = parse_obj(written[0])

    names = ["piece_1.obj", "piece_1.mtl", "piece_1.png", "piece_1_cut.png"]
    assert written == [tmp_path / name for name in names]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)
    assert list(groups) == ["capsule", "cut_face"]
    for name, code in (("capsule", CAPSULE), ("cut_face", CUT_FACE)):
        faces = np.flatnonzero(piece.face_materials == code)
        assert 0 < len(faces) == len(groups[name])
        for face, (positions, uv) in zip(faces, groups[name], strict=True):
            assert np.array_equal(positions, piece.vertices[piece.faces[face]])
            assert np.array_equal(uv, piece.corner_uvs[face])
    text = written[0].read_text()
    distinct = np.unique(piece.corner_uvs.reshape(-1, 2), axis=0)
    assert text.count("\nvt ") == len(distinct) and "\nvn " not in text


def test_piece_obj_loads_in_trimesh_as_two_textured_materials(tmp_path: Path) -> None:
    piece = cut_piece()

    scene = trimesh.load(write_piece_obj(piece, tmp_path / "piece.obj")[0], process=False)

    assert sorted(scene.geometry) == ["capsule", "cut_face"]
    for name, code, image in (
        ("capsule", CAPSULE, piece.texture),
        ("cut_face", CUT_FACE, piece.cut_texture),
    ):
        part = scene.geometry[name]
        faces = piece.faces[piece.face_materials == code]
        assert len(part.faces) == len(faces)
        assert np.array_equal(part.vertices[part.faces], piece.vertices[faces])
        assert np.array_equal(
            part.visual.uv[part.faces], piece.corner_uvs[piece.face_materials == code]
        )
        assert np.array_equal(np.asarray(part.visual.material.image), image)


def test_piece_obj_mtl_names_both_materials(tmp_path: Path) -> None:
    write_piece_obj(cut_piece(), tmp_path / "piece.obj")

    lines = (tmp_path / "piece.mtl").read_text().splitlines()

    capsule, cut = lines.index("newmtl capsule"), lines.index("newmtl cut_face")
    assert "map_Kd piece.png" in lines[capsule:cut]
    assert "map_Kd piece_cut.png" in lines[cut:]
    with Image.open(tmp_path / "piece_cut.png") as image:
        assert image.size == (6, 4)


def test_piece_obj_without_cut_faces_uvs_or_images(tmp_path: Path) -> None:
    piece = cut_piece(uvs=False, images=False, cut=False)

    written = write_piece_obj(piece, tmp_path / "whole.obj")
    groups = parse_obj(written[0])

    assert written == [tmp_path / "whole.obj", tmp_path / "whole.mtl"]
    assert list(groups) == ["capsule"] and len(groups["capsule"]) == len(piece.faces)
    assert all(uv is None for _, uv in groups["capsule"])
    mtl = written[1].read_text()
    assert "map_Kd" not in mtl and "newmtl cut_face" in mtl  # a plain colour, ready for cuts


def test_a_surface_mesh_without_materials_exports_as_capsule(tmp_path: Path) -> None:
    mesh = seamed_mesh()

    groups = parse_obj(write_piece_obj(mesh, tmp_path / "organ.obj")[0])

    assert list(groups) == ["capsule"] and len(groups["capsule"]) == mesh.face_count


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"face_materials": np.full(80, 2)}, r"face materials \[2\] are unknown"),
        ({"face_materials": np.zeros(79, dtype=np.int64)}, r"face_materials \(F,\), got .*\(79,\)"),
        ({"faces": np.array([[0, 1, 42]])}, r"face indices must lie in 0\.\.41"),
        ({"corner_uvs": np.full((80, 3, 2), np.inf)}, "non-finite vertex positions or UVs"),
        ({"cut_texture": np.zeros((2, 2, 3))}, r"cut texture is float64 \(2, 2, 3\), expected"),
    ],
)
def test_piece_obj_refuses_bad_input(tmp_path: Path, change: dict, message: str) -> None:
    piece = cut_piece()
    if "faces" in change:  # one face: the per-face arrays follow
        change |= {"corner_uvs": piece.corner_uvs[:1], "face_materials": piece.face_materials[:1]}

    with pytest.raises(MetacutError, match=message):
        write_piece_obj(dataclasses.replace(piece, **change), tmp_path / "bad.obj")
    assert list(tmp_path.iterdir()) == []
