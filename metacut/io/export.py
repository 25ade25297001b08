"""Exports for other tools: SOFA collision spheres (``.sph``) and textured Wavefront OBJs (an
organ's surface, or a piece's with its capsule and cut faces as two materials).

Numbers are written with Python's shortest round-trip ``repr``, so reading a file back gives
the same float64 values bit for bit. Every file is written atomically (temp file + rename).
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np
from PIL import Image

from metacut.errors import MetacutError
from metacut.io.organ_file import open_atomic
from metacut.io.surface_mesh import CAPSULE, CUT_FACE, SurfaceMesh

SPH_HEADER = "sph 1.0"
SPH_SPHERE = "sphe"
SPH_COUNT = "nums"

MATERIAL_NAMES = {CAPSULE: "capsule", CUT_FACE: "cut_face"}
"""OBJ / MTL material name of each face material (``metacut.io.surface_mesh``)."""

CUT_FACE_COLOR = "0.72 0.30 0.28"
"""MTL ``Kd`` of the cut faces where there is no cut-face image: raw liver tissue."""


class MaterialSurface(Protocol):
    """A surface with capsule and cut faces, as :func:`write_piece_obj` reads it: a
    ``metacut.sim.cutting.pieces.PieceSurface`` or a :class:`SurfaceMesh`.

    Attributes:
        vertices: (V, 3) float64, m.
        faces: (F, 3) integer indices into ``vertices``, counter-clockwise seen from outside.
        corner_uvs: (F, 3, 2) float64 UV per face corner, or None.
        face_materials: (F,) ``CAPSULE`` or ``CUT_FACE`` per face, or None (all capsule).
        texture: (H, W, 3 or 4) uint8 image of the capsule faces, or None.
        cut_texture: (H, W, 3 or 4) uint8 image of the cut faces, or None.
    """

    @property
    def vertices(self) -> np.ndarray: ...
    @property
    def faces(self) -> np.ndarray: ...
    @property
    def corner_uvs(self) -> np.ndarray | None: ...
    @property
    def face_materials(self) -> np.ndarray | None: ...
    @property
    def texture(self) -> np.ndarray | None: ...
    @property
    def cut_texture(self) -> np.ndarray | None: ...


def write_sph(
    path: str | os.PathLike[str], sphere_centers: np.ndarray, sphere_radii: np.ndarray
) -> None:
    """Write spheres in SOFA's sphere format, read by SOFA's ``SphereLoader``.

    Layout: ``sph 1.0``, a ``#`` comment, ``nums S``, then one ``sphe i x y z r`` line per
    sphere with ``i`` counting from 1 (SOFA reads and ignores the index).

    Args:
        path: destination ``.sph`` file.
        sphere_centers: (S, 3) float64, m.
        sphere_radii: (S,) float64, m, each > 0.

    Raises:
        MetacutError: the arrays have the wrong shape or non-finite or non-positive values, or
            the file cannot be written.
    """
    path = Path(path)
    centers = np.asarray(sphere_centers, dtype=np.float64)
    radii = np.asarray(sphere_radii, dtype=np.float64)
    _check_spheres(f"sphere export {path}", centers, radii)
    rows = np.column_stack([centers, radii]).tolist()
    lines = [
        SPH_HEADER,
        "# metacut collision spheres: sphe index x y z radius, metres",
        f"{SPH_COUNT} {len(rows)}",
        *(f"{SPH_SPHERE} {i} {x!r} {y!r} {z!r} {r!r}" for i, (x, y, z, r) in enumerate(rows, 1)),
    ]
    _write_atomic(path, _text_bytes(lines))


def read_sph(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read a SOFA ``.sph`` sphere file.

    Spheres are counted from the ``sphe`` lines; an uncommented ``nums`` must agree with that
    count (SOFA's ``liver.sph`` says ``#nums 27``, a comment, above 34 spheres). Text from a
    ``#`` to the end of a line is a comment.

    Returns:
        ``(sphere_centers, sphere_radii)``: (S, 3) and (S,) float64, in the file's units.

    Raises:
        MetacutError: the file is missing, does not start with ``sph 1.0``, has an unknown
            keyword, a malformed or non-finite number, a radius <= 0, or a wrong ``nums``.
    """
    path = Path(path)
    lines = _read_lines(path)
    if not lines or lines[0].strip() != SPH_HEADER:
        raise MetacutError(
            f"sphere file {path}: first line is not {SPH_HEADER!r}; this is not a SOFA .sph file"
        )
    rows, declared = [], None
    for number, line in enumerate(lines[1:], start=2):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if fields[0] == SPH_SPHERE:
            rows.append(_sphere_row(path, number, fields))
        elif fields[0] == SPH_COUNT and len(fields) == 2 and fields[1].isdecimal():
            declared = int(fields[1])
        else:
            raise _line_error(path, number, f"{line.strip()!r} is not 'sphe i x y z r' or 'nums N'")
    if declared is not None and declared != len(rows):
        raise MetacutError(
            f"sphere file {path}: says '{SPH_COUNT} {declared}' but holds {len(rows)} "
            f"'{SPH_SPHERE}' lines; the file may be truncated, export it again"
        )
    spheres = np.array(rows, dtype=np.float64).reshape(-1, 4)
    _check_spheres(f"sphere file {path}", spheres[:, :3], spheres[:, 3])
    return np.ascontiguousarray(spheres[:, :3]), np.ascontiguousarray(spheres[:, 3])


