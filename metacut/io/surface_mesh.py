"""The organ's display surface: a closed, outward-oriented triangle mesh with optional UVs/texture.

``load_surface_mesh`` reads OBJ, PLY, STL and OFF files (through trimesh), welds the vertices
that texture seams and triangle soups duplicate, checks and repairs the surface with
``metacut.io.validate`` and scales it to metres.
"""

from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacut.errors import MeshError
from metacut.io.validate import require_finite, validate_surface

if TYPE_CHECKING:
    import trimesh

SUPPORTED_FORMATS = {".obj": "obj", ".ply": "ply", ".stl": "stl", ".off": "off"}
"""File extension (lower case) -> trimesh file type."""

UNIT_SCALES = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Metres per file unit for each accepted ``units`` name."""

CAPSULE = 0
"""``SurfaceMesh.face_materials`` value of the organ's own skin (its texture)."""

CUT_FACE = 1
"""``SurfaceMesh.face_materials`` value of a face a cut made (the interior-tissue texture)."""

# OBJ: one part per material; materials are left to ``_texture_reference`` (trimesh would put a
# placeholder image where the .mtl is missing). Not ``maintain_order``: it merges seam UVs.
_READER_OPTIONS = {"obj": {"skip_materials": True, "group_material": False}}


@dataclass(frozen=True, eq=False)
class SurfaceMesh:
    """A welded, closed, outward-oriented triangle surface in metres.

    Topology and physics use the welded ``vertices``; display keeps the texture seams through
    per-corner UVs (``corner_uvs[f, k]`` is the UV of corner ``k`` of face ``f``).

    Attributes:
        vertices: (V, 3) float64, m. Welded by position: one vertex per point of the surface.
        faces: (F, 3) int64, indices into ``vertices``, counter-clockwise seen from outside.
        corner_uvs: (F, 3, 2) float64 UV per face corner (v up, OBJ convention), or None.
        texture: (H, W, 3) or (H, W, 4) uint8 colour image (row 0 is the top), or None.
        name: short name for messages and exports (the file stem, or "default").
        notes: what loading changed (welding, orientation fix, repairs), one sentence each.
        face_materials: (F,) int64 material of each face, ``CAPSULE`` (the organ's own skin,
            UVs into ``texture``) or ``CUT_FACE`` (a face a scalpel made, UVs into
            ``cut_texture``); None means every face is capsule.
        cut_texture: (H, W, 3) uint8 interior-tissue image the cut faces' UVs point into, or
            None while there is no cut face.
    """

    vertices: np.ndarray
    faces: np.ndarray
    corner_uvs: np.ndarray | None = None
    texture: np.ndarray | None = None
    name: str = "organ"
    notes: tuple[str, ...] = field(default_factory=tuple)
    face_materials: np.ndarray | None = None
    cut_texture: np.ndarray | None = None

    @property
    def vertex_count(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def face_count(self) -> int:
        return int(self.faces.shape[0])

    def volume(self) -> float:
        """Enclosed volume, m^3 (:func:`enclosed_volume`)."""
        return enclosed_volume(self.vertices, self.faces)

    def bbox_diagonal(self) -> float:
        """Length of the axis-aligned bounding box diagonal, m."""
        return float(np.linalg.norm(self.vertices.max(axis=0) - self.vertices.min(axis=0)))

    def materials(self) -> np.ndarray:
        """(F,) int64 material of each face (``CAPSULE`` everywhere for an uncut organ)."""
        if self.face_materials is None:
            return np.full(self.face_count, CAPSULE, dtype=np.int64)
        return self.face_materials

    def face_areas(self) -> np.ndarray:
        """(F,) float64, m^2."""
        v0, v1, v2 = (self.vertices[self.faces[:, k]] for k in range(3))
        return 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)


def enclosed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume (m^3) enclosed by a closed, outward triangle surface ((V, 3) m, (F, 3)), by the
    divergence theorem: V = (1/6) sum v0 . (v1 x v2)."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->", v0, np.cross(v1, v2)) / 6.0)


def triangle_quality(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) 4 sqrt(3) area / sum of squared edge lengths of each triangle: 1 equilateral, 0
    degenerate ((V, 3) m, (F, 3))."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    squares = ((b - a) ** 2 + (c - b) ** 2 + (a - c) ** 2).sum(axis=1)
    return 4.0 * np.sqrt(3.0) * area / squares


