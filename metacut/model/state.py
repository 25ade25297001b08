"""What changes while stepping: point positions and velocities, sphere frames and radii, the
skinned surface and the reaction on each tool."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metacut.model.body import BodyModel


@dataclass(eq=False)
class BodyState:
    """Dynamic state of one body (arrays are updated in place by the solver and skinning).

    Attributes:
        point_positions: (P, 3) float64, m.
        point_velocities: (P, 3) float64, m/s.
        sphere_quaternions: (S, 4) float64 rotation of each sphere's neighbourhood (w, x, y, z),
            from the polar decomposition of its cluster's deformation gradient.
        sphere_rotations: (S, 3, 3) float64, the same as matrices.
        sphere_radii: (S,) float64, m (rest radii scaled by the local volume rule).
        surface_vertices: (V, 3) float64, m (written by skinning).
        surface_normals: (V, 3) float64 unit vertex normals.
        tool_forces: (T, 3) float64, N: reaction of the organ on each tool, mean over the frame.
        tool_torques: (T, 3) float64, N m, about each tool's tip.
        time: s.
    """

    point_positions: np.ndarray
    point_velocities: np.ndarray
    sphere_quaternions: np.ndarray
    sphere_rotations: np.ndarray
    sphere_radii: np.ndarray
    surface_vertices: np.ndarray
    surface_normals: np.ndarray
    tool_forces: np.ndarray
    tool_torques: np.ndarray
    time: float = 0.0

    def copy_points_from(self, other: BodyState) -> None:
        """Overwrite the point-level state (not the derived surface) with ``other``'s."""
        for name in (
            "point_positions",
            "point_velocities",
            "sphere_quaternions",
            "sphere_rotations",
            "sphere_radii",
        ):
            np.copyto(getattr(self, name), getattr(other, name))
        self.time = other.time

    def copy_from(self, other: BodyState) -> None:
        """Overwrite this state with ``other`` (same sizes)."""
        self.copy_points_from(other)
        np.copyto(self.surface_vertices, other.surface_vertices)
        np.copyto(self.surface_normals, other.surface_normals)
        self.tool_forces = other.tool_forces.copy()
        self.tool_torques = other.tool_torques.copy()


def rest_state(
    model: BodyModel, surface_vertices: np.ndarray, surface_normals: np.ndarray
) -> BodyState:
    """The body at rest: rest positions, zero velocity, identity frames, rest radii."""
    spheres = model.sphere_count
    quaternions = np.zeros((spheres, 4))
    quaternions[:, 0] = 1.0
    return BodyState(
        point_positions=model.point_rest_positions.copy(),
        point_velocities=np.zeros_like(model.point_rest_positions),
        sphere_quaternions=quaternions,
        sphere_rotations=np.repeat(np.eye(3)[None], spheres, axis=0),
        sphere_radii=model.sphere_rest_radii.copy(),
        surface_vertices=np.array(surface_vertices, dtype=np.float64),
        surface_normals=np.array(surface_normals, dtype=np.float64),
        tool_forces=np.zeros((0, 3)),
        tool_torques=np.zeros((0, 3)),
    )
