"""The Simulation facade: one organ, its solver, pins, table and instruments (docs/simulation.md).

Owns a BodyModel (static), a BodyState (dynamic) and a Control (inputs), steps the XPBD solver
and skins the surface each frame. Several simulations live side by side in one process; nothing
here is global.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from metacut.errors import SimulationError
from metacut.geometry.regions import Balls, Box, held_fractions
from metacut.model.body import BodyModel, build_body
from metacut.model.control import Control, ToolKind
from metacut.model.material import Material
from metacut.model.organ import Organ
from metacut.model.state import BodyState, rest_state
from metacut.sim.skinning import (
    eval_skin,
    locality_order,
    skin_frame,
    vertex_face_csr,
    vertex_normals,
)
from metacut.sim.xpbd.solver_xpbd import SolverXPBD

#: A point faster than this (m/s) means the state exploded.
SPEED_LIMIT = 50.0

#: A link crossing into a hard pin's region keeps at least this fraction of its compliance
#: (its free part may be short; measured on six organs, docs/deformation.md).
HELD_LINK_FLOOR = 0.5


def _vector(name: str, value: Sequence[float] | np.ndarray) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,) or not np.isfinite(array).all():
        raise SimulationError(f"{name} must be 3 finite numbers, got {value!r}")
    return array


def _rotation(value: Sequence[Sequence[float]] | np.ndarray | None) -> np.ndarray:
    if value is None:
        return np.eye(3)
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3, 3) or not np.isfinite(array).all():
        raise SimulationError(f"rotation must be a finite 3x3 matrix, got shape {array.shape}")
    if not np.allclose(array.T @ array, np.eye(3), atol=1e-6) or np.linalg.det(array) < 0:
        raise SimulationError("rotation must be a proper rotation matrix (R^T R = I, det R = 1)")
    return array


def _positive(name: str, value: float, unit: str, *, allow_zero: bool = False) -> float:
    ok = isinstance(value, (int, float)) and math.isfinite(value)
    ok = ok and (value >= 0.0 if allow_zero else value > 0.0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise SimulationError(f"{name} must be a finite value {bound} {unit}, got {value!r}")
    return float(value)


class Pin:
    """Material points held at targets (rest positions plus an offset that may move)."""

    def __init__(
        self,
        sim: Simulation,
        points: np.ndarray,
        compliance: float,
        region: Box | Balls | None = None,
    ) -> None:
        self._sim = sim
        self.points = points
        self.compliance = compliance
        self.region = region
        self.offset = np.zeros(3)

    def move_by(self, offset: Sequence[float]) -> None:
        """Move the attachment to rest positions + ``offset`` (3,) m (reached over one frame)."""
        self.offset = _vector("pin offset", offset)
        self._sim._rebuild_pins()


class Tool:
    """An instrument: a pose (tip position, frame) and the reaction the organ puts on it."""

    kind: ToolKind

    def __init__(self, sim: Simulation, index: int, radius: float, length: float) -> None:
        self._sim = sim
        self.index = index
        self.radius = radius
        self.length = length

    @property
    def position(self) -> np.ndarray:
        """(3,) tool tip, m."""
        return self._sim.control.tool_positions[self.index].copy()

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) tool frame."""
        return self._sim.control.tool_rotations[self.index].copy()

    def move_to(self, position: Sequence[float], rotation: np.ndarray | None = None) -> None:
        """Target pose for the end of the next step: tip (3,) m, frame (3, 3)."""
        self._sim.control.tool_positions[self.index] = _vector("tool position", position)
        if rotation is not None:
            self._sim.control.tool_rotations[self.index] = _rotation(rotation)

    @property
    def force(self) -> np.ndarray:
        """(3,) N: reaction of the organ on the tool over the last frame (the haptic force)."""
        return self._sim.state.tool_forces[self.index].copy()

    @property
    def torque(self) -> np.ndarray:
        """(3,) N m: reaction torque about the tool tip over the last frame."""
        return self._sim.state.tool_torques[self.index].copy()