def load_surface_mesh(
    path: str | os.PathLike,
    *,
    scale: float | None = None,
    units: str | None = None,
    texture: str | os.PathLike | None = None,
    repair: bool = False,
) -> SurfaceMesh:
    """Read a triangle surface file into a welded, closed, outward ``SurfaceMesh`` in metres.

    Args:
        path: an .obj (with ``vt`` UVs and its .mtl ``map_Kd`` texture), .ply (per-vertex
            ``s t`` / ``u v`` UVs, ``comment TextureFile``), .stl (ASCII or binary) or .off file.
        scale: metres per file unit (positive, finite); or give ``units``; neither means 1.
        units: "m", "cm" or "mm".
        texture: an image file (PNG, JPG) used instead of the texture the file names.
        repair: remove degenerate faces and fill small holes instead of refusing them.

    Returns:
        The surface; ``notes`` say what loading changed (welding, winding, repairs, scaling).

    Raises:
        MeshError: a bad parameter, a missing or unreadable file, or a surface defect that
            ``repair`` cannot (or was not allowed to) fix; the message names file and defect.
    """
    path = Path(path)
    factor = _scale_factor(scale, units)
    vertices, faces, corner_uvs, notes = _read_triangles(path)
    texture_notes: list[str] = []
    image = _texture_image(path, texture, corner_uvs is not None, texture_notes)
    checked = validate_surface(vertices, faces, source=str(path), repair=repair)
    notes.extend([*checked.notes, *texture_notes])
    if corner_uvs is not None:
        corner_uvs = np.ascontiguousarray(corner_uvs.reshape(-1, 2)[checked.corner_sources])
    if factor != 1.0:
        notes.append(f"scaled coordinates by {factor:g} to metres")
    return SurfaceMesh(
        vertices=_scaled(checked.vertices, factor, path),
        faces=checked.faces,
        corner_uvs=corner_uvs,
        texture=image,
        name=path.stem,
        notes=tuple(notes),
    )


def _scale_factor(scale: float | None, units: str | None) -> float:
    """Metres per file unit from ``scale`` or ``units``; MeshError for bad or clashing values."""
    if units is not None and units not in UNIT_SCALES:
        raise MeshError(f"units must be one of {sorted(UNIT_SCALES)}, got {units!r}")
    if scale is None:
        return UNIT_SCALES[units] if units is not None else 1.0
    if isinstance(scale, bool) or not isinstance(scale, numbers.Real) or not 0 < scale < math.inf:
        raise MeshError(f"scale must be a positive finite number (metres per unit), got {scale!r}")
    if units is not None and not math.isclose(scale, UNIT_SCALES[units], rel_tol=1e-9):
        raise MeshError(
            f"scale={scale!r} and units={units!r} (scale {UNIT_SCALES[units]}) disagree; "
            "give only one of them"
        )
    return float(scale)


def _read_triangles(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, list[str]]:
    """(N, 3) vertices, (F, 3) faces, (F, 3, 2) corner UVs or None, and notes, as in the file."""
    file_type = SUPPORTED_FORMATS.get(path.suffix.lower())
    if file_type is None:
        raise MeshError(
            f"{path}: unknown surface format {path.suffix!r}; supported: "
            f"{', '.join(SUPPORTED_FORMATS)}"
        )
    if not path.is_file():
        raise MeshError(f"{path}: no such file; check the path")
    import trimesh  # here, not at module level: importing it takes 0.4 s a simulation never needs

    try:
        scene = trimesh.load_scene(
            path, file_type=file_type, process=False, **_READER_OPTIONS.get(file_type, {})
        )
        parts = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    except Exception as error:  # trimesh raises any kind of exception on malformed files
        raise MeshError(
            f"{path}: cannot be read as {file_type.upper()} ({type(error).__name__}: "
            f"{str(error)[:200]}); check that it is a valid {file_type.upper()} file"
        ) from error
    if not parts:
        raise MeshError(
            f"{path}: contains no triangles (an empty file, or only points or lines); give a "
            "file with a triangle surface"
        )
    offsets = np.cumsum([0] + [len(part.vertices) for part in parts[:-1]])
    vertices = np.concatenate([np.asarray(part.vertices, dtype=np.float64) for part in parts])
    faces = np.concatenate(
        [np.asarray(part.faces) + o for part, o in zip(parts, offsets, strict=True)]
    )
    corner_uvs, notes = _corner_uvs(parts)
    if corner_uvs is not None:
        require_finite(corner_uvs.reshape(-1, 2), what="texture coordinates", source=str(path))
    return vertices, faces, corner_uvs, notes