def write_surface_obj(path: str | os.PathLike[str], mesh: SurfaceMesh) -> list[Path]:
    """Write ``mesh`` as ``NAME.obj`` + ``NAME.mtl`` (+ ``NAME.png`` when it has a texture).

    The OBJ has one ``v`` per welded vertex (m), one ``vt`` per distinct corner UV (exact
    duplicates merged), and ``f v/vt`` per face (``f v`` without UVs); the material's
    ``map_Kd`` names the PNG. The PNG is the texture as stored (row 0 at the top).

    Args:
        path: the ``.obj`` file; the ``.mtl`` and ``.png`` go beside it with the same stem.
        mesh: the surface to export.

    Returns:
        The files written: ``[obj, mtl]`` or ``[obj, mtl, png]``.

    Raises:
        MetacutError: the path is not a ``.obj`` name without spaces, the mesh has non-finite
            positions or UVs or an unsupported texture, or a file cannot be written.
    """
    obj_path = Path(path)
    _check_obj_path(obj_path)
    _check_mesh(obj_path, mesh)
    mtl_path, png_path = obj_path.with_suffix(".mtl"), obj_path.with_suffix(".png")
    written = [obj_path, mtl_path]
    if mesh.texture is not None:
        _write_atomic(png_path, _png_bytes(mesh.texture))
        written.append(png_path)
    _write_atomic(mtl_path, _text_bytes(_mtl_lines(obj_path.stem, textured=len(written) == 3)))
    _write_atomic(obj_path, _text_bytes(_obj_lines(obj_path.stem, mesh)))
    return written


def write_piece_obj(surface: MaterialSurface, path: str | os.PathLike[str]) -> list[Path]:
    """Write a piece's surface as ``NAME.obj`` + ``NAME.mtl`` + its images.

    The OBJ has one ``v`` per vertex (m), one ``vt`` per distinct corner UV (exact duplicates
    merged) and its faces grouped by material: ``usemtl capsule`` before the organ's skin,
    ``usemtl cut_face`` before the faces a cut made (``f v/vt``, or ``f v`` without UVs; a
    group without faces is left out). No normals: viewers compute them from the faces. The
    MTL defines both materials; ``capsule``'s ``map_Kd`` is ``NAME.png`` (the texture) and
    ``cut_face``'s ``NAME_cut.png`` (the cut texture) where the surface has them, else they
    are plain colours. PNGs hold the images as stored (row 0 at the top).

    Args:
        surface: a ``PieceSurface`` (``Simulation.pieces()[k].surface``) or a ``SurfaceMesh``.
        path: the ``.obj`` file; the ``.mtl`` and PNGs go beside it with the same stem.

    Returns:
        The files written: ``[obj, mtl]``, then ``NAME.png`` and ``NAME_cut.png`` where written.

    Raises:
        MetacutError: the path is not a ``.obj`` name without spaces; the arrays have wrong
            shapes, non-finite positions or UVs, face indices out of range or unknown face
            materials; an image is not (H, W, 3|4) uint8; or a file cannot be written.
    """
    obj_path = Path(path)
    _check_obj_path(obj_path)
    materials = _check_piece(obj_path, surface)
    mtl_path = obj_path.with_suffix(".mtl")
    images = {
        MATERIAL_NAMES[CAPSULE]: (surface.texture, obj_path.with_suffix(".png")),
        MATERIAL_NAMES[CUT_FACE]: (
            surface.cut_texture,
            obj_path.with_name(obj_path.stem + "_cut.png"),
        ),
    }
    written, maps = [obj_path, mtl_path], {}
    for name, (image, png_path) in images.items():
        if image is not None:
            _write_atomic(png_path, _png_bytes(image))
            written.append(png_path)
            maps[name] = png_path.name
    _write_atomic(mtl_path, _text_bytes(_piece_mtl_lines(obj_path.stem, maps)))
    _write_atomic(obj_path, _text_bytes(_piece_obj_lines(obj_path.stem, surface, materials)))
    return written


