"""SolverXPBD: advances a BodyState by one frame under a Control (docs/deformation.md)."""

from __future__ import annotations

import numpy as np

from metacut.errors import SimulationError
from metacut.model.body import SOLVER_PARTS, BodyModel
from metacut.model.control import Control
from metacut.model.state import BodyState
from metacut.sim.xpbd import kernels

#: Compliance of a grasp attachment, m/N (1e7 N/m: a held point lags 0.1 mm under 1 kN).
GRASP_COMPLIANCE = 1e-7


class SolverXPBD:
    """Extended position-based dynamics on the material points of a BodyModel.

    Per substep: predict; then ``iterations`` Gauss-Seidel sweeps over links, cluster volumes,
    rotation-aware Laplacian coordinates (first sweep), pins and grasps, and contacts; the
    global volume (last sweep, before its contacts); then friction and velocities. Once per
    frame, after the last substep, velocities are damped toward each shell's rigid motion
    (``exp(-damping dt)``). The two halves of the body are swept side by side
    (``metacut.model.body.SOLVER_PARTS``).

    Args:
        model: the body.
        substeps: substeps per frame (stiffness and accuracy improve with more).
        iterations: constraint sweeps per substep.
        global_volume: keep the total volume with one extra constraint.
        global_volume_weight: its bulk stiffness as a fraction of the local volume term's.
    """

    def __init__(
        self,
        model: BodyModel,
        *,
        substeps: int = 4,
        iterations: int = 2,
        global_volume: bool = True,
        global_volume_weight: float = 0.1,
    ) -> None:
        for name, value in (("substeps", substeps), ("iterations", iterations)):
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise SimulationError(f"{name} must be an integer >= 1, got {value!r}")
        self.model = model
        self.substeps = int(substeps)
        self.iterations = int(iterations)
        finite = np.isfinite(model.volume_compliances)
        if global_volume and finite.any():
            bulk = 1.0 / (model.volume_compliances[finite] * model.cluster_volumes[finite])
            total = float(model.cluster_volumes.sum())
            self.global_compliance = 1.0 / (global_volume_weight * float(bulk[0]) / total)
        else:
            self.global_compliance = np.inf
        points = model.point_count
        spheres = model.sphere_count
        self._inv_masses = 1.0 / model.point_masses
        self._w = np.empty(points)
        self._x_prev = np.empty((points, 3))
        self._lam_volumes = np.empty(spheres)
        self._lam_laplacian = np.empty((spheres, 3))
        self._lam_global = np.empty(1)
        self._gradient = np.empty((points, 3))
        self._contact_tools = np.empty(points, dtype=np.int64)
        self._contact_normals = np.zeros((points, 3))
        self._contact_depths = np.empty(points)
        self._f = np.empty((SOLVER_PARTS, 4, 3, 3))
        self._shell_sums = np.empty((model.shell_count, 22))
        self._laplacian_frames = np.empty((spheres, 12))
        self._cofactors = np.empty((spheres, 9))
        self._cofactor_norms = np.empty(spheres)
        self._link_work = np.empty((model.link_count, 8))
        self._rest_spans = _neighbor_spans(model, model.point_rest_positions)
        #: Pan's radius rule runs with volume preservation only.
        self.radius_rule = bool(np.isfinite(model.volume_compliances).any())
        self._rest_dets = np.empty(spheres)
        self._laplacian_rest = np.empty((spheres, 3))
        kernels.rest_measures(
            model.point_rest_positions,
            model.cluster_offsets,
            model.cluster_points,
            model.cluster_shape,
            model.sphere_centre_points,
            model.sphere_neighbor_offsets,
            model.sphere_neighbor_indices,
            self._rest_dets,
            self._laplacian_rest,
        )
        self._no_forces = np.zeros((points, 3))
        self._tool_start: np.ndarray | None = None
        self._pin_start: np.ndarray | None = None
        self._sized: tuple[int, int, int] = (-1, -1, -1)

    def _size_work(self, control: Control) -> None:
        sizes = (control.pin_points.shape[0], control.grasp_points.shape[0], control.tool_count)
        if sizes == self._sized:
            return
        pins, grasps, tools = sizes
        self._lam_pins = np.empty((pins, 3))
        self._pin_targets = np.empty((pins, 3))
        self._lam_grasps = np.empty((grasps, 3))
        self._grasp_targets = np.empty((grasps, 3))
        self._grasp_compliances = np.full(grasps, GRASP_COMPLIANCE)
        self._tool_tips = np.empty((tools, 3))
        self._tool_axes = np.empty((tools, 3))
        self._tool_moves = np.empty((tools, 3))
        if self._pin_start is None or self._pin_start.shape[0] != pins:
            self._pin_start = control.pin_targets.copy()
        if self._tool_start is None or self._tool_start.shape[0] != tools:
            self._tool_start = control.tool_positions.copy()
        self._sized = sizes

    def reset(self) -> None:
        """Forget the previous tool and pin poses (the next step starts from the control's)."""
        self._tool_start = None
        self._pin_start = None
        self._sized = (-1, -1, -1)

    def step(self, state_in: BodyState, state_out: BodyState, control: Control, dt: float) -> None:
        """Advance ``state_in`` by ``dt`` s into ``state_out`` (they may be the same object).

        ``state_in``'s sphere rotations must be those of its point positions, as every step
        and :meth:`update_frames` leave them (call it after editing positions by hand).
        """
        if not (np.isfinite(dt) and dt > 0.0):
            raise SimulationError(f"time step dt must be a finite value > 0 s, got {dt!r}")
        if state_out is not state_in:
            state_out.copy_from(state_in)
        self._size_work(control)
        model = self.model
        tools = control.tool_count
        if state_out.tool_forces.shape[0] != tools:
            state_out.tool_forces = np.zeros((tools, 3))
            state_out.tool_torques = np.zeros((tools, 3))
        table_on = control.table_height is not None
        forces = self._point_forces(control)
        kernels.advance_frame(
            self._inv_masses,
            model.point_masses,
            model.point_radii,
            model.link_points,
            model.link_rest_lengths,
            model.link_compliances,
            model.link_part_offsets,
            model.cluster_offsets,
            model.cluster_points,
            model.cluster_shape,
            model.cluster_order,
            model.cluster_part_offsets,
            model.cluster_volumes,
            self._rest_dets,
            model.volume_compliances,
            self.global_compliance,
            model.sphere_centre_points,
            model.sphere_neighbor_offsets,
            model.sphere_neighbor_indices,
            self._laplacian_rest,
            model.laplacian_compliances,
            model.sphere_rest_radii,
            self._rest_spans,
            self.radius_rule,
            np.asarray(control.gravity, dtype=np.float64),
            forces,
            control.pin_points,
            self._pin_start,
            control.pin_targets,
            control.pin_compliances,
            control.grasp_points,
            control.grasp_tools,
            control.grasp_offsets,
            self._grasp_compliances,
            control.tool_kinds,
            self._tool_start,
            control.tool_positions,
            control.tool_rotations,
            control.tool_radii,
            control.tool_lengths,
            control.tool_friction,
            table_on,
            float(control.table_height) if table_on else 0.0,
            float(control.table_friction),
            model.point_shells,
            model.shell_count,
            float(dt),
            self.substeps,
            self.iterations,
            float(model.material.link_damping),
            float(model.material.damping),
            state_out.point_positions,
            state_out.point_velocities,
            state_out.sphere_quaternions,
            state_out.sphere_rotations,
            state_out.sphere_radii,
            self._w,
            self._x_prev,
            self._lam_volumes,
            self._lam_laplacian,
            self._lam_global,
            self._lam_pins,
            self._lam_grasps,
            self._pin_targets,
            self._grasp_targets,
            self._gradient,
            self._contact_tools,
            self._contact_normals,
            self._contact_depths,
            self._tool_tips,
            self._tool_axes,
            self._tool_moves,
            self._f,
            self._shell_sums,
            self._laplacian_frames,
            self._cofactors,
            self._cofactor_norms,
            self._link_work,
            state_out.tool_forces,
            state_out.tool_torques,
        )
        np.copyto(self._tool_start, control.tool_positions)
        np.copyto(self._pin_start, control.pin_targets)
        state_out.time = state_in.time + dt

    def _point_forces(self, control: Control) -> np.ndarray:
        """The control's (P, 3) point forces, N (zeros when it gives none)."""
        forces = control.point_forces
        if forces.shape[0] == 0:
            return self._no_forces
        if forces.shape != self._no_forces.shape or forces.dtype != np.float64:
            raise SimulationError(
                f"control.point_forces must be float64 of shape {self._no_forces.shape} (one row "
                f"per material point) or (0, 3), got {forces.dtype} {forces.shape}"
            )
        return np.ascontiguousarray(forces)

    def scan(self, state: BodyState) -> tuple[int, int, int, float]:
        """The guard's look at ``state``: the first material point with a non-finite position
        and velocity (-1 where none), the fastest point and its squared speed, m^2/s^2."""
        bad_position, bad_velocity, fastest, speed_squared = kernels.scan_state(
            state.point_positions, state.point_velocities
        )
        return int(bad_position), int(bad_velocity), int(fastest), float(speed_squared)

    def elastic_energy(self, state: BodyState) -> float:
        """J stored in the body's constraints at ``state``: links ``k (|x_p - x_q| - l)^2 / 2``,
        cluster volumes and the global volume ``C^2 / (2 alpha)``, and the Laplacian
        coordinates ``|C|^2 / (2 alpha)`` with the state's sphere rotations (the potential
        whose minimum the solver approaches; numpy, not for every frame)."""
        model = self.model
        x = state.point_positions
        span = x[model.link_points[:, 0]] - x[model.link_points[:, 1]]
        stretch = np.sqrt(np.einsum("ij,ij->i", span, span)) - model.link_rest_lengths
        energy = 0.5 * float(np.sum(stretch**2 / model.link_compliances))
        owner = np.repeat(np.arange(model.sphere_count), np.diff(model.cluster_offsets))
        terms = x[model.cluster_points][:, :, None] * model.cluster_shape[:, None, :]
        gradients = np.zeros((model.sphere_count, 3, 3))
        np.add.at(gradients, owner, terms)
        change = np.linalg.det(gradients) - self._rest_dets
        used = np.isfinite(model.volume_compliances)
        energy += 0.5 * float(np.sum(change[used] ** 2 / model.volume_compliances[used]))
        if np.isfinite(self.global_compliance):
            total = float(np.sum(model.cluster_volumes * change))
            energy += 0.5 * total**2 / self.global_compliance
        centres = x[model.sphere_centre_points]
        counts = np.diff(model.sphere_neighbor_offsets)
        ring = np.repeat(np.arange(model.sphere_count), counts)
        means = np.zeros((model.sphere_count, 3))
        np.add.at(means, ring, centres[model.sphere_neighbor_indices])
        means /= np.maximum(counts, 1)[:, None]
        goal = np.einsum("sij,sj->si", state.sphere_rotations, self._laplacian_rest)
        residual = centres - means - goal
        used = np.isfinite(model.laplacian_compliances) & (counts > 0)
        squared = np.einsum("ij,ij->i", residual, residual)
        energy += 0.5 * float(np.sum(squared[used] / model.laplacian_compliances[used]))
        return energy

    def update_frames(self, state: BodyState) -> None:
        """Recompute the sphere rotations (and, with volume preservation, Pan's radii) of
        ``state`` from its point positions."""
        model = self.model
        kernels.sphere_frames(
            state.point_positions,
            model.cluster_offsets,
            model.cluster_points,
            model.cluster_shape,
            model.sphere_centre_points,
            model.sphere_neighbor_offsets,
            model.sphere_neighbor_indices,
            model.sphere_rest_radii,
            self._rest_spans,
            self.radius_rule,
            state.sphere_quaternions,
            state.sphere_rotations,
            state.sphere_radii,
            self._f,
        )


def _neighbor_spans(model: BodyModel, positions: np.ndarray) -> np.ndarray:
    """(S,) ``d(c_s) = sum_j |c_j - c_s|`` over each sphere's neighbours, m."""
    centres = positions[model.sphere_centre_points]
    offsets = model.sphere_neighbor_offsets
    owner = np.repeat(np.arange(model.sphere_count), np.diff(offsets))
    lengths = np.linalg.norm(centres[model.sphere_neighbor_indices] - centres[owner], axis=1)
    return np.bincount(owner, weights=lengths, minlength=model.sphere_count)
