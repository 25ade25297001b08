"""SolverXPBD: advances a BodyState by one frame under a Control (docs/deformation.md)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from metacut.errors import SimulationError
from metacut.model.body import SOLVER_PARTS, BodyModel
from metacut.model.control import Control
from metacut.model.state import BodyState
from metacut.sim.cutting.node_region import NodeRegion
from metacut.sim.xpbd import kernels
from metacut.sim.xpbd.bundles import (
    BodyArrays,
    ControlArrays,
    NodeArrays,
    Settings,
    StateArrays,
    WorkArrays,
    empty_nodes,
)

#: Stabilisation stiffness of the meshfree nodes in shear moduli (Beissel & Belytschko 1996:
#: without it nodal integration has zero-energy modes; 4 mu brought a lattice cantilever to
#: 1.07x Euler-Bernoulli, docs/cutting.md).
NODE_STABILISATION = 4.0

#: Compliance of a grasp attachment, m/N (1e7 N/m: a held point lags 0.1 mm under 1 kN).
GRASP_COMPLIANCE = 1e-7


class SolverXPBD:
    """Extended position-based dynamics on the material points of a BodyModel.

    Per substep: predict; then ``iterations`` Gauss-Seidel sweeps over links, cluster volumes,
    rotation-aware Laplacian coordinates (first sweep), pins and grasps, and contacts; the
    volume of each shell (last sweep, before its contacts); then friction and velocities. Once per
    frame, after the last substep, velocities are damped toward each shell's rigid motion
    (``exp(-damping dt)``). The two halves of the body are swept side by side
    (``metacut.model.body.SOLVER_PARTS``).

    Args:
        model: the body.
        substeps: substeps per frame (stiffness and accuracy improve with more).
        iterations: constraint sweeps per substep.
        global_volume: keep each shell's (connected piece's) total volume with one extra
            constraint per shell.
        global_volume_weight: their bulk stiffness as a fraction of the local volume term's.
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
            self.shell_volume_compliance = 1.0 / (global_volume_weight * float(bulk[0]))
        else:
            self.shell_volume_compliance = np.inf
        points = model.point_count
        spheres = model.sphere_count
        self._inv_masses = np.zeros(points)
        np.divide(1.0, model.point_masses, out=self._inv_masses, where=model.point_masses > 0.0)
        self._rest_spans = _neighbor_spans(model, model.point_rest_positions)
        #: Pan's radius rule runs with volume preservation only.
        self.radius_rule = bool(np.isfinite(model.volume_compliances).any())
        self._rest_dets = np.empty(spheres)
        self._laplacian_rest = np.empty((spheres, 3))
        self._body = self._body_arrays(model)
        kernels.rest_measures(model.point_rest_positions, self._body)
        self._nodes = empty_nodes()
        # () -> (live points, live links, live node slots) while a cut's slots fill in
        self._live: Callable[[], tuple[int, int, int]] | None = None
        self._work = WorkArrays(
            w=np.empty(points),
            x_prev=np.empty((points, 3)),
            lam_volumes=np.empty(spheres),
            lam_laplacian=np.empty((spheres, 3)),
            lam_shell_volumes=np.empty(model.shell_count),
            shell_volume_sums=np.empty((model.shell_count, 4)),
            lam_pins=np.empty((0, 3)),
            lam_grasps=np.empty((0, 3)),
            pin_targets=np.empty((0, 3)),
            grasp_targets=np.empty((0, 3)),
            gradient=np.empty((points, 3)),
            contact_tools=np.empty(points, dtype=np.int64),
            contact_normals=np.zeros((points, 3)),
            contact_depths=np.empty(points),
            tool_tips=np.empty((0, 3)),
            tool_axes=np.empty((0, 3)),
            tool_moves=np.empty((0, 3)),
            frame_scratch=np.empty((SOLVER_PARTS, 4, 3, 3)),
            shell_sums=np.empty((model.shell_count, 22)),
            laplacian_frames=np.empty((spheres, 12)),
            cofactors=np.empty((spheres, 9)),
            cofactor_norms=np.empty(spheres),
            link_work=np.empty((model.link_count, 8)),
        )
        self._grasp_compliances = np.empty(0)
        self._no_forces = np.zeros((points, 3))
        self._tool_start: np.ndarray | None = None
        self._pin_start: np.ndarray | None = None
        self._sized: tuple[int, int, int] = (-1, -1, -1)

    @property
    def model(self) -> BodyModel:
        """The body; assigning another (same sizes, e.g. other compliances) rebinds the
        kernels' BodyArrays to its arrays (the rest measures stay those of the first)."""
        return self._model

    @model.setter
    def model(self, model: BodyModel) -> None:
        self._model = model
        if hasattr(self, "_body"):
            self._body = self._body_arrays(model)

    def _body_arrays(self, model: BodyModel) -> BodyArrays:
        """The kernels' view of ``model`` with the solver's rest measures."""
        return BodyArrays(
            point_inv_masses=self._inv_masses,
            point_masses=model.point_masses,
            point_radii=model.point_radii,
            point_shells=model.point_shells,
            link_points=model.link_points,
            link_rest_lengths=model.link_rest_lengths,
            link_compliances=model.link_compliances,
            link_part_offsets=model.link_part_offsets,
            cluster_offsets=model.cluster_offsets,
            cluster_points=model.cluster_points,
            cluster_shape=model.cluster_shape,
            cluster_order=model.cluster_order,
            cluster_part_offsets=model.cluster_part_offsets,
            cluster_volumes=model.cluster_volumes,
            cluster_rest_dets=self._rest_dets,
            volume_compliances=model.volume_compliances,
            sphere_centre_points=np.ascontiguousarray(model.sphere_centre_points),
            sphere_neighbor_offsets=model.sphere_neighbor_offsets,
            sphere_neighbor_indices=model.sphere_neighbor_indices,
            laplacian_rest=self._laplacian_rest,
            laplacian_compliances=model.laplacian_compliances,
            sphere_rest_radii=model.sphere_rest_radii,
            sphere_rest_spans=self._rest_spans,
        )

    def _size_work(self, control: Control) -> None:
        sizes = (control.pin_points.shape[0], control.grasp_points.shape[0], control.tool_count)
        if sizes == self._sized:
            return
        pins, grasps, tools = sizes
        self._work = self._work._replace(
            lam_pins=np.empty((pins, 3)),
            pin_targets=np.empty((pins, 3)),
            lam_grasps=np.empty((grasps, 3)),
            grasp_targets=np.empty((grasps, 3)),
            tool_tips=np.empty((tools, 3)),
            tool_axes=np.empty((tools, 3)),
            tool_moves=np.empty((tools, 3)),
        )
        self._grasp_compliances = np.full(grasps, GRASP_COMPLIANCE)
        if self._pin_start is None or self._pin_start.shape[0] != pins:
            self._pin_start = control.pin_targets.copy()
        if self._tool_start is None or self._tool_start.shape[0] != tools:
            self._tool_start = control.tool_positions.copy()
        self._sized = sizes

    def use_nodes(self, region: NodeRegion, stabilisation: float = NODE_STABILISATION) -> None:
        """Solve the meshfree nodes of a cut's ``region`` with the spheres (its arrays are
        shared: the region's edits reach the kernels without a copy)."""
        material = self.model.material
        kv = material.shear_modulus
        self._live = region.live_counts
        self._nodes = NodeArrays(
            rest_positions=self.model.point_rest_positions,
            node_points=region.node_points,
            node_active=region.node_active,
            neighbors=region.neighbors,
            shape=region.shape,
            self_shape=region.self_shape,
            rest_gradient=region.rest_gradient,
            residual_weight=region.residual_weight,
            volumes=region.volumes,
            multipliers=np.zeros((region.capacity, 8)),
            residual_multipliers=np.zeros((region.capacity, region.neighbors.shape[1], 3)),
            mu=np.array(material.shear_modulus),
            lam=np.array(material.lame_lambda - kv),
            kv=np.array(kv),
            ks=np.array(stabilisation * material.shear_modulus),
        )

    def refresh(self) -> None:
        """Take in a topology edit of the model's arrays (masses, cluster shapes): inverse
        masses and the clusters' rest measures."""
        model = self.model
        self._inv_masses[:] = 0.0
        np.divide(1.0, model.point_masses, out=self._inv_masses, where=model.point_masses > 0.0)
        kernels.rest_measures(model.point_rest_positions, self._body)

    def carry_poses(self, other: SolverXPBD) -> None:
        """Start from ``other``'s last tool and pin poses (a model switch mid-motion)."""
        self._tool_start = None if other._tool_start is None else other._tool_start.copy()
        self._pin_start = None if other._pin_start is None else other._pin_start.copy()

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
        tools = control.tool_count
        if state_out.tool_forces.shape[0] != tools:
            state_out.tool_forces = np.zeros((tools, 3))
            state_out.tool_torques = np.zeros((tools, 3))
        self._advance(state_out, self._control_arrays(control), float(dt), True)
        np.copyto(self._tool_start, control.tool_positions)
        np.copyto(self._pin_start, control.pin_targets)
        state_out.time = state_in.time + dt

    def settle(self, state: BodyState, control: Control, dt: float, frames: int = 1) -> None:
        """Project ``state``'s positions onto its constraints without turning the move into
        velocity (pre-stabilisation, Macklin et al. 2014 sec. 4.4): ``frames`` frames of
        sweeps at the substep of ``dt`` s from rest, under gravity and the loads (without them a
        loaded body would spring back toward its rest shape), with no damping and the tools
        and pins where they are; velocities, time and tool reactions stay as they were.
        A topology edit that leaves links stretched (new spheres placed by a torn node field)
        would otherwise release the stretch as a kick."""
        self._size_work(control)
        if state.tool_forces.shape[0] != control.tool_count:
            state.tool_forces = np.zeros((control.tool_count, 3))
            state.tool_torques = np.zeros((control.tool_count, 3))
        velocities = state.point_velocities.copy()
        forces, torques = state.tool_forces.copy(), state.tool_torques.copy()
        arrays = self._control_arrays(control)._replace(
            pin_start=control.pin_targets,
            tool_start=control.tool_positions,
        )
        for _ in range(frames):
            state.point_velocities[:] = 0.0
            self._advance(state, arrays, float(dt), False)
        state.point_velocities[:] = velocities
        state.tool_forces, state.tool_torques = forces, torques

    def _advance(
        self, state: BodyState, control_arrays: ControlArrays, dt: float, damped: bool
    ) -> None:
        """One frame of the kernel on ``state`` (the live prefix during a cut)."""
        material = self.model.material
        body, nodes, work = self._body, self._nodes, self._work
        state_arrays = _state_arrays(state)
        if self._live is not None:
            body, nodes, state_arrays, control_arrays, work = _live_prefix(
                self._live(), body, nodes, state_arrays, control_arrays, work
            )
        kernels.advance_frame(
            body,
            nodes,
            state_arrays,
            control_arrays,
            work,
            Settings(
                dt=dt,
                substeps=int(self.substeps),
                iterations=int(self.iterations),
                link_damping=float(material.link_damping) if damped else 0.0,
                damping_rate=float(material.damping) if damped else 0.0,
                shell_volume_compliance=float(self.shell_volume_compliance),
                radius_rule=self.radius_rule,
            ),
        )

    def _control_arrays(self, control: Control) -> ControlArrays:
        """The kernels' view of ``control`` over the coming frame (references, no copies)."""
        table_on = control.table_height is not None
        return ControlArrays(
            gravity=np.asarray(control.gravity, dtype=np.float64),
            point_forces=self._point_forces(control),
            pin_points=control.pin_points,
            pin_start=self._pin_start,
            pin_end=control.pin_targets,
            pin_compliances=control.pin_compliances,
            grasp_points=control.grasp_points,
            grasp_tools=control.grasp_tools,
            grasp_offsets=control.grasp_offsets,
            grasp_compliances=self._grasp_compliances,
            tool_kinds=control.tool_kinds,
            tool_start=self._tool_start,
            tool_end=control.tool_positions,
            tool_rotations=control.tool_rotations,
            tool_radii=control.tool_radii,
            tool_lengths=control.tool_lengths,
            tool_friction=control.tool_friction,
            table_on=table_on,
            table_height=float(control.table_height) if table_on else 0.0,
            table_friction=float(control.table_friction),
        )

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
        cluster volumes and each shell's volume ``C^2 / (2 alpha)``, and the Laplacian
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
        if np.isfinite(self.shell_volume_compliance):
            shells = model.point_shells[model.sphere_centre_points]
            volumes = np.bincount(shells, model.cluster_volumes, model.shell_count)
            totals = np.bincount(shells, model.cluster_volumes * change, model.shell_count)
            energy += 0.5 * float(np.sum(totals**2 / (self.shell_volume_compliance * volumes)))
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
        kernels.sphere_frames(self._body, _state_arrays(state), self._work, self.radius_rule)