class Grasper(Tool):
    """Jaws at the tip: ``close()`` captures the material points between them (within
    ``radius`` of the tip, counting each point's extent) and carries them with the tool."""

    kind = ToolKind.GRASPER

    def __init__(self, sim: Simulation, index: int, radius: float) -> None:
        super().__init__(sim, index, radius, 0.0)
        self.grasped_points = np.zeros(0, dtype=np.int64)
        self._closed = False

    @property
    def is_closed(self) -> bool:
        return self._closed

    def close(self) -> int:
        """Capture the points within reach; returns how many were captured."""
        sim = self._sim
        tip = sim.control.tool_positions[self.index]
        positions = sim.state.point_positions
        reach = np.linalg.norm(positions - tip, axis=1) - sim.model.point_radii
        self.grasped_points = np.flatnonzero(reach < self.radius).astype(np.int64)
        self._closed = True
        sim._rebuild_grasps()
        return int(self.grasped_points.shape[0])

    def open(self) -> None:
        """Release everything held."""
        self.grasped_points = np.zeros(0, dtype=np.int64)
        self._closed = False
        self._sim._rebuild_grasps()


class Probe(Tool):
    """A capsule shaft from the tip along the tool's +y axis that pushes the organ by contact."""

    kind = ToolKind.PROBE