def _corner_uvs(parts: list[trimesh.Trimesh]) -> tuple[np.ndarray | None, list[str]]:
    """(F, 3, 2) float64 UV of every face corner of the concatenated parts, or None."""
    uvs = [_part_corner_uvs(part) for part in parts]
    present = sum(uv is not None for uv in uvs)
    if present == len(uvs):
        return np.concatenate(uvs), []
    if present == 0:
        return None, []
    return None, [f"dropped the texture coordinates: only {present} of {len(uvs)} parts have them"]


def _part_corner_uvs(part: trimesh.Trimesh) -> np.ndarray | None:
    uv = getattr(part.visual, "uv", None)
    if uv is None:
        return None
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[0] != len(part.vertices) or uv.shape[1] < 2:
        return None
    return uv[:, :2][np.asarray(part.faces)]


def _texture_image(
    path: Path, texture: str | os.PathLike | None, has_uvs: bool, notes: list[str]
) -> np.ndarray | None:
    """The (H, W, C) uint8 texture: ``texture`` if given, else the one the file names."""
    if texture is not None:
        if not has_uvs:
            raise MeshError(
                f"{path}: has no texture coordinates, so texture={str(texture)!r} cannot be "
                "mapped onto it; give a mesh with UVs or leave texture out"
            )
        notes.append(f"texture from {texture}")
        return _read_image(Path(texture))
    image_path = _texture_reference(path, notes)
    if image_path is None:
        return None
    if not has_uvs:
        notes.append(f"ignored the texture {image_path.name}: the mesh has no texture coordinates")
        return None
    notes.append(f"texture from {image_path.name}")
    return _read_image(image_path)


def _texture_reference(path: Path, notes: list[str]) -> Path | None:
    """The image an OBJ's .mtl (``map_Kd``) or a PLY header (``TextureFile``) names, if any."""
    namer, names = _texture_names(path, notes)
    if not names:
        return None
    if len(set(names)) > 1:
        notes.append(f"{namer.name} names {len(set(names))} textures; kept only {names[0]}")
    image_path = namer.parent / names[0]
    if not image_path.is_file():
        notes.append(f"texture {names[0]} named by {namer.name} not found; loaded without it")
        return None
    return image_path


def _texture_names(path: Path, notes: list[str]) -> tuple[Path, list[str]]:
    """The file that names textures (the PLY itself, or the OBJ's .mtl) and the names in it."""
    suffix = path.suffix.lower()
    if suffix == ".ply":
        with path.open("rb") as file:
            header = file.read(65536).decode("latin-1").split("end_header")[0]
        return path, _directive_values(header, "comment TextureFile")
    if suffix != ".obj":
        return path, []
    libraries = _directive_values(path.read_text(errors="replace"), "mtllib")
    if not libraries:
        return path, []
    library = path.parent / libraries[0]
    if not library.is_file():
        notes.append(f"material library {libraries[0]} not found; loaded without texture")
        return library, []
    return library, _directive_values(library.read_text(errors="replace"), "map_Kd")


def _directive_values(text: str, keyword: str) -> list[str]:
    """File names after ``keyword`` at the start of lines; the last word when options precede."""
    values = []
    for line in text.splitlines():
        if line.startswith(keyword + " "):
            value = line[len(keyword) :].strip()
            values.append(value.split()[-1] if value.startswith("-") else value)
    return [value for value in values if value]


def _read_image(path: Path) -> np.ndarray:
    """(H, W, 3) or (H, W, 4) uint8 image, row 0 at the top; MeshError if unreadable."""
    from PIL import Image

    try:
        with Image.open(path) as image:
            image.load()
            alpha = "A" in image.getbands() or "transparency" in image.info
            if image.mode not in ("RGB", "RGBA"):
                image = image.convert("RGBA" if alpha else "RGB")
            return np.ascontiguousarray(np.asarray(image, dtype=np.uint8))
    except (OSError, ValueError, Image.DecompressionBombError) as error:
        raise MeshError(
            f"{path}: cannot be read as a texture image ({type(error).__name__}: {error}); "
            "give a PNG or JPG file"
        ) from error


def _scaled(vertices: np.ndarray, factor: float, path: Path) -> np.ndarray:
    """(V, 3) float64 ``vertices * factor``; MeshError if that leaves the floating-point range."""
    scaled = np.ascontiguousarray(vertices * factor)
    extent = np.linalg.norm(scaled.max(axis=0) - scaled.min(axis=0))
    if not (np.isfinite(scaled).all() and extent > 0.0):
        raise MeshError(
            f"{path}: scale {factor:g} takes the coordinates out of floating-point range; "
            "give a scale in metres per file unit"
        )
    return scaled