def _state_arrays(state: BodyState) -> StateArrays:
    """The kernels' view of ``state`` (references to its arrays)."""
    return StateArrays(
        point_positions=state.point_positions,
        point_velocities=state.point_velocities,
        sphere_quaternions=state.sphere_quaternions,
        sphere_rotations=state.sphere_rotations,
        sphere_radii=state.sphere_radii,
        tool_forces=state.tool_forces,
        tool_torques=state.tool_torques,
    )


def _neighbor_spans(model: BodyModel, positions: np.ndarray) -> np.ndarray:
    """(S,) ``d(c_s) = sum_j |c_j - c_s|`` over each sphere's neighbours, m."""
    centres = positions[model.sphere_centre_points]
    offsets = model.sphere_neighbor_offsets
    owner = np.repeat(np.arange(model.sphere_count), np.diff(offsets))
    lengths = np.linalg.norm(centres[model.sphere_neighbor_indices] - centres[owner], axis=1)
    return np.bincount(owner, weights=lengths, minlength=model.sphere_count)


def _live_prefix(
    live: tuple[int, int, int],
    body: BodyArrays,
    nodes: NodeArrays,
    state: StateArrays,
    control: ControlArrays,
    work: WorkArrays,
) -> tuple[BodyArrays, NodeArrays, StateArrays, ControlArrays, WorkArrays]:
    """The bundles cut to their live prefix: the first ``points`` points, ``links`` links (the
    last link group ends there) and ``slots`` node slots. A cut reserves slots for every node
    it may make and fills them in order, so the kernels skip the unused tail (views, no
    copies; an unused slot has no mass, no link and no neighbour)."""
    points, links, slots = live

    def cut(bundle, names, count):
        return {name: getattr(bundle, name)[:count] for name in names}

    offsets = body.link_part_offsets.copy()
    offsets[-1] = links
    body = body._replace(
        **cut(body, _BODY_POINT_FIELDS, points),
        **cut(body, _BODY_LINK_FIELDS, links),
        link_part_offsets=offsets,
    )
    nodes = nodes._replace(
        **cut(nodes, ("rest_positions",), points), **cut(nodes, _NODE_SLOT_FIELDS, slots)
    )
    state = state._replace(**cut(state, ("point_positions", "point_velocities"), points))
    if control.point_forces.shape[0]:
        control = control._replace(point_forces=control.point_forces[:points])
    work = work._replace(
        **cut(work, _WORK_POINT_FIELDS, points), **cut(work, ("link_work",), links)
    )
    return body, nodes, state, control, work


_BODY_POINT_FIELDS = ("point_inv_masses", "point_masses", "point_radii", "point_shells")
_BODY_LINK_FIELDS = ("link_points", "link_rest_lengths", "link_compliances")
_NODE_SLOT_FIELDS = (
    "node_points",
    "node_active",
    "neighbors",
    "shape",
    "self_shape",
    "rest_gradient",
    "residual_weight",
    "volumes",
    "multipliers",
    "residual_multipliers",
)
_WORK_POINT_FIELDS = (
    "w",
    "x_prev",
    "gradient",
    "contact_tools",
    "contact_normals",
    "contact_depths",
)