class Simulation:
    """A deformable organ driven by gravity, pins, a table and instruments.

    Args:
        organ: a built organ (``metacut.build_organ``, ``load_organ`` or ``default_organ``).
        material: tissue parameters (default: E = 5 kPa, nu = 0.45, the organ's density).
        gravity: (3,) m/s^2, y up.
        frame_dt: simulated seconds per :meth:`step`.
        substeps, iterations: XPBD substeps per frame and sweeps per substep.
        volume_preservation: volume terms and Pan's radius rule on (False: links only).
        laplacian_weight: strength of the rotation-aware Laplacian-coordinate constraints.
    """

    def __init__(
        self,
        organ: Organ,
        *,
        material: Material | None = None,
        gravity: Sequence[float] = (0.0, -9.81, 0.0),
        frame_dt: float = 1.0 / 60.0,
        substeps: int = 4,
        iterations: int = 2,
        volume_preservation: bool = True,
        laplacian_weight: float = 0.05,
    ) -> None:
        if not isinstance(organ, Organ):
            raise SimulationError(
                f"Simulation needs an Organ (metacut.load_organ / default_organ), got "
                f"{type(organ).__name__}"
            )
        self.organ = organ
        self.material = Material() if material is None else material
        self.frame_dt = _positive("frame_dt", frame_dt, "s")
        self._unpinned_model = build_body(
            organ,
            self.material,
            laplacian_weight=laplacian_weight,
            volume_preservation=volume_preservation,
        )
        self.model: BodyModel = self._unpinned_model
        self.solver = SolverXPBD(
            self.model,
            substeps=substeps,
            iterations=iterations,
            global_volume=volume_preservation,
        )
        self.control = Control(gravity=_vector("gravity", gravity))
        surface = organ.surface
        self._faces = np.ascontiguousarray(surface.faces, dtype=np.int64)
        self._rest_vertices = np.ascontiguousarray(surface.vertices, dtype=np.float64)
        skin_indices = np.ascontiguousarray(organ.skin_sphere_indices, dtype=np.int64)
        skin_weights = np.ascontiguousarray(organ.skin_weights, dtype=np.float64)
        self._rest_centres = np.ascontiguousarray(organ.sphere_centers, dtype=np.float64)
        self._centres = np.empty_like(self._rest_centres)
        self._radius_scale = np.ones(self.model.sphere_count)
        self._sphere_maps = np.empty((self.model.sphere_count, 3, 4))
        self._face_normals = np.empty((surface.face_count, 3))
        normals = np.empty_like(self._rest_vertices)
        vertex_normals(
            self._rest_vertices,
            self._faces,
            *vertex_face_csr(self._faces, surface.vertex_count),
            normals,
        )
        self.state: BodyState = rest_state(self.model, self._rest_vertices, normals)
        self._backup: BodyState = rest_state(self.model, self._rest_vertices, normals)
        # Validates the binding arrays once (per frame they go unchecked to skin_frame).
        np.take(
            self.state.point_positions, self.model.sphere_centre_points, axis=0, out=self._centres
        )
        eval_skin(
            self._rest_vertices,
            skin_indices,
            skin_weights,
            self._rest_centres,
            self._centres,
            self.state.sphere_rotations,
            self._radius_scale,
            self.state.surface_vertices,
            sphere_maps_out=self._sphere_maps,
        )
        self._bind_in_locality_order(skin_indices, skin_weights)
        self.pins: list[Pin] = []
        self.tools: list[Tool] = []
        self.frame = 0
        self.timers: dict[str, float] = {"instruments": 0.0, "solver": 0.0, "skinning": 0.0}

    def _bind_in_locality_order(self, skin_indices: np.ndarray, skin_weights: np.ndarray) -> None:
        """The per-frame skin binding, stored in Morton order of the rest vertices (results
        come out in the surface's own vertex order through ``_vertex_slots``)."""
        slots = locality_order(self._rest_vertices)
        rank = np.empty_like(slots)
        rank[slots] = np.arange(len(slots))
        self._vertex_slots = slots
        self._bound_rest = np.ascontiguousarray(self._rest_vertices[slots])
        self._bound_indices = np.ascontiguousarray(skin_indices[slots])
        self._bound_weights = np.ascontiguousarray(skin_weights[slots])
        faces = self._faces[np.argsort(rank[self._faces].min(axis=1), kind="stable")]
        self._bound_faces = np.ascontiguousarray(faces)
        self._bound_face_offsets, self._bound_face_ids = vertex_face_csr(rank[faces], len(slots))

    # -- set-up ---------------------------------------------------------------------------

    def pin(
        self,
        *,
        region: Box | None = None,
        spheres: Sequence[int] | np.ndarray | None = None,
        points: Sequence[int] | np.ndarray | None = None,
        compliance: float = 0.0,
    ) -> Pin:
        """Hold material points: those whose rest position lies in ``region``, all the points
        of the given ``spheres`` (indices into the organ's spheres), or the given material
        ``points`` (indices into ``point_positions()``). Exactly one of the three.

        A hard pin by region holds the material in it, not only its points: a link from a held
        point to a free one is rigid over the part that lies in the region, so its compliance
        is that of its free part (at least ``HELD_LINK_FLOOR`` of it). Without this the model
        hangs from a soft layer as thick as its point spacing (docs/deformation.md).

        Args:
            region: axis-aligned ``Box`` or union of ``Balls``, m.
            spheres: sphere indices.
            points: material point indices.
            compliance: 0 for a hard pin, else m/N of a soft attachment (1 / stiffness).
        """
        if sum(choice is not None for choice in (region, spheres, points)) != 1:
            raise SimulationError(
                "pin needs exactly one of region=Box(...), spheres=[...] or points=[...]"
            )
        compliance = _positive("pin compliance", compliance, "m/N", allow_zero=True)
        if points is not None:
            points = np.unique(np.asarray(points, dtype=np.int64).ravel())
            if points.size == 0 or points[0] < 0 or points[-1] >= self.model.point_count:
                raise SimulationError(
                    f"pin points must be material point indices in [0, {self.model.point_count}),"
                    f" got {points.size} indices"
                )
        elif spheres is not None:
            chosen = np.asarray(spheres, dtype=np.int64).ravel()
            if chosen.size == 0 or chosen.min() < 0 or chosen.max() >= self.model.sphere_count:
                raise SimulationError(
                    f"pin spheres must be indices in [0, {self.model.sphere_count}), got "
                    f"{chosen.size} indices"
                )
            points = np.flatnonzero(np.isin(self.model.point_spheres, chosen))
        else:
            if not isinstance(region, (Box, Balls)):
                raise SimulationError(
                    f"pin region must be a metacut.Box or metacut.Balls, got "
                    f"{type(region).__name__}"
                )
            points = np.flatnonzero(region.contains(self.model.point_rest_positions))
            if points.size == 0:
                rest = self.model.point_rest_positions
                raise SimulationError(
                    f"pin region {region} holds no material point; the organ's points span "
                    f"{rest.min(axis=0).round(4).tolist()}..{rest.max(axis=0).round(4).tolist()} m"
                )
        pin = Pin(self, points.astype(np.int64), compliance, region)
        self.pins.append(pin)
        self._hold_links()
        self._rebuild_pins()
        return pin

    def set_table(self, height: float, *, friction: float = 0.5) -> None:
        """A horizontal table plane ``y = height`` (m) the organ rests on, with friction."""
        if not (isinstance(height, (int, float)) and math.isfinite(height)):
            raise SimulationError(f"table height must be a finite number of m, got {height!r}")
        self.control.table_height = float(height)
        self.control.table_friction = _positive("table friction", friction, "", allow_zero=True)

    def remove_table(self) -> None:
        self.control.table_height = None

    def add_grasper(
        self, *, jaw_radius: float = 0.01, position: Sequence[float] | None = None
    ) -> Grasper:
        """A grasper with jaws of ``jaw_radius`` m at its tip (placed at ``position`` m)."""
        radius = _positive("jaw_radius", jaw_radius, "m")
        tool = Grasper(self, len(self.tools), radius)
        self._add_tool(tool, position, radius, 0.0, 0.0)
        return tool

    def add_probe(
        self,
        *,
        radius: float = 0.005,
        length: float = 0.1,
        friction: float = 0.3,
        position: Sequence[float] | None = None,
    ) -> Probe:
        """A probe: a capsule of ``radius`` m and ``length`` m from its tip along its +y axis."""
        radius = _positive("probe radius", radius, "m")
        length = _positive("probe length", length, "m", allow_zero=True)
        friction = _positive("probe friction", friction, "", allow_zero=True)
        tool = Probe(self, len(self.tools), radius, length)
        self._add_tool(tool, position, radius, length, friction)
        return tool

    def _add_tool(
        self,
        tool: Tool,
        position: Sequence[float] | None,
        radius: float,
        length: float,
        friction: float,
    ) -> None:
        if position is None:
            rest = self.model.point_rest_positions
            top = rest.max(axis=0)
            position = [
                0.5 * (rest[:, 0].min() + top[0]),
                top[1] + 0.1,
                0.5 * (rest[:, 2].min() + top[2]),
            ]
        control = self.control
        control.tool_kinds = np.append(control.tool_kinds, np.int64(tool.kind))
        control.tool_positions = np.vstack([control.tool_positions, _vector("position", position)])
        control.tool_rotations = np.concatenate([control.tool_rotations, np.eye(3)[None]])
        control.tool_radii = np.append(control.tool_radii, radius)
        control.tool_lengths = np.append(control.tool_lengths, length)
        control.tool_friction = np.append(control.tool_friction, friction)
        self.tools.append(tool)
        self.state.tool_forces = np.zeros((len(self.tools), 3))
        self.state.tool_torques = np.zeros((len(self.tools), 3))
        self.solver.reset()

    def _hold_links(self) -> None:
        """The model with each link that crosses into a hard pin's region as stiff as its free
        part (the solver then runs on it)."""
        base = self._unpinned_model
        rest, links = base.point_rest_positions, base.link_points
        scale = np.ones(base.link_count)
        for pin in self.pins:
            if pin.region is None or pin.compliance > 0.0:
                continue
            held = np.zeros(base.point_count, dtype=bool)
            held[pin.points] = True
            crossing = np.flatnonzero(held[links[:, 0]] != held[links[:, 1]])
            free = 1.0 - held_fractions(
                pin.region, rest[links[crossing, 0]], rest[links[crossing, 1]]
            )
            scale[crossing] = np.minimum(scale[crossing], np.maximum(free, HELD_LINK_FLOOR))
        self.model = replace(base, link_compliances=base.link_compliances * scale)
        self.solver.model = self.model

    def _rebuild_pins(self) -> None:
        rest = self.model.point_rest_positions
        control = self.control
        if self.pins:
            control.pin_points = np.concatenate([p.points for p in self.pins])
            control.pin_targets = np.concatenate([rest[p.points] + p.offset for p in self.pins])
            control.pin_compliances = np.concatenate(
                [np.full(p.points.size, p.compliance) for p in self.pins]
            )
        else:
            control.pin_points = np.zeros(0, dtype=np.int64)
            control.pin_targets = np.zeros((0, 3))
            control.pin_compliances = np.zeros(0)

    def _rebuild_grasps(self) -> None:
        control = self.control
        points, tools, offsets = [], [], []
        for tool in self.tools:
            if isinstance(tool, Grasper) and tool.grasped_points.size:
                tip = control.tool_positions[tool.index]
                frame = control.tool_rotations[tool.index]
                points.append(tool.grasped_points)
                tools.append(np.full(tool.grasped_points.size, tool.index, dtype=np.int64))
                offsets.append((self.state.point_positions[tool.grasped_points] - tip) @ frame)
        control.grasp_points = np.concatenate(points) if points else np.zeros(0, dtype=np.int64)
        control.grasp_tools = np.concatenate(tools) if tools else np.zeros(0, dtype=np.int64)
        control.grasp_offsets = np.concatenate(offsets) if offsets else np.zeros((0, 3))

    # -- stepping -------------------------------------------------------------------------

    def step(self, frames: int = 1) -> None:
        """Advance ``frames`` frames of ``frame_dt`` s each.

        Raises:
            SimulationError: the state went non-finite or exploded; the last good state is kept.
        """
        for _ in range(frames):
            self._step_once()

    def _step_once(self) -> None:
        start = time.perf_counter()
        self._backup.copy_points_from(self.state)
        instruments = time.perf_counter()
        self.solver.step(self.state, self.state, self.control, self.frame_dt)
        problem = self._check()
        solved = time.perf_counter()
        if problem is not None:
            self.state.copy_points_from(self._backup)
            self._skin()
            raise SimulationError(
                f"frame {self.frame + 1} (t = {self.state.time + self.frame_dt:.4f} s): {problem}; "
                "the state of the previous frame is kept. Lower the load or raise substeps "
                "(or the Young's modulus)"
            )
        self._skin()
        done = time.perf_counter()
        self.frame += 1
        self.timers = {
            "instruments": 1e3 * (instruments - start),
            "solver": 1e3 * (solved - instruments),
            "skinning": 1e3 * (done - solved),
        }

    def _skin(self) -> None:
        state = self.state
        skin_frame(
            self._bound_rest,
            self._bound_indices,
            self._bound_weights,
            self._bound_faces,
            self._bound_face_offsets,
            self._bound_face_ids,
            self._rest_centres,
            self.model.sphere_rest_radii,
            state.point_positions,
            self.model.sphere_centre_points,
            state.sphere_rotations,
            state.sphere_radii,
            self._vertex_slots,
            self._centres,
            self._radius_scale,
            self._sphere_maps,
            self._face_normals,
            state.surface_vertices,
            state.surface_normals,
        )

    def _check(self) -> str | None:
        """What went wrong in the new state, or None."""
        model = self.model
        bad_position, bad_velocity, fastest, speed_squared = self.solver.scan(self.state)
        for name, bad in (("position", bad_position), ("velocity", bad_velocity)):
            if bad >= 0:
                return (
                    f"non-finite {name} at material point {bad} (sphere "
                    f"{model.point_spheres[bad]}); {self._worst_constraint()}"
                )
        if speed_squared > SPEED_LIMIT**2:
            return (
                f"material point {fastest} (sphere {model.point_spheres[fastest]}) moves at "
                f"{math.sqrt(speed_squared):.3g} m/s > {SPEED_LIMIT} m/s; "
                f"{self._worst_constraint()}"
            )
        return None

    def _worst_constraint(self) -> str:
        model = self.model
        x = self.state.point_positions
        p, q = model.link_points[:, 0], model.link_points[:, 1]
        with np.errstate(invalid="ignore"):
            ratio = np.linalg.norm(x[p] - x[q], axis=1) / model.link_rest_lengths
        ratio = np.where(np.isfinite(ratio), ratio, np.inf)
        worst = int(np.argmax(np.abs(np.log(np.maximum(ratio, 1e-300)))))
        return (
            f"worst constraint: link {worst} (points {p[worst]}-{q[worst]}) at "
            f"{ratio[worst]:.3g} x its rest length"
        )

    def reset(self) -> None:
        """Back to rest: rest positions, zero velocity, graspers open, pins at rest; tools stay."""
        for tool in self.tools:
            if isinstance(tool, Grasper):
                tool.grasped_points = np.zeros(0, dtype=np.int64)
                tool._closed = False
        for pin in self.pins:
            pin.offset = np.zeros(3)
        self._rebuild_pins()
        self._rebuild_grasps()
        rest = rest_state(self.model, self._rest_vertices, self.state.surface_normals)
        self.state.copy_points_from(rest)
        self.state.time = 0.0
        self.state.tool_forces[:] = 0.0
        self.state.tool_torques[:] = 0.0
        self.solver.reset()
        self.frame = 0
        self._skin()

    def set_point_positions(
        self, positions: np.ndarray, velocities: np.ndarray | None = None
    ) -> None:
        """Overwrite the material points' positions (P, 3) m and velocities (P, 3) m/s."""
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape != self.state.point_positions.shape or not np.isfinite(positions).all():
            raise SimulationError(
                f"positions must be finite with shape {self.state.point_positions.shape}"
            )
        self.state.point_positions[:] = positions
        if velocities is not None:
            velocities = np.asarray(velocities, dtype=np.float64)
            if velocities.shape != positions.shape or not np.isfinite(velocities).all():
                raise SimulationError(f"velocities must be finite with shape {positions.shape}")
            self.state.point_velocities[:] = velocities
        self.solver.update_frames(self.state)
        self._skin()

    # -- read-out -------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self.state.time

    def surface_vertices(self) -> np.ndarray:
        """(V, 3) float64 skinned surface, m (a copy)."""
        return self.state.surface_vertices.copy()

    def surface_normals(self) -> np.ndarray:
        """(V, 3) float64 unit vertex normals (a copy)."""
        return self.state.surface_normals.copy()

    def surface_faces(self) -> np.ndarray:
        """(F, 3) int64 triangles of the surface."""
        return self._faces

    def sphere_centers(self) -> np.ndarray:
        """(S, 3) float64 sphere centres, m."""
        return self.state.point_positions[self.model.sphere_centre_points].copy()

    def sphere_radii(self) -> np.ndarray:
        """(S,) float64 current radii, m."""
        return self.state.sphere_radii.copy()

    def point_positions(self) -> np.ndarray:
        """(P, 3) float64 material points (centres and extent points), m."""
        return self.state.point_positions.copy()

    def link_pairs(self) -> np.ndarray:
        """(L, 2) int64 material-point links."""
        return self.model.link_points

    def kinetic_energy(self) -> float:
        """J."""
        v = self.state.point_velocities
        return float(0.5 * np.einsum("i,ij,ij->", self.model.point_masses, v, v))

    def linear_momentum(self) -> np.ndarray:
        """(3,) kg m/s."""
        return self.model.point_masses @ self.state.point_velocities

    def angular_momentum(self) -> np.ndarray:
        """(3,) kg m^2/s about the origin."""
        x = self.state.point_positions
        v = self.state.point_velocities
        return np.cross(x, v * self.model.point_masses[:, None]).sum(axis=0)

    def surface_volume(self) -> float:
        """Volume enclosed by the skinned surface, m^3 (divergence theorem)."""
        v = self.state.surface_vertices
        f = self._faces
        return float(np.einsum("ij,ij->", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])) / 6.0)
