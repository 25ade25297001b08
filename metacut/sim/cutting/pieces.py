"""Connected pieces of a body: what still holds together after cuts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metacut.geometry.node_lattice import connected_pieces
from metacut.model.body import BodyModel


@dataclass(frozen=True, eq=False)
class Piece:
    """One connected piece.

    Attributes:
        spheres: (S_k,) int64 spheres whose centre lies in it.
        nodes: (N_k,) int64 meshfree node slots in it (during a stroke).
        points: (P_k,) int64 its material points.
        mass: kg.
        rest_volume: m^3 (its mass over the density).
    """

    spheres: np.ndarray
    nodes: np.ndarray
    points: np.ndarray
    mass: float
    rest_volume: float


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
