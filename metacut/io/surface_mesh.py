"""The organ's display surface: a closed, outward-oriented triangle mesh with optional UVs/texture."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
    """

    vertices: np.ndarray
    faces: np.ndarray
    corner_uvs: np.ndarray | None = None
    texture: np.ndarray | None = None
    name: str = "organ"
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def vertex_count(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def face_count(self) -> int:
        return int(self.faces.shape[0])

    def volume(self) -> float:
        """Enclosed volume, m^3, by the divergence theorem: V = (1/6) sum v0 . (v1 x v2)."""
        v0, v1, v2 = (self.vertices[self.faces[:, k]] for k in range(3))
        return float(np.einsum("ij,ij->", v0, np.cross(v1, v2)) / 6.0)

    def bbox_diagonal(self) -> float:
        """Length of the axis-aligned bounding box diagonal, m."""
        return float(np.linalg.norm(self.vertices.max(axis=0) - self.vertices.min(axis=0)))

    def face_areas(self) -> np.ndarray:
        """(F,) float64, m^2."""
        v0, v1, v2 = (self.vertices[self.faces[:, k]] for k in range(3))
        return 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