def _check_spheres(where: str, centers: np.ndarray, radii: np.ndarray) -> None:
    """Refuse centres that are not (S, 3), radii that are not (S,), non-finite or r <= 0."""
    if centers.ndim != 2 or centers.shape[1] != 3 or radii.shape != (centers.shape[0],):
        raise MetacutError(
            f"{where}: sphere_centers must be (S, 3) and sphere_radii (S,), got "
            f"{centers.shape} and {radii.shape}"
        )
    if not (np.isfinite(centers).all() and np.isfinite(radii).all() and (radii > 0).all()):
        raise MetacutError(f"{where}: every centre must be finite and every radius finite and > 0")


def _read_lines(path: Path) -> list[str]:
    try:
        return path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise MetacutError(f"sphere file {path}: cannot be read ({exc}); check the path") from exc


def _sphere_row(path: Path, number: int, fields: Sequence[str]) -> list[float]:
    """``[x, y, z, r]`` from the fields of a ``sphe i x y z r`` line."""
    try:
        if len(fields) != 6:
            raise ValueError(f"{len(fields) - 1} fields after '{SPH_SPHERE}', expected 5")
        int(fields[1])
        return [float(value) for value in fields[2:]]
    except ValueError as exc:
        raise _line_error(path, number, f"{' '.join(fields)!r}: {exc}") from exc


def _line_error(path: Path, number: int, defect: str) -> MetacutError:
    return MetacutError(f"sphere file {path}, line {number}: {defect}; fix or export it again")


def _check_obj_path(path: Path) -> None:
    if path.suffix.lower() != ".obj" or any(c.isspace() for c in path.name):
        raise MetacutError(
            f"OBJ export {path}: the name must end in .obj and contain no spaces (mtllib and "
            "map_Kd cannot name such files portably); choose another name"
        )


def _check_mesh(path: Path, mesh: SurfaceMesh) -> None:
    """Refuse what OBJ/PNG cannot hold: non-finite numbers, a texture not (H, W, 3|4) uint8."""
    uvs = mesh.corner_uvs
    if not np.isfinite(mesh.vertices).all() or (uvs is not None and not np.isfinite(uvs).all()):
        raise MetacutError(
            f"OBJ export {path}: mesh {mesh.name!r} has non-finite vertex positions or UVs; "
            "repair the mesh before exporting"
        )
    _check_image(path, f"texture of mesh {mesh.name!r}", mesh.texture)


def _check_piece(path: Path, surface: MaterialSurface) -> np.ndarray:
    """The (F,) face materials of ``surface``, or MetacutError for what OBJ/PNG cannot hold."""
    vertices, faces, uvs = surface.vertices, surface.faces, surface.corner_uvs
    count = len(faces)
    materials = (
        np.full(count, CAPSULE, dtype=np.int64)
        if surface.face_materials is None
        else np.asarray(surface.face_materials)
    )
    if (
        vertices.ndim != 2
        or vertices.shape[1] != 3
        or faces.shape != (count, 3)
        or (uvs is not None and uvs.shape != (count, 3, 2))
        or materials.shape != (count,)
    ):
        raise MetacutError(
            f"OBJ export {path}: vertices must be (V, 3), faces (F, 3), corner_uvs (F, 3, 2) "
            f"and face_materials (F,), got {vertices.shape}, {faces.shape}, "
            f"{None if uvs is None else uvs.shape} and {materials.shape}"
        )
    if not np.isfinite(vertices).all() or (uvs is not None and not np.isfinite(uvs).all()):
        raise MetacutError(
            f"OBJ export {path}: the surface has non-finite vertex positions or UVs; "
            "export it from a frame that stepped without error"
        )
    if count and not (faces.min() >= 0 and faces.max() < vertices.shape[0]):
        raise MetacutError(
            f"OBJ export {path}: face indices must lie in 0..{vertices.shape[0] - 1} (the "
            f"vertices), got {faces.min()}..{faces.max()}"
        )
    unknown = np.setdiff1d(materials, list(MATERIAL_NAMES))
    if unknown.size:
        raise MetacutError(
            f"OBJ export {path}: face materials {unknown.tolist()} are unknown; each face must "
            f"be CAPSULE ({CAPSULE}) or CUT_FACE ({CUT_FACE})"
        )
    _check_image(path, "texture", surface.texture)
    _check_image(path, "cut texture", surface.cut_texture)
    return materials


