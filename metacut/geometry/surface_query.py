"""Inside tests and distances to a closed triangle surface (libigl underneath, imported lazily)."""

from __future__ import annotations

import numpy as np

from metacut.geometry.ray_parity import RayParity


class SurfaceQuery:
    """Distance and inside queries against one closed, outward-oriented triangle surface.

    Builds libigl's AABB tree once; every query takes and returns plain arrays.

    Args:
        vertices: (V, 3) float64, m.
        faces: (F, 3) int64.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import igl

        self._igl = igl
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        self._tree = igl.AABB()
        self._tree.init(self.vertices, self.faces)
        self._parity = RayParity(self.vertices, self.faces)

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unsigned distance (m), closest face index and closest point for (N, 3) points."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        sq, face, closest = self._tree.squared_distance(self.vertices, self.faces, points)
        return np.sqrt(sq), np.asarray(face, dtype=np.int64), closest

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) unsigned distance to the surface, m."""
        return self.closest(points)[0]

    def winding_number(self, points: np.ndarray) -> np.ndarray:
        """(N,) generalised winding number (≈1 inside, ≈0 outside; robust to small defects)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0)
        return self._igl.fast_winding_number(self.vertices, self.faces, points)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool, True where the winding number exceeds 0.5 (robust to small defects)."""
        return self.winding_number(points) > 0.5

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool inside test by ray parity: ~20× faster than :meth:`inside`, for bulk samples.

        Exact for a closed manifold surface and random points; may differ from the winding number
        only inside self-intersecting folds.
        """
        return self._parity.contains(points)

    def segments_clear(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """(N,) bool: the open segment start → end crosses no triangle (ray casting).

        Args:
            starts, ends: (N, 3) float64, m.
        """
        starts = np.ascontiguousarray(starts, dtype=np.float64).reshape(-1, 3)
        ends = np.ascontiguousarray(ends, dtype=np.float64).reshape(-1, 3)
        if len(starts) == 0:
            return np.zeros(0, dtype=bool)
        hit, _, _ = self._tree.intersect_ray_first(
            self.vertices, self.faces, starts, np.ascontiguousarray(ends - starts), min_t=1.0
        )
        return np.asarray(hit) < 0
