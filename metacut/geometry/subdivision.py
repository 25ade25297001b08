"""Midpoint (1-to-4) subdivision of a surface mesh, to make large display meshes for benchmarks.

Each level puts a new vertex at the midpoint of every edge and splits every triangle into four.
New vertices lie on the old flat triangles, so the shape, the enclosed volume and the texture
mapping do not change: only the triangle count grows (x4 per level). Corner UVs are interpolated
per face corner, so texture seams stay seams.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from metacut.io.surface_mesh import SurfaceMesh

MAX_SUBDIVISION_FACES = 50_000_000
"""Largest face count :func:`subdivide_surface` agrees to produce (about 3.6 GB of arrays)."""


def subdivide_surface(mesh: SurfaceMesh, target_faces: int) -> SurfaceMesh:
    """Midpoint-subdivide ``mesh`` until it has at least ``target_faces`` triangles.

    Whole levels only (no partial last step, so every triangle is split alike): the result has
    ``F * 4**n`` faces for the smallest ``n >= 0`` with ``F * 4**n >= target_faces``. For the
    SOFA liver (4384 faces) a target of 100 000 gives n = 3, 280 576 faces; n = 2 gives 70 144.
    A target at or below ``F`` returns ``mesh`` itself.

    Vertex ``i < V`` of the result is vertex ``i`` of ``mesh``; edge midpoints follow. Face ``f``
    becomes faces ``4 f .. 4 f + 3`` of the next level: the three corner triangles
    ``(a, ab, ca)``, ``(ab, b, bc)``, ``(ca, bc, c)`` and the middle one ``(ab, bc, ca)``, all with
    the winding of ``f``.

    Args:
        mesh: the surface (closed or not); its texture and name are kept.
        target_faces: the least face count wanted, positive, at most ``MAX_SUBDIVISION_FACES``.

    Returns:
        A new ``SurfaceMesh`` with the same texture, per-corner UVs interpolated from the
        original corners (None stays None) and a note saying how many levels were applied.

    Raises:
        ValueError: ``target_faces`` is not a positive integer within the limit, or the mesh has
            no faces.
    """
    if isinstance(target_faces, bool) or not isinstance(target_faces, int | np.integer):
        raise ValueError(f"target_faces must be a positive integer, got {target_faces!r}.")
    target_faces = int(target_faces)
    if not 1 <= target_faces <= MAX_SUBDIVISION_FACES:
        raise ValueError(
            f"target_faces must be in [1, {MAX_SUBDIVISION_FACES}], got {target_faces}."
        )
    if mesh.face_count == 0:
        raise ValueError("subdivide_surface: the mesh has no faces.")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    corner_uvs = None if mesh.corner_uvs is None else np.asarray(mesh.corner_uvs, np.float64)
    levels = 0
    while len(faces) < target_faces:
        vertices, faces, corner_uvs = subdivide_once(vertices, faces, corner_uvs)
        levels += 1
    if levels == 0:
        return mesh
    note = f"midpoint-subdivided {levels} time(s): {mesh.face_count} -> {len(faces)} faces"
    return dataclasses.replace(
        mesh,
        vertices=vertices,
        faces=faces,
        corner_uvs=corner_uvs,
        notes=(*mesh.notes, note),
    )


def subdivide_once(
    vertices: np.ndarray, faces: np.ndarray, corner_uvs: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """One level of midpoint subdivision (see :func:`subdivide_surface` for the layout).

    Args:
        vertices: (V, 3) float64, m.
        faces: (F, 3) int64.
        corner_uvs: (F, 3, 2) float64 per-corner UVs, or None.

    Returns:
        ``(vertices, faces, corner_uvs)``: (V + E, 3) float64 with the E edge midpoints appended
        in sorted-edge order, (4 F, 3) int64, and (4 F, 3, 2) float64 or None.
    """
    face_count = len(faces)
    # Corner k of a face starts its edge k: (0, 1), (1, 2), (2, 0).
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    edges, edge_of = np.unique(np.sort(directed, axis=1), axis=0, return_inverse=True)
    midpoints = 0.5 * (vertices[edges[:, 0]] + vertices[edges[:, 1]])
    mid = (len(vertices) + edge_of.reshape(face_count, 3)).astype(np.int64)
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
    children = np.stack(
        [
            np.stack([a, ab, ca], axis=1),
            np.stack([ab, b, bc], axis=1),
            np.stack([ca, bc, c], axis=1),
            np.stack([ab, bc, ca], axis=1),
        ],
        axis=1,
    ).reshape(-1, 3)
    new_vertices = np.concatenate([vertices, midpoints])
    if corner_uvs is None:
        return new_vertices, children, None
    ua, ub, uc = corner_uvs[:, 0], corner_uvs[:, 1], corner_uvs[:, 2]
    uab, ubc, uca = 0.5 * (ua + ub), 0.5 * (ub + uc), 0.5 * (uc + ua)
    child_uvs = np.stack(
        [
            np.stack([ua, uab, uca], axis=1),
            np.stack([uab, ub, ubc], axis=1),
            np.stack([uca, ubc, uc], axis=1),
            np.stack([uab, ubc, uca], axis=1),
        ],
        axis=1,
    ).reshape(-1, 3, 2)
    return new_vertices, children, child_uvs
