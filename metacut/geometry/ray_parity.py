"""Inside test for many points by ray-crossing parity (numba), for closed manifold surfaces.

A vertical ray (+z) from each point crosses a closed surface an odd number of times iff the point
is inside. Triangles are bucketed on an xy grid by their bounding boxes, so a point tests only the
few triangles above or below it. A ray through a projected edge or vertex (a point on a symmetry
plane of a mesh, or above a grid of vertices) is counted once, not twice or never: each triangle
is taken counter-clockwise in the xy projection, and a point on one of its edges belongs to it
only if that edge runs up (or, if level, to the left), the top-left rule of rasterisers. The two
triangles that share an edge run it in opposite directions, so exactly one of them owns it, and
the triangles around a vertex own it once. This matches the winding-number test everywhere except
inside self-intersecting folds.
"""

from __future__ import annotations

import numpy as np
from numba import njit


class RayParity:
    """Parity inside test against one closed triangle surface.

    Args:
        vertices: (V, 3) float64, m.
        faces: (F, 3) int64.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        tri = self.vertices[self.faces]
        self.lower = tri[:, :, :2].min(axis=(0, 1))
        extent = np.maximum(tri[:, :, :2].max(axis=(0, 1)) - self.lower, 1e-300)
        cells = max(int(np.sqrt(len(faces))), 1)
        self.cell_size = float(max(extent) / cells)
        self.shape = np.maximum(np.ceil(extent / self.cell_size).astype(np.int64), 1)
        self.cell_start, self.cell_faces = _bucket_triangles(
            tri, self.lower, self.cell_size, self.shape
        )

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: inside the surface (odd number of crossings of the +z ray)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        return _parity(
            self.vertices,
            self.faces,
            self.cell_start,
            self.cell_faces,
            self.lower,
            self.cell_size,
            self.shape,
            points,
        )


def _bucket_triangles(
    tri: np.ndarray, lower: np.ndarray, cell_size: float, shape: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """CSR from xy grid cell to the triangles whose xy bounding box overlaps it."""
    lo = np.clip(((tri[:, :, :2].min(axis=1) - lower) / cell_size).astype(np.int64), 0, shape - 1)
    hi = np.clip(((tri[:, :, :2].max(axis=1) - lower) / cell_size).astype(np.int64), 0, shape - 1)
    span = hi - lo + 1
    per_face = span[:, 0] * span[:, 1]
    face = np.repeat(np.arange(len(tri)), per_face)
    local = np.arange(per_face.sum()) - np.repeat(np.cumsum(per_face) - per_face, per_face)
    i = lo[face, 0] + local // span[face, 1]
    j = lo[face, 1] + local % span[face, 1]
    cell = i * shape[1] + j
    order = np.argsort(cell, kind="stable")
    counts = np.bincount(cell, minlength=int(shape[0] * shape[1]))
    start = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    return start, face[order].astype(np.int64)


@njit(cache=True, inline="always")
def _owns(edge_value, dx, dy):
    """The point is inside the edge of a counter-clockwise triangle: strictly, or on it when the
    edge (direction dx, dy) runs up, or level and to the left (top-left rule)."""
    return edge_value > 0.0 or (edge_value == 0.0 and (dy > 0.0 or (dy == 0.0 and dx < 0.0)))


@njit(cache=True)
def _parity(vertices, faces, cell_start, cell_faces, lower, cell_size, shape, points):
    out = np.zeros(points.shape[0], dtype=np.bool_)
    for a in range(points.shape[0]):
        px, py, pz = points[a, 0], points[a, 1], points[a, 2]
        i = int((px - lower[0]) / cell_size)
        j = int((py - lower[1]) / cell_size)
        if i < 0 or j < 0 or i >= shape[0] or j >= shape[1]:
            continue
        c = i * shape[1] + j
        crossings = 0
        for s in range(cell_start[c], cell_start[c + 1]):
            f = cell_faces[s]
            a0, a1, a2 = faces[f, 0], faces[f, 1], faces[f, 2]
            x0, y0 = vertices[a0, 0] - px, vertices[a0, 1] - py
            x1, y1 = vertices[a1, 0] - px, vertices[a1, 1] - py
            x2, y2 = vertices[a2, 0] - px, vertices[a2, 1] - py
            w0 = x1 * y2 - x2 * y1
            w1 = x2 * y0 - x0 * y2
            w2 = x0 * y1 - x1 * y0
            total = w0 + w1 + w2
            if total == 0.0:
                continue
            flip = -1.0 if total < 0.0 else 1.0
            if (
                _owns(flip * w0, flip * (x2 - x1), flip * (y2 - y1))
                and _owns(flip * w1, flip * (x0 - x2), flip * (y0 - y2))
                and _owns(flip * w2, flip * (x1 - x0), flip * (y1 - y0))
            ):
                z = (w0 * vertices[a0, 2] + w1 * vertices[a1, 2] + w2 * vertices[a2, 2]) / total
                if z > pz:
                    crossings += 1
        out[a] = crossings % 2 == 1
    return out
