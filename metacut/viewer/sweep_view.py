"""The swept surfaces drawn where the deformed organ has carried them.

The scalpel's swept triangles live in rest coordinates (``SweptSurface``, the cut's single
input). To draw them in the deformed organ, each rest vertex is bound once to its
``SWEEP_MAPPING_SPHERES`` nearest sphere centres at rest (inverse-distance-squared weights, its
offset from each) and placed each frame through those spheres' current centres and rotations:
``x = sum_k w_k (c_k + R_k (p - c_k^rest))``, the inverse of the blade's world-to-rest mapping
(``Cutter.blade_to_rest``). A rigid motion of the organ moves them exactly; a deformed one
moves them as its spheres move (a sphere's frame is its best-fit rotation). While a stroke runs,
the spheres the blade turned into nodes are placed by the nodes' displacement field, so near
the blade the running stroke's ribbon is approximate until its finish binds it to new spheres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from metacut.geometry.skin_binding import blend_skin

SWEEP_MAPPING_SPHERES = 4
"""Sphere centres that place each swept vertex."""


@dataclass(frozen=True)
class SphereBinding:
    """Points bound to nearby spheres at rest.

    Attributes:
        spheres: (N, k) int64 sphere indices.
        weights: (N, k) float64, each row summing to 1.
        points: (N, 3) float64, m: the points at rest.
        rest_centres: (S, 3) float64, m: the spheres' rest centres.
    """

    spheres: np.ndarray
    weights: np.ndarray
    points: np.ndarray
    rest_centres: np.ndarray

    @property
    def point_count(self) -> int:
        return int(self.spheres.shape[0])

    def positions(self, centres: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        """(N, 3) float64, m: the points carried by the spheres' current ``centres`` (S, 3) m
        and ``rotations`` (S, 3, 3) (rest to world), as the skin's blend carries a vertex."""
        return blend_skin(
            self.spheres, self.weights, self.points, self.rest_centres, centres, rotations
        )

    def extended(self, other: SphereBinding) -> SphereBinding:
        """This binding followed by ``other``'s points."""
        return SphereBinding(
            spheres=np.concatenate([self.spheres, other.spheres]),
            weights=np.concatenate([self.weights, other.weights]),
            points=np.concatenate([self.points, other.points]),
            rest_centres=self.rest_centres,
        )


def bind_to_spheres(
    points: np.ndarray, tree: cKDTree, rest_centres: np.ndarray, *, k: int = SWEEP_MAPPING_SPHERES
) -> SphereBinding:
    """Bind ``points`` (N, 3) m at rest to their ``k`` nearest of ``rest_centres`` (S, 3) m
    (``tree`` is their KD-tree); fewer when there are fewer spheres."""
    k = min(k, rest_centres.shape[0])
    distance, nearest = tree.query(points, k=k)
    distance = np.asarray(distance, dtype=np.float64).reshape(len(points), k)
    nearest = np.asarray(nearest, dtype=np.int64).reshape(len(points), k)
    weights = 1.0 / np.maximum(distance, 1e-9) ** 2
    weights /= weights.sum(axis=1, keepdims=True)
    return SphereBinding(spheres=nearest, weights=weights, points=points, rest_centres=rest_centres)


def swept_triangles(sim: Any) -> np.ndarray:
    """(T, 3, 3) float64, m: every triangle the scalpel has swept, in rest coordinates (the
    running cutter's swept surface; before the first press, the organ's stored cuts)."""
    cutter = getattr(sim, "_cutter", None)
    if cutter is not None:
        return cutter.sweep.triangles
    return sim.organ.cut_triangles


class SweepView:
    """The swept triangles' world vertices, frame by frame.

    The binding is kept while the simulation's model is the same one and extended by the
    triangles each frame of a stroke appends; a new model (a stroke starts or finishes)
    binds them all again.
    """

    def __init__(self) -> None:
        self._model: Any = None
        self._tree: cKDTree | None = None
        self._rest_centres = np.zeros((0, 3))
        self._binding: SphereBinding | None = None

    def world_vertices(self, sim: Any) -> np.ndarray:
        """(3 T, 3) float64, m: corner j of swept triangle t at row 3 t + j, in the world."""
        points = np.asarray(swept_triangles(sim), dtype=np.float64).reshape(-1, 3)
        model = sim.model
        if model is not self._model:
            self._model = model
            self._rest_centres = model.point_rest_positions[model.sphere_centre_points]
            self._tree = cKDTree(self._rest_centres)
            self._binding = None
        assert self._tree is not None
        bound = 0 if self._binding is None else self._binding.point_count
        if points.shape[0] < bound:  # a failed frame's triangles were dropped
            self._binding, bound = None, 0
        if points.shape[0] > bound:
            new = bind_to_spheres(points[bound:], self._tree, self._rest_centres)
            self._binding = new if self._binding is None else self._binding.extended(new)
        if self._binding is None:
            return np.zeros((0, 3))
        return self._binding.positions(sim.sphere_centers(), sim.state.sphere_rotations)
