"""The organ model: the rest state that does not change while stepping.

Surface (display mesh, UVs, texture), metaballs (centres, radii, masses, shells), the link graph
(pairs, rest lengths, CSR adjacency, rest Laplacian coordinates) and the skin binding. Built by
:func:`metacut.model.builder.build_organ`, saved and loaded through the organ file
(``docs/organ_file.md``). Time-varying state (positions, velocities, radii) lives elsewhere.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from metacut.errors import OrganFileError
from metacut.geometry.sphere_graph import component_count
from metacut.io.surface_mesh import SurfaceMesh
from metacut.version import __version__

#: Ways of taking four diagonals of eight (``link_diagonals`` values are below it).
DIAGONAL_CHOICES = 70

ORGAN_ARRAYS = (
    "sphere_centers",
    "sphere_radii",
    "sphere_masses",
    "sphere_shells",
    "link_pairs",
    "link_rest_lengths",
    "sphere_neighbor_offsets",
    "sphere_neighbor_indices",
    "sphere_laplacian_rest",
    "skin_sphere_indices",
    "skin_weights",
)

REPORT_KEYS = (
    "spheres",
    "links",
    "coverage",
    "outside_fraction",
    "protrusion_max_m",
    "surface_gap_mean_rel",
    "surface_gap_max_rel",
    "radius_min_m",
    "radius_max_m",
    "links_per_sphere_max",
    "components",
    "mesh_volume_m3",
    "mass_kg",
    "bbox_diagonal_m",
    "build_seconds",
    "seed",
)


@dataclass(frozen=True, eq=False)
class Organ:
    """Rest model of one organ.

    Attributes:
        surface: the display surface (welded vertices, faces, per-corner UVs, texture), m.
        sphere_centers: (S, 3) float64, m.
        sphere_radii: (S,) float64, m.
        sphere_masses: (S,) float64, kg; sums to density × surface volume.
        sphere_shells: (S,) int64, index of the surface shell each sphere fills.
        link_pairs: (L, 2) int64, i < j; the stretch links.
        link_rest_lengths: (L,) float64, m.
        sphere_neighbor_offsets: (S+1,) int64 CSR offsets of the link graph.
        sphere_neighbor_indices: (2L,) int64 CSR neighbours.
        sphere_laplacian_rest: (S, 3) float64, m; ``c_i - mean of neighbours`` at rest.
        skin_sphere_indices: (V, K) int64, spheres each surface vertex follows.
        skin_weights: (V, K) float64, rows sum to 1.
        density: kg/m^3.
        seed: the build seed.
        build: build parameters (JSON-native values).
        quality: measured figures (coverage, outside_fraction, protrusion_max_m, surface gaps).
        build_seconds: wall time of the build, or None for a loaded organ (not stored in the file,
            so that one seed gives one file byte for byte).
        cut_triangles: (T, 3, 3) float64, m: every surface a scalpel has swept through this
            organ, in rest coordinates (empty for an uncut organ). No link crosses them, and
            later cuts and skin bindings respect them.
        link_diagonals: (L,) int64 per link, which four diagonals join the pair's points
            (a row of ``metacut.geometry.pair_diagonals.DIAGONAL_SUBSETS``; -1: chosen by the
            twist-free rule when the body is built), or None: every pair by the body's own
            rule (``metacut.model.body``). A cut keeps the choice of every pair it leaves
            and gives its new pairs -1.
    """

    surface: SurfaceMesh
    sphere_centers: np.ndarray
    sphere_radii: np.ndarray
    sphere_masses: np.ndarray
    sphere_shells: np.ndarray
    link_pairs: np.ndarray
    link_rest_lengths: np.ndarray
    sphere_neighbor_offsets: np.ndarray
    sphere_neighbor_indices: np.ndarray
    sphere_laplacian_rest: np.ndarray
    skin_sphere_indices: np.ndarray
    skin_weights: np.ndarray
    density: float
    seed: int
    build: dict[str, Any] = field(default_factory=dict)
    quality: dict[str, float] = field(default_factory=dict)
    build_seconds: float | None = None
    cut_triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    link_diagonals: np.ndarray | None = None

    def __post_init__(self) -> None:
        problems = _shape_problems(self)
        if problems:
            raise ValueError("inconsistent organ arrays: " + "; ".join(problems))

    @property
    def sphere_count(self) -> int:
        return int(self.sphere_radii.shape[0])

    @property
    def link_count(self) -> int:
        return int(self.link_pairs.shape[0])

    def report(self) -> dict[str, Any]:
        """The quality figures of ``metacut build --report`` as a dict (keys in REPORT_KEYS)."""
        degree = np.diff(self.sphere_neighbor_offsets)
        figures: dict[str, Any] = {
            "spheres": self.sphere_count,
            "links": self.link_count,
            "radius_min_m": float(self.sphere_radii.min()),
            "radius_max_m": float(self.sphere_radii.max()),
            "links_per_sphere_max": int(degree.max(initial=0)),
            "components": component_count(self.link_pairs, self.sphere_count),
            "mesh_volume_m3": self.surface.volume(),
            "mass_kg": float(self.sphere_masses.sum()),
            "bbox_diagonal_m": self.surface.bbox_diagonal(),
            "build_seconds": self.build_seconds,
            "seed": self.seed,
        }
        figures.update(self.quality)
        return {key: figures.get(key) for key in REPORT_KEYS}

    def save(self, path: str | os.PathLike) -> None:
        """Write the organ file atomically (a failed save leaves an existing file intact)."""
        from metacut.io.organ_file import write_organ_file

        write_organ_file(path, _header(self), _arrays(self))

    def export_sph(self, path: str | os.PathLike) -> None:
        """Write the spheres as a SOFA ``.sph`` file."""
        from metacut.io.export import write_sph

        write_sph(path, self.sphere_centers, self.sphere_radii)

    def export_obj(self, path: str | os.PathLike) -> list[Path]:
        """Write the surface as OBJ (+ MTL and PNG texture when present); returns the files."""
        from metacut.io.export import write_surface_obj

        return write_surface_obj(path, self.surface)


def load_organ(path: str | os.PathLike) -> Organ:
    """Read an organ file written by :meth:`Organ.save`.

    Raises:
        OrganFileError: missing, truncated or corrupt file, wrong format or version, or arrays that
            do not fit together.
    """
    from metacut.io.organ_file import read_organ_file

    header, arrays = read_organ_file(path)
    missing = [
        name for name in ("surface_vertices", "surface_faces", *ORGAN_ARRAYS) if name not in arrays
    ]
    if missing:
        raise OrganFileError(
            f"{path}: organ file lacks arrays {missing}; rebuild it with `metacut build`."
        )
    surface = SurfaceMesh(
        vertices=arrays["surface_vertices"],
        faces=arrays["surface_faces"],
        corner_uvs=arrays.get("surface_corner_uvs"),
        texture=arrays.get("surface_texture"),
        name=str(header.get("name", Path(path).stem)),
        face_materials=arrays.get("surface_face_materials"),
        cut_texture=arrays.get("surface_cut_texture"),
    )
    try:
        return Organ(
            surface=surface,
            **{name: arrays[name] for name in ORGAN_ARRAYS},
            density=float(header["density_kg_m3"]),
            seed=int(header["seed"]),
            build=dict(header.get("build", {})),
            quality=dict(header.get("quality", {})),
            cut_triangles=arrays.get("cut_triangles", np.zeros((0, 3, 3))),
            link_diagonals=arrays.get("link_diagonals"),
        )
    except (KeyError, TypeError, ValueError) as error:
        raise OrganFileError(
            f"{path}: organ file content is inconsistent ({error}); rebuild it with `metacut build`."
        ) from None


def _header(organ: Organ) -> dict[str, Any]:
    return {
        "name": organ.surface.name,
        "units": "m",
        "seed": organ.seed,
        "density_kg_m3": organ.density,
        "metacut_version": __version__,
        "build": organ.build,
        "quality": organ.quality,
    }


def _arrays(organ: Organ) -> dict[str, np.ndarray]:
    arrays = {
        "surface_vertices": organ.surface.vertices,
        "surface_faces": organ.surface.faces,
    }
    if organ.surface.corner_uvs is not None:
        arrays["surface_corner_uvs"] = organ.surface.corner_uvs
    if organ.surface.texture is not None:
        arrays["surface_texture"] = organ.surface.texture
    if organ.surface.face_materials is not None:
        arrays["surface_face_materials"] = organ.surface.face_materials
    if organ.surface.cut_texture is not None:
        arrays["surface_cut_texture"] = organ.surface.cut_texture
    arrays.update({name: getattr(organ, name) for name in ORGAN_ARRAYS})
    if len(organ.cut_triangles):
        arrays["cut_triangles"] = organ.cut_triangles
    if organ.link_diagonals is not None:
        arrays["link_diagonals"] = organ.link_diagonals
    return arrays


def _shape_problems(organ: Organ) -> list[str]:
    """Human-readable list of shape/dtype mismatches between the organ's arrays."""
    s = organ.sphere_radii.shape[0]
    l_count = organ.link_pairs.shape[0] if organ.link_pairs.ndim == 2 else -1
    v = organ.surface.vertices.shape[0]
    expected = {
        "sphere_centers": (s, 3),
        "sphere_radii": (s,),
        "sphere_masses": (s,),
        "sphere_shells": (s,),
        "link_pairs": (l_count, 2),
        "link_rest_lengths": (l_count,),
        "sphere_neighbor_offsets": (s + 1,),
        "sphere_neighbor_indices": (2 * l_count,),
        "sphere_laplacian_rest": (s, 3),
        "cut_triangles": (organ.cut_triangles.shape[0], 3, 3),
    }
    problems = [
        f"{name} has shape {getattr(organ, name).shape}, expected {shape}"
        for name, shape in expected.items()
        if getattr(organ, name).shape != shape
    ]
    indices, weights = organ.skin_sphere_indices, organ.skin_weights
    if indices.ndim != 2 or indices.shape[0] != v or weights.shape != indices.shape:
        problems.append(f"skin arrays {indices.shape}/{weights.shape} do not match {v} vertices")
    elif indices.size and (indices.min() < 0 or indices.max() >= s):
        problems.append("skin_sphere_indices out of range")
    materials = organ.surface.face_materials
    faces = organ.surface.faces.shape[0]
    if materials is not None and (materials.shape != (faces,) or materials.dtype != np.int64):
        problems.append(
            f"surface_face_materials is {materials.dtype} {materials.shape}, "
            f"expected int64 ({faces},)"
        )
    if organ.link_pairs.size and (organ.link_pairs.min() < 0 or organ.link_pairs.max() >= s):
        problems.append("link_pairs out of range")
    diagonals = organ.link_diagonals
    if diagonals is not None:
        if diagonals.shape != (l_count,) or diagonals.dtype != np.int64:
            problems.append(
                f"link_diagonals is {diagonals.dtype} {diagonals.shape}, expected int64 ({l_count},)"
            )
        elif diagonals.size and (diagonals.min() < -1 or diagonals.max() >= DIAGONAL_CHOICES):
            problems.append(f"link_diagonals out of range (-1 to {DIAGONAL_CHOICES - 1})")
    return problems
