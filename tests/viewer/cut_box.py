"""Boxes for the viewer's cut tests: a small box organ that cuts in a few frames, and a
stand-in simulation whose surface a "cut" changes (a textured box, then a finer box whose front
faces (+z) are cut faces with their own texture: what a stroke's finish hands a viewer).

Imported by the viewer tests, in process and in their subprocesses.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import trimesh

from metacut.io.surface_mesh import CAPSULE, CUT_FACE, SurfaceMesh

CAPSULE_RGB = (200, 40, 40)
CUT_RGB = (40, 200, 60)

BOX_EXTENTS = (0.04, 0.02, 0.02)
"""m: the boxes' size (x, y, z), centred on the origin."""


def box_organ() -> Any:
    """A 12-sphere organ of the subdivided box (as ``warm_up_cutting`` builds it)."""
    from metacut.model.builder import build_organ

    mesh = trimesh.creation.box(extents=BOX_EXTENTS).subdivide()
    surface = SurfaceMesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        name="box",
    )
    return build_organ(surface, spheres=12, seed=1, quiet=True)


def solid_image(rgb: tuple[int, int, int], size: tuple[int, int]) -> np.ndarray:
    """(height, width, 3) uint8 of one colour."""
    return np.broadcast_to(np.array(rgb, dtype=np.uint8), (*size, 3)).copy()


class CutBoxSim:
    """The arrays a viewer reads of a simulation, for a 4 x 2 x 2 cm box at rest.

    ``cut()`` swaps the surface for a subdivided box (more vertices and faces) whose +z faces
    are ``CUT_FACE``; capsule UVs run over the capsule image, cut UVs over the cut image.
    """

    def __init__(self) -> None:
        self.frame = 0
        self.time = 0.0
        self.tools: list = []
        self.control = SimpleNamespace(table_height=None)
        self._textures = (solid_image(CAPSULE_RGB, (8, 16)), solid_image(CUT_RGB, (4, 4)))
        self._set_box(trimesh.creation.box(extents=BOX_EXTENTS), cut=False)

    def _set_box(self, mesh: trimesh.Trimesh, *, cut: bool) -> None:
        self._vertices = np.asarray(mesh.vertices, dtype=np.float64)
        self._faces = np.asarray(mesh.faces, dtype=np.int64)
        front = np.asarray(mesh.face_normals)[:, 2] > 0.5
        self._materials = np.where(cut & front, CUT_FACE, CAPSULE).astype(np.int64)
        corners = self._vertices[self._faces][..., :2]  # (F, 3, 2) x, y
        low, high = corners.reshape(-1, 2).min(axis=0), corners.reshape(-1, 2).max(axis=0)
        self._uvs = (corners - low) / (high - low)

    def cut(self) -> None:
        self._set_box(trimesh.creation.box(extents=BOX_EXTENTS).subdivide(), cut=True)

    def step(self) -> None:
        self.frame += 1
        self.time += 0.01

    def surface_vertices(self) -> np.ndarray:
        return self._vertices.copy()

    def surface_faces(self) -> np.ndarray:
        return self._faces

    def surface_face_materials(self) -> np.ndarray:
        return self._materials

    def surface_corner_uvs(self) -> np.ndarray:
        return self._uvs

    def surface_textures(self) -> tuple[np.ndarray, np.ndarray]:
        return self._textures

    def sphere_centers(self) -> np.ndarray:
        return np.zeros((1, 3))

    def sphere_radii(self) -> np.ndarray:
        return np.full(1, 0.01)

    def point_positions(self) -> np.ndarray:
        return np.zeros((1, 3))

    def link_pairs(self) -> np.ndarray:
        return np.zeros((0, 2), dtype=np.int64)