def _check_image(path: Path, what: str, image: np.ndarray | None) -> None:
    if image is not None and (
        image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] not in (3, 4)
    ):
        raise MetacutError(
            f"OBJ export {path}: {what} is {image.dtype} {image.shape}, expected (H, W, 3) or "
            "(H, W, 4) uint8"
        )


def _obj_lines(stem: str, mesh: SurfaceMesh) -> list[str]:
    """The OBJ text, one line per list item."""
    uv_lines, face_lines = _uv_face_lines(mesh.faces, mesh.corner_uvs)
    return [
        f"# metacut surface {mesh.name!r}: {mesh.vertex_count} vertices, {mesh.face_count} "
        "faces, metres",
        f"mtllib {stem}.mtl",
        *_vertex_lines(mesh.vertices),
        *uv_lines,
        f"usemtl {stem}",
        *face_lines,
    ]


def _piece_obj_lines(stem: str, surface: MaterialSurface, materials: np.ndarray) -> list[str]:
    """The OBJ text of a piece: its faces grouped by material (file order within a group)."""
    uv_lines, face_lines = _uv_face_lines(surface.faces, surface.corner_uvs)
    cut = int(np.count_nonzero(materials == CUT_FACE))
    lines = [
        f"# metacut piece: {surface.vertices.shape[0]} vertices, {len(face_lines)} faces "
        f"({cut} cut), metres",
        f"mtllib {stem}.mtl",
        *_vertex_lines(surface.vertices),
        *uv_lines,
    ]
    for code, name in MATERIAL_NAMES.items():
        group = np.flatnonzero(materials == code)
        if group.size:
            lines += [f"usemtl {name}", *(face_lines[f] for f in group.tolist())]
    return lines


def _vertex_lines(vertices: np.ndarray) -> list[str]:
    return [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]


def _uv_face_lines(faces: np.ndarray, corner_uvs: np.ndarray | None) -> tuple[list[str], list[str]]:
    """One ``vt`` line per distinct corner UV and one ``f`` line per face (1-based)."""
    corners = (faces + 1).tolist()
    if corner_uvs is None:
        return [], [f"f {a} {b} {c}" for a, b, c in corners]
    uvs, uv_index = np.unique(corner_uvs.reshape(-1, 2), axis=0, return_inverse=True)
    face_uvs = (uv_index.reshape(-1, 3) + 1).tolist()
    face_lines = [
        f"f {a}/{ta} {b}/{tb} {c}/{tc}"
        for (a, b, c), (ta, tb, tc) in zip(corners, face_uvs, strict=True)
    ]
    return [f"vt {u!r} {v!r}" for u, v in uvs.tolist()], face_lines


def _mtl_lines(stem: str, *, textured: bool) -> list[str]:
    """A plain diffuse material; with ``textured``, its ``map_Kd`` is ``STEM.png``."""
    lines = [f"# metacut material for {stem}.obj", f"newmtl {stem}"]
    lines += ["Ka 1 1 1", "Kd 1 1 1", "Ks 0 0 0", "illum 1"]
    return [*lines, f"map_Kd {stem}.png"] if textured else lines


def _piece_mtl_lines(stem: str, maps: dict[str, str]) -> list[str]:
    """The ``capsule`` and ``cut_face`` materials; ``maps`` names the image of each that has
    one (the others are plain colours)."""
    lines = [f"# metacut materials for {stem}.obj"]
    for name in MATERIAL_NAMES.values():
        colour = (
            CUT_FACE_COLOR if name == MATERIAL_NAMES[CUT_FACE] and name not in maps else "1 1 1"
        )
        lines += [f"newmtl {name}", "Ka 1 1 1", f"Kd {colour}", "Ks 0 0 0", "illum 1"]
        if name in maps:
            lines.append(f"map_Kd {maps[name]}")
    return lines


def _png_bytes(texture: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(texture)).save(buffer, format="PNG")
    return buffer.getvalue()


def _text_bytes(lines: Sequence[str]) -> bytes:
    return ("\n".join(lines) + "\n").encode("utf-8")


def _write_atomic(path: Path, data: bytes) -> None:
    try:
        with open_atomic(path) as stream:
            stream.write(data)
    except OSError as exc:
        raise MetacutError(
            f"export {path}: cannot be written ({exc}); free disk space or choose another folder"
        ) from exc
