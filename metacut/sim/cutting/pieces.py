"""Connected pieces of a body: what still holds together after cuts."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from metacut.geometry.node_lattice import connected_pieces
from metacut.io.surface_mesh import SurfaceMesh, enclosed_volume
from metacut.model.body import BodyModel


@dataclass(frozen=True, eq=False)
class PieceSurface:
    """One piece's share of the organ's display surface, as it is now.

    Attributes:
        vertices: (V_k, 3) float64 skinned positions, m.
        rest_vertices: (V_k, 3) float64 rest positions, m.
        faces: (F_k, 3) int64 into ``vertices``, counter-clockwise seen from outside.
        corner_uvs: (F_k, 3, 2) float64 UV per face corner (into ``texture`` for capsule
            faces, ``cut_texture`` for cut faces), or None.
        face_materials: (F_k,) int64, ``CAPSULE`` or ``CUT_FACE`` (``metacut.io.surface_mesh``).
        texture: the organ's (capsule) image, or None.
        cut_texture: the cut faces' image, or None.
        source_vertices: (V_k,) int64 the organ surface's vertex of each vertex.
        source_faces: (F_k,) int64 the organ surface's face of each face.
    """

    vertices: np.ndarray
    rest_vertices: np.ndarray
    faces: np.ndarray
    corner_uvs: np.ndarray | None
    face_materials: np.ndarray
    texture: np.ndarray | None
    cut_texture: np.ndarray | None
    source_vertices: np.ndarray
    source_faces: np.ndarray

    def volume(self) -> float:
        """Enclosed volume of the skinned surface, m^3 (divergence theorem)."""
        return enclosed_volume(self.vertices, self.faces)


@dataclass(frozen=True, eq=False)
class Piece:
    """One connected piece.

    Attributes:
        spheres: (S_k,) int64 spheres whose centre lies in it.
        nodes: (N_k,) int64 meshfree node slots in it (during a stroke).
        points: (P_k,) int64 its material points.
        mass: kg.
        rest_volume: m^3 (its mass over the density).
        surface: its closed surface (skin and cut faces), or None where no surface component
            follows its spheres (a piece of nodes during a stroke).
    """

    spheres: np.ndarray
    nodes: np.ndarray
    points: np.ndarray
    mass: float
    rest_volume: float
    surface: PieceSurface | None = None


def body_pieces(
    model: BodyModel,
    node_points: np.ndarray | None = None,
    node_neighbors: np.ndarray | None = None,
) -> list[Piece]:
    """The pieces of ``model``, connected by its links of finite compliance and, during a
    stroke, by the nodes' neighbour pairs ((N,) point of each node slot, (N, K) neighbour
    points, -1 empty). Points without mass belong to no piece. Largest mass first."""
    count = model.point_count
    keep = np.isfinite(model.link_compliances)
    pairs = [model.link_points[keep]]
    if node_points is not None and node_neighbors is not None:
        owner = np.repeat(node_points, node_neighbors.shape[1])
        other = node_neighbors.ravel()
        valid = other >= 0
        pairs.append(np.stack([owner[valid], other[valid]], axis=1))
    labels, _ = connected_pieces(count, np.concatenate(pairs))
    massive = model.point_masses > 0.0
    centres = model.sphere_centre_points
    node_slots = np.arange(0 if node_points is None else len(node_points))
    pieces = []
    for label in np.unique(labels[massive]):
        points = np.flatnonzero((labels == label) & massive)
        mass = float(model.point_masses[points].sum())
        nodes = (
            node_slots[(labels[node_points] == label) & massive[node_points]]
            if node_points is not None
            else np.zeros(0, dtype=np.int64)
        )
        pieces.append(
            Piece(
                spheres=np.flatnonzero(labels[centres] == label),
                nodes=nodes,
                points=points,
                mass=mass,
                rest_volume=mass / model.density,
            )
        )
    pieces.sort(key=lambda piece: -piece.mass)
    return pieces


def surface_components(faces: np.ndarray, vertex_count: int) -> tuple[np.ndarray, int]:
    """Connected components of a triangle surface: (V,) int64 label per vertex, and the count
    (vertices in no face get labels of their own)."""
    rows = np.repeat(faces[:, 0], 2)
    cols = faces[:, 1:].ravel()
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(vertex_count, vertex_count))
    count, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64), int(count)


def with_surfaces(
    pieces: list[Piece],
    sphere_count: int,
    surface: SurfaceMesh,
    vertices: np.ndarray,
    skin_indices: np.ndarray,
    skin_weights: np.ndarray,
) -> list[Piece]:
    """``pieces`` with their surfaces: each connected component of ``surface`` goes to the
    piece holding most of its vertices' skin weight.

    Args:
        pieces: from :func:`body_pieces`.
        sphere_count: spheres of the body they are pieces of.
        surface: the organ's rest surface (faces, UVs, materials, textures).
        vertices: (V, 3) float64 its skinned positions now, m.
        skin_indices, skin_weights: (V, K) the spheres each vertex follows and their weights.
    """
    owner = np.full(sphere_count, -1, dtype=np.int64)
    for k, piece in enumerate(pieces):
        owner[piece.spheres] = k
    labels, count = surface_components(surface.faces, surface.vertex_count)
    votes = np.zeros((count, len(pieces) + 1))
    piece_of = owner[skin_indices]
    np.add.at(
        votes, (np.repeat(labels, skin_indices.shape[1]), piece_of.ravel()), skin_weights.ravel()
    )
    votes = votes[:, :-1]  # the last column collects weight on spheres of no piece (-1)
    component_piece = np.where(votes.max(axis=1, initial=0.0) > 0.0, votes.argmax(axis=1), -1)
    face_piece = component_piece[labels[surface.faces[:, 0]]]
    materials = surface.materials()
    out = []
    for k, piece in enumerate(pieces):
        faces = np.flatnonzero(face_piece == k)
        if faces.size == 0:
            out.append(piece)
            continue
        used = np.unique(surface.faces[faces])
        local = np.full(surface.vertex_count, -1, dtype=np.int64)
        local[used] = np.arange(len(used))
        out.append(
            replace(
                piece,
                surface=PieceSurface(
                    vertices=vertices[used].copy(),
                    rest_vertices=surface.vertices[used].copy(),
                    faces=local[surface.faces[faces]],
                    corner_uvs=None if surface.corner_uvs is None else surface.corner_uvs[faces],
                    face_materials=materials[faces].copy(),
                    texture=surface.texture,
                    cut_texture=surface.cut_texture,
                    source_vertices=used.astype(np.int64),
                    source_faces=faces.astype(np.int64),
                ),
            )
        )
    return out
