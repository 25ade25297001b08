"""The Simulation facade: one organ, its solver, pins, table and instruments (docs/simulation.md).

Owns a BodyModel (static), a BodyState (dynamic) and a Control (inputs), steps the XPBD solver
and skins the surface each frame. Several simulations live side by side in one process; nothing
here is global.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Generator, Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np

from metacut.errors import SimulationError
from metacut.geometry.regions import REGION_TYPES, Region, SurfaceSpot, held_material_stages
from metacut.geometry.skin_binding import bind_skin
from metacut.geometry.surface_cut import SurfaceCutError
from metacut.geometry.surface_query import SurfaceQuery
from metacut.geometry.swept_surface import SweptSurface
from metacut.io.surface_mesh import SurfaceMesh, enclosed_volume
from metacut.model.body import BodyModel, build_body
from metacut.model.control import Control, ToolKind
from metacut.model.material import Material
from metacut.model.organ import Organ
from metacut.model.pin_hold import Hold, attachment_compliances, points_hold, region_hold
from metacut.model.state import BodyState, rest_state
from metacut.scalpel import (
    TOUGHNESS,
    FinishUndo,
    Stroke,
    begin_stroke,
    blade_polyline,
    end_stroke_stages,
    finish_undo,
    renew_if_full,
    undo_finish,
    warm_up_cutting,
)
from metacut.sim.cutting.cutter import Cutter
from metacut.sim.cutting.finish import Finished, cut_link_mask, finished_points
from metacut.sim.cutting.node_region import NodeRegion
from metacut.sim.cutting.pieces import Piece, body_pieces, with_surfaces
from metacut.sim.cutting.skin_cut import SkinCut, cut_organ_surface
from metacut.sim.skinning import (
    eval_skin,
    locality_order,
    skin_frame,
    vertex_face_csr,
    vertex_normals,
)
from metacut.sim.skinning.pin_skin import hold_skin
from metacut.sim.skinning.surface_load import surface_load_matrices
from metacut.sim.xpbd.solver_xpbd import SolverXPBD

#: A point faster than this (m/s) means the state exploded.
SPEED_LIMIT = 50.0

#: Frames of pre-stabilisation after a stroke's finish puts the cut organ in place: the new
#: spheres' links start where the torn node field left them, and come to their constraints
#: without a kick (``SolverXPBD.settle``).
SETTLE_FRAMES = 1


def _vector(name: str, value: Sequence[float] | np.ndarray) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        array = None
    if array is None or array.shape != (3,) or not np.isfinite(array).all():
        # the message is made only on failure (an array's repr costs ~1 ms a frame)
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


def _indices(name: str, values: Sequence[int] | np.ndarray, count: int, what: str) -> np.ndarray:
    array = np.asarray(values)
    if array.size == 0 or not np.issubdtype(array.dtype, np.integer):
        raise SimulationError(
            f"{name} must be {what} indices in [0, {count}), got {array.size} values of type "
            f"{array.dtype}"
        )
    array = array.astype(np.int64).ravel()
    if array.min() < 0 or array.max() >= count:
        raise SimulationError(
            f"{name} must be {what} indices in [0, {count}), got {array.size} indices "
            f"from {array.min()} to {array.max()}"
        )
    return array


def _region(value: object, what: str) -> Region:
    if not isinstance(value, REGION_TYPES):
        raise SimulationError(
            f"{what} region must be a metacut.Box, metacut.Balls or metacut.SurfaceSpot, got "
            f"{type(value).__name__}"
        )
    return value  # type: ignore[return-value]


class Pin:
    """Material held where it lies at rest, plus an offset that may move.

    Attributes:
        hold: the attachments (``metacut.model.pin_hold.Hold``): points, stiffness, mass.
        compliance: m/N of the pin as a whole (0: hard).
        region: the region it holds, or None for a pin by spheres or points.
        offset: (3,) m added to the rest positions of what it holds.
    """

    def __init__(
        self, sim: Simulation, hold: Hold, compliance: float, region: Region | None
    ) -> None:
        self._sim = sim
        self.hold = hold
        self.compliance = compliance
        self.region = region
        self.offset = np.zeros(3)

    @property
    def points(self) -> np.ndarray:
        """(K,) int64 the material points it attaches."""
        return self.hold.points

    @property
    def holds_surface(self) -> bool:
        """A hard pin by region also holds the surface vertices in its region, exactly."""
        return self.region is not None and self.compliance == 0.0

    def move_by(self, offset: Sequence[float]) -> None:
        """Move the attachment to rest positions + ``offset`` (3,) m (reached over one frame)."""
        self.offset = _vector("pin offset", offset)
        self._sim._rebuild_pins()


class Load:
    """A dead load: ``force`` (3,) N, constant in the world frame, spread over a region.

    Attributes:
        region: where it acts.
        points: (Q,) int64 the material points that carry it.
        matrices: (Q, 3, 3) float64: the force on ``points[q]`` is ``matrices[q] @ force``.
    """

    def __init__(
        self,
        sim: Simulation,
        region: Region,
        points: np.ndarray,
        matrices: np.ndarray,
        force: np.ndarray,
    ) -> None:
        self._sim = sim
        self.region = region
        self.points = points
        self.matrices = matrices
        self._force = force

    @property
    def force(self) -> np.ndarray:
        """(3,) N (a copy)."""
        return self._force.copy()

    @force.setter
    def force(self, value: Sequence[float]) -> None:
        """Change the force from the next frame on."""
        self._force = _vector("load force", value)
        self._sim._rebuild_loads()

    def remove(self) -> None:
        """Take the load off from the next frame on."""
        self._sim._remove_load(self)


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


class Scalpel(Tool):
    """A straight blade of ``length`` m from the tip along the tool's +y; its edge faces -z.

    ``press()`` starts a stroke (tissue the blade passes through from then on separates),
    ``lift()`` ends it. ``force`` is the cutting resistance: ``toughness x depth`` (J/m^2 x m
    of blade inside the tissue) against the blade's motion, over the last frame (the tissue is
    not yet pushed back by it).
    """

    kind = ToolKind.SCALPEL

    def __init__(self, sim: Simulation, index: int, length: float, toughness: float) -> None:
        super().__init__(sim, index, 0.0, length)
        self.toughness = toughness
        self._pressed = False
        self.strokes = 0

    @property
    def is_pressed(self) -> bool:
        return self._pressed

    def press(self) -> None:
        """Start a stroke at the blade's current pose."""
        if self._pressed:
            return
        self._sim._begin_stroke(self)
        self._pressed = True

    def lift(self, wait: bool = True) -> None:
        """End the stroke: its nodes turn back into spheres (the cut organ).

        Args:
            wait: finish now (the cut organ is in place on return). False hands the finish to
                the coming frames, a stage each (``Simulation.finishing`` until it is in
                place), so that no frame stalls for the whole of it; pressing again, a new
                instrument, pin or load, ``pieces()`` or ``reset()`` completes it first.
        """
        if not self._pressed:
            return
        self._pressed = False
        self._sim._end_stroke(self, wait)
        self.strokes += 1

    def blade(self) -> np.ndarray:
        """(BLADE_SEGMENTS + 1, 3) blade samples in the world at its target pose, m."""
        control = self._sim.control
        return blade_polyline(
            control.tool_positions[self.index], control.tool_rotations[self.index], self.length
        )


@dataclass(frozen=True, eq=False)
class _PreparedOrgan:
    """An organ's body (point links across its cuts off), swept surface and solver."""

    model: BodyModel
    cut_sweep: SweptSurface | None
    solver: SolverXPBD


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
        node_spacing: lattice spacing of the meshfree nodes a scalpel makes, m.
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
        node_spacing: float = 0.005,
    ) -> None:
        if not isinstance(organ, Organ):
            raise SimulationError(
                f"Simulation needs an Organ (metacut.load_organ / default_organ), got "
                f"{type(organ).__name__}"
            )
        self.material = Material() if material is None else material
        self.frame_dt = _positive("frame_dt", frame_dt, "s")
        self.node_spacing = _positive("node_spacing", node_spacing, "m")
        self._settings = {
            "laplacian_weight": laplacian_weight,
            "volume_preservation": volume_preservation,
            "substeps": substeps,
            "iterations": iterations,
        }
        self.control = Control(gravity=_vector("gravity", gravity))
        self.pins: list[Pin] = []
        self.loads: list[Load] = []
        self.tools: list[Tool] = []
        self.frame = 0
        self.load_work = 0.0
        self.timers: dict[str, float] = {
            "instruments": 0.0,
            "solver": 0.0,
            "skinning": 0.0,
            "finishing": 0.0,
        }
        self._cutter: Cutter | None = None
        self._stroke: Stroke | None = None
        # a stroke whose finish lift(wait=False) handed to the coming frames, and its stages
        self._finishing: tuple[Stroke, Iterator[None], FinishUndo] | None = None
        self._surface_query: SurfaceQuery | None = None  # of the rest surface; see _queries
        self.surface_cut_failures = 0
        self.surface_cut_seconds: list[float] = []  # per stroke, its surface cut at the finish
        self.stroke_seconds: list[float] = []
        self.stroke_peak_nodes: list[int] = []
        # held material per pinned region, reused when a cut leaves its spheres as they were
        self._held_cache: dict = {}
        self._load_organ(organ)
        normals = self.state.surface_normals
        self._backup: BodyState = rest_state(self.model, self._rest_vertices, normals)

    def _prepare_organ(self, organ: Organ) -> _PreparedOrgan:
        """The body and solver of ``organ`` (rest data only; nothing of this simulation
        changes), with the point links that cross its cuts switched off."""
        stages = self._prepare_stages(organ)
        while True:
            try:
                next(stages)
            except StopIteration as done:
                return done.value

    def _prepare_stages(self, organ: Organ) -> Generator[None, None, _PreparedOrgan]:
        """:meth:`_prepare_organ` in stages: the body; its cut links and the solver."""
        settings = self._settings
        model = build_body(
            organ,
            self.material,
            laplacian_weight=settings["laplacian_weight"],
            volume_preservation=settings["volume_preservation"],
        )
        yield
        cut_sweep = None
        if len(organ.cut_triangles):
            cut_sweep = SweptSurface()
            cut_sweep.append_triangles(organ.cut_triangles, 0)
            model.link_compliances[cut_link_mask(model, cut_sweep.segments_cross)] = np.inf
        solver = SolverXPBD(
            model,
            substeps=settings["substeps"],
            iterations=settings["iterations"],
            global_volume=settings["volume_preservation"],
        )
        return _PreparedOrgan(model, cut_sweep, solver)

    def _load_organ(self, organ: Organ, prepared: _PreparedOrgan | None = None) -> None:
        """Model, solver, rest state and skin binding of ``organ`` (``prepared`` by
        :meth:`_prepare_organ` beforehand, or now)."""
        if prepared is None:
            prepared = self._prepare_organ(organ)
        surface = organ.surface
        if self._surface_query is not None and surface is not self.organ.surface:
            # a cut changed the surface: its inside queries are for the new one
            self._surface_query = SurfaceQuery(surface.vertices, surface.faces)
        self.organ = organ
        self._free_model = prepared.model
        self._cut_sweep: SweptSurface | None = prepared.cut_sweep
        self.model: BodyModel = self._free_model
        self.solver = prepared.solver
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

    def _bind_in_locality_order(self, skin_indices: np.ndarray, skin_weights: np.ndarray) -> None:
        """The per-frame skin binding, stored in Morton order of the rest vertices (results
        come out in the surface's own vertex order through ``_vertex_slots``)."""
        slots = locality_order(self._rest_vertices)
        rank = np.empty_like(slots)
        rank[slots] = np.arange(len(slots))
        self._vertex_slots = slots
        self._bound_rest = np.ascontiguousarray(self._rest_vertices[slots])
        self._free_indices = np.ascontiguousarray(skin_indices[slots])
        self._free_weights = np.ascontiguousarray(skin_weights[slots])
        self._bound_indices = self._free_indices
        self._bound_weights = self._free_weights
        self._skin_pins: list[Pin] = []
        faces = self._faces[np.argsort(rank[self._faces].min(axis=1), kind="stable")]
        self._bound_faces = np.ascontiguousarray(faces)
        self._bound_face_offsets, self._bound_face_ids = vertex_face_csr(rank[faces], len(slots))

    # -- set-up ---------------------------------------------------------------------------

    def pin(
        self,
        *,
        region: Region | None = None,
        spheres: Sequence[int] | np.ndarray | None = None,
        points: Sequence[int] | np.ndarray | None = None,
        compliance: float = 0.0,
    ) -> Pin:
        """Hold material where it lies at rest: the material in ``region``, all the points of
        the given ``spheres`` (indices into the organ's spheres), or the given material
        ``points`` (indices into ``point_positions()``). Exactly one of the three.

        A hard pin by region holds all the material in it: every point inside exactly, the
        free points of spheres whose material reaches into it through that held material
        (``metacut.model.pin_hold``), the links crossing into it over their held part, and
        every surface vertex inside exactly; the body acts as clamped at the region's boundary
        (docs/deformation.md, "Pins hold material").

        Args:
            region: ``Box``, ``Balls`` or ``SurfaceSpot``, m.
            spheres: sphere indices.
            points: material point indices.
            compliance: 0 for a hard pin, else the pin's compliance as a whole, m/N: pulled by
                a force F it gives way by about F * compliance.
        """
        self._settle()
        if sum(choice is not None for choice in (region, spheres, points)) != 1:
            raise SimulationError(
                "pin needs exactly one of region=Box(...)/Balls(...)/SurfaceSpot(...), "
                "spheres=[...] or points=[...]"
            )
        compliance = _positive("pin compliance", compliance, "m/N", allow_zero=True)
        if points is not None:
            points = _indices("pin points", points, self.model.point_count, "material point")
            hold = points_hold(self.model, np.unique(points))
        elif spheres is not None:
            chosen = _indices("pin spheres", spheres, self.model.sphere_count, "sphere")
            hold = points_hold(
                self.model, np.flatnonzero(np.isin(self.model.point_spheres, chosen))
            )
        else:
            region = _region(region, "pin")
            hold = region_hold(self.model, region, self._held_cache)
            if hold.count == 0:
                rest = self.model.point_rest_positions
                raise SimulationError(
                    f"pin region {region} holds no material; the organ's points span "
                    f"{rest.min(axis=0).round(4).tolist()}..{rest.max(axis=0).round(4).tolist()} m"
                )
        pin = Pin(self, hold, compliance, region)
        self.pins.append(pin)
        if pin.holds_surface:
            self._hold_links()
            self._rebuild_skin_holds()
        self._rebuild_pins()
        if pin.holds_surface:
            self._skin()
        return pin

    def add_load(self, *, region: Region, force: Sequence[float]) -> Load:
        """A dead load of ``force`` (3,) N, constant in the world frame, on ``region``.

        On a ``SurfaceSpot`` it is a traction: spread over the spot's surface vertices by area
        and carried to the material points through the skinning (the virtual work of the skin
        at rest; ``metacut.sim.skinning.surface_load``). On a ``Box`` or ``Balls`` it is a body
        force, spread by mass over the material points whose rest position lies inside. Change
        it with ``load.force = ...`` or take it off with ``load.remove()``; either acts from
        the next frame on. Its work so far is ``Simulation.load_work`` (J).

        Raises:
            SimulationError: the force is not 3 finite numbers, or the region holds no surface
                vertex (spot) or no material point (box, balls).
        """
        self._settle()
        region = _region(region, "load")
        force = _vector("load force", force)
        if isinstance(region, SurfaceSpot):
            points, matrices = self._spot_load(region)
        else:
            points = np.flatnonzero(region.contains(self.model.point_rest_positions))
            if points.size == 0:
                raise SimulationError(
                    f"load region {region} holds no material point; enlarge it, or use a "
                    "metacut.SurfaceSpot for a load on the surface"
                )
            masses = self.model.point_masses[points]
            matrices = (masses / masses.sum())[:, None, None] * np.eye(3)
        load = Load(self, region, points.astype(np.int64), matrices, force)
        self.loads.append(load)
        self._rebuild_loads()
        return load

    def _spot_load(self, spot: SurfaceSpot) -> tuple[np.ndarray, np.ndarray]:
        """The point forces of a unit traction on a spot's surface vertices (by area)."""
        vertices = np.flatnonzero(spot.contains(self._rest_vertices))
        if vertices.size == 0:
            distance = np.linalg.norm(self._rest_vertices - spot.center, axis=1).min()
            raise SimulationError(
                f"load region {spot} holds no surface vertex (the nearest is {distance:.4g} m "
                "away); pick the spot's centre on the surface or enlarge its radius"
            )
        surface = self.organ.surface
        # A third of the area of the triangles around each vertex, m^2.
        areas = np.bincount(
            self._faces.ravel(),
            weights=np.repeat(surface.face_areas() / 3.0, 3),
            minlength=surface.vertex_count,
        )[vertices]
        return surface_load_matrices(
            self.model,
            self._rest_vertices[vertices],
            np.ascontiguousarray(self.organ.skin_sphere_indices[vertices], dtype=np.int64),
            np.ascontiguousarray(self.organ.skin_weights[vertices], dtype=np.float64),
            areas / areas.sum(),
            radius_rule=self.solver.radius_rule,
        )

    def _remove_load(self, load: Load) -> None:
        if load not in self.loads:
            raise SimulationError("this load was already removed")
        self.loads.remove(load)
        self._rebuild_loads()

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

    def add_scalpel(
        self,
        *,
        length: float = 0.03,
        toughness: float = TOUGHNESS,
        position: Sequence[float] | None = None,
    ) -> Scalpel:
        """A scalpel: a straight blade of ``length`` m from its tip along the tool's +y axis,
        edge toward -z. ``press()`` / ``lift()`` start and end a stroke; ``toughness`` (J/m^2)
        sets the cutting resistance ``toughness x depth`` it feels (docs/cutting.md)."""
        length = _positive("scalpel length", length, "m")
        toughness = _positive("scalpel toughness", toughness, "J/m^2", allow_zero=True)
        warm_up_cutting()
        self._queries()  # built now: a stroke's finish needs them
        tool = Scalpel(self, len(self.tools), length, toughness)
        self._add_tool(tool, position, 0.0, length, 0.0)
        return tool

    def _add_tool(
        self,
        tool: Tool,
        position: Sequence[float] | None,
        radius: float,
        length: float,
        friction: float,
    ) -> None:
        self._settle()  # a pending finish first: undone, it would drop the tool's arrays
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
        """The model with the links crossing into hard region pins stiffened over their held
        part (``Hold.link_scales``); the solver runs on it."""
        scale = np.ones(self._free_model.link_count)
        for pin in self.pins:
            if pin.holds_surface:
                scale = np.minimum(scale, pin.hold.link_scales)
        self.model = replace(
            self._free_model, link_compliances=self._free_model.link_compliances * scale
        )
        self.solver.model = self.model

    def _rebuild_pins(self) -> None:
        rest = self.model.point_rest_positions
        control = self.control
        if self.pins:
            control.pin_points = np.concatenate([p.points for p in self.pins])
            control.pin_targets = np.concatenate([rest[p.points] + p.offset for p in self.pins])
            control.pin_compliances = np.concatenate(
                [attachment_compliances(p.hold, p.compliance) for p in self.pins]
            )
        else:
            control.pin_points = np.zeros(0, dtype=np.int64)
            control.pin_targets = np.zeros((0, 3))
            control.pin_compliances = np.zeros(0)
        spheres = self.model.sphere_count
        for bone, pin in enumerate(self._skin_pins):
            self._sphere_maps[spheres + bone, :, 3] = pin.offset

    def _rebuild_skin_holds(self) -> None:
        """The skin binding with the surface in and near hard region pins following them
        (``metacut.sim.skinning.pin_skin``): each such pin is one more row ("bone") of the
        displacement maps after the spheres', ``A = 0``, ``b = offset`` (written by
        :meth:`_rebuild_pins`)."""
        spheres = self.model.sphere_count
        self._skin_pins = [pin for pin in self.pins if pin.holds_surface]
        self._bound_indices, self._bound_weights = hold_skin(
            self._free_indices,
            self._free_weights,
            self._bound_rest,
            self.model.sphere_rest_radii,
            [pin.region for pin in self._skin_pins],
            spheres,
        )
        self._sphere_maps = np.zeros((spheres + len(self._skin_pins), 3, 4))

    def _rebuild_loads(self) -> None:
        """Sum the loads into the control's (P, 3) point forces ((0, 3) when there are none)."""
        if not self.loads:
            self.control.point_forces = np.zeros((0, 3))
            return
        forces = np.zeros((self.model.point_count, 3))
        for load in self.loads:
            np.add.at(forces, load.points, load.matrices @ load._force)
        self.control.point_forces = forces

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

    # -- cutting --------------------------------------------------------------------------

    def _begin_stroke(self, scalpel: Scalpel) -> None:
        self._settle()
        if self._stroke is not None:
            raise SimulationError(
                "another scalpel stroke is running; lift() that scalpel before pressing this one"
            )
        self._stroke = begin_stroke(self, scalpel)

    def _use_stroke_model(self, stroke: Stroke) -> None:
        """Run on the stroke's model: the same body with node slots reserved after it."""
        old_solver = self.solver
        self._free_model = stroke.free_model
        self.model = stroke.model
        self.solver = SolverXPBD(
            self.model,
            substeps=self._settings["substeps"],
            iterations=self._settings["iterations"],
            global_volume=self._settings["volume_preservation"],
        )
        self.solver.carry_poses(old_solver)
        self.solver.use_nodes(stroke.region)
        extra = stroke.region.capacity
        state = self.state
        state.point_positions = np.concatenate([state.point_positions, np.zeros((extra, 3))])
        state.point_velocities = np.concatenate([state.point_velocities, np.zeros((extra, 3))])
        self._backup = rest_state(self.model, self._rest_vertices, state.surface_normals)
        self._rebuild_loads()

    def _end_stroke(self, scalpel: Scalpel, wait: bool = True) -> None:
        stroke = self._stroke
        if stroke is None or stroke.scalpel is not scalpel:
            return
        undo = finish_undo(self, stroke)
        self._stroke = None
        self.stroke_peak_nodes.append(stroke.peak_nodes)
        self.state.tool_forces[scalpel.index] = 0.0
        stages = end_stroke_stages(self, stroke)
        self._finishing = (stroke, stages, undo)
        self.stroke_seconds.append(0.0)
        if wait:
            self._settle()
        else:
            self._finish_stage()

    @property
    def finishing(self) -> bool:
        """Whether a stroke's finish is still running over the coming frames
        (``Scalpel.lift(wait=False)``)."""
        return self._finishing is not None

    def _finish_stage(self) -> None:
        """Run the next stage of the pending finish (its seconds add to the stroke's).

        Raises:
            SimulationError: the stage failed (its cause chained); the simulation is back as
                it was when the blade lifted, the stroke still open.
        """
        if self._finishing is None:
            return
        stroke, stages, undo = self._finishing
        seconds = self.stroke_seconds  # an undo puts back the list of before the lift
        start = time.perf_counter()
        try:
            next(stages)
        except StopIteration:
            self._finishing = None
        except Exception as error:
            undo_finish(self, undo)
            raise SimulationError(
                f"finishing stroke {stroke.number} failed ({type(error).__name__}: {error}); "
                "the simulation is back as it was when the blade lifted, with the stroke still "
                "open and the scalpel pressed (frames stepped since are undone). Lift it again "
                "to retry the finish, or move the blade on"
            ) from error
        finally:
            seconds[-1] += time.perf_counter() - start

    def _settle(self) -> None:
        """Complete a pending finish now."""
        while self._finishing is not None:
            self._finish_stage()

    def _continue_stages(self, finished: Finished, region: NodeRegion) -> Iterator[None]:
        """Go on with the cut organ, in stages: its body and solver; each region pin's held
        material, then their holds; the swap, with the nodes' positions and velocities at that
        moment."""
        prepared = yield from self._prepare_stages(finished.organ)
        yield
        model = prepared.model
        for pin in self.pins:
            if pin.region is not None:  # the held material first, into the cache
                centres = model.point_rest_positions[model.sphere_centre_points]
                yield from held_material_stages(
                    pin.region, centres, model.sphere_rest_radii, self._held_cache
                )
                yield
        holds = [
            None
            if pin.region is None
            else region_hold(prepared.model, pin.region, self._held_cache)
            for pin in self.pins
        ]
        yield
        state = self.state
        positions, velocities = finished_points(
            region, finished, state.point_positions, state.point_velocities, state.sphere_rotations
        )
        self._continue_with(finished, prepared, holds, positions, velocities)

    def _continue_with(
        self,
        finished: Finished,
        prepared: _PreparedOrgan,
        holds: list[Hold | None],
        positions: np.ndarray,
        velocities: np.ndarray,
    ) -> None:
        """Go on with the cut organ: new model, solver and skin; the same time, tools, pins
        and loads; point positions and velocities (the new sphere order's, (5 S, 3))."""
        old_solver = self.solver
        time_now = self.state.time
        forces = self.state.tool_forces
        torques = self.state.tool_torques
        survivors = finished.survivors
        old_spheres = self.model.point_spheres
        self._load_organ(finished.organ, prepared)
        self.solver.carry_poses(old_solver)
        state = self.state
        order = self.model.sphere_points.ravel()
        state.point_positions[order] = positions
        state.point_velocities[order] = velocities
        state.time = time_now
        state.tool_forces = forces
        state.tool_torques = torques
        self.solver.update_frames(state)
        self._backup = rest_state(self.model, self._rest_vertices, state.surface_normals)
        for pin, hold in zip(self.pins, holds, strict=True):
            if hold is not None:
                pin.hold = hold
            else:
                spheres = old_spheres[pin.hold.points]
                held = survivors[spheres[spheres >= 0]]
                pin.hold = points_hold(
                    self.model, np.unique(self.model.sphere_points[held[held >= 0]].ravel())
                )
        if any(pin.holds_surface for pin in self.pins):
            self._hold_links()
        self._rebuild_skin_holds()
        self._rebuild_pins()
        for tool in self.tools:
            if isinstance(tool, Grasper) and tool.is_closed:
                # The jaws hold what lies between them in the cut organ (positions carried
                # over, so nothing jumps).
                tool.close()
        self._rebuild_grasps()
        for load in self.loads:
            if isinstance(load.region, SurfaceSpot):
                load.points, load.matrices = self._spot_load(load.region)
            else:
                points = np.flatnonzero(load.region.contains(self.model.point_rest_positions))
                masses = self.model.point_masses[points]
                load.points = points.astype(np.int64)
                load.matrices = (masses / masses.sum())[:, None, None] * np.eye(3)
        self._rebuild_loads()
        before = state.point_positions.copy()
        self.solver.settle(state, self.control, self.frame_dt, SETTLE_FRAMES)
        problem = self._check()
        moved = np.linalg.norm(state.point_positions - before, axis=1).max(initial=0.0)
        size = float(np.ptp(self.model.point_rest_positions, axis=0).max())
        if problem is None and not moved <= size:
            problem = f"a point moved {moved:.3g} m, more than the organ's size ({size:.3g} m)"
        if problem is not None:
            # the settle of stroke 291 of bench/cut_soak.py once left every point near 1e41 m
            # at small speeds, caught only a frame later
            raise SimulationError(f"the cut organ did not settle: {problem}")
        self._skin()

    def _queries(self) -> SurfaceQuery:
        """Inside and distance queries of the rest surface (built on first use)."""
        if self._surface_query is None:
            self._surface_query = SurfaceQuery(self._rest_vertices, self._faces)
        return self._surface_query

    def _rebind_vertices(
        self, organ: Organ, positions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Skin binding of (M, 3) rest binding positions to ``organ``'s spheres that they see,
        neither through the surface nor across a swept surface."""
        cutter = self._cutter
        return bind_skin(
            positions,
            organ.sphere_centers,
            organ.sphere_radii,
            self._queries(),
            max_spheres=organ.skin_sphere_indices.shape[1],
            blocked=None if cutter is None else cutter.crosses,
        )

    def _open_surface(self, surface: SurfaceMesh, polylines: np.ndarray) -> SkinCut | None:
        """``surface`` opened along a stroke's rest ``polylines`` and closed by cut faces
        (``skin_cut.cut_organ_surface``). A cut the surface code cannot make consistent
        leaves the surface as it is, with a warning (the volume is cut all the same)."""
        start = time.perf_counter()
        try:
            return cut_organ_surface(surface, polylines, self.node_spacing, self._queries())
        except SurfaceCutError as error:
            self.surface_cut_failures += 1
            warnings.warn(
                f"the skin was not opened along this stroke ({error}); the volume is cut, "
                "the surface stays closed over the cut",
                RuntimeWarning,
                stacklevel=2,
            )
            return None
        finally:
            self.surface_cut_seconds.append(time.perf_counter() - start)

    def pieces(self) -> list[Piece]:
        """The connected pieces of the organ (``metacut.sim.cutting.pieces.Piece``): the
        spheres and, during a stroke, the node slots of each, its mass and rest volume (mass
        over density), largest first."""
        self._settle()
        stroke = self._stroke
        if stroke is None:
            pieces = body_pieces(self._free_model)
        else:
            region = stroke.region
            pieces = body_pieces(self._free_model, region.node_points, region.neighbors)
        return with_surfaces(
            pieces,
            self._free_model.sphere_count,
            self.organ.surface,
            self.state.surface_vertices,
            self.organ.skin_sphere_indices,
            self.organ.skin_weights,
        )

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
        finishing = self._finishing
        self._finish_stage()
        # the stroke whose finish is still running: its nodes move, no tissue is cut
        region = finishing[0].region if finishing and self._finishing else None
        begun = time.perf_counter()
        self._backup.copy_points_from(self.state)
        stroke = self._stroke
        if stroke is not None:
            try:
                stroke.frame(self)
            except SimulationError:
                self.state.copy_points_from(self._backup)
                raise
            self.solver.refresh()
        instruments = time.perf_counter()
        self.solver.step(self.state, self.state, self.control, self.frame_dt)
        if stroke is not None:
            stroke.region.follow(self.state.point_positions)
            self.state.tool_forces[stroke.scalpel.index] = stroke.force
        elif region is not None:
            region.follow(self.state.point_positions)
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
        forces = self.control.point_forces
        if forces.shape[0]:
            moved = self.state.point_positions - self._backup.point_positions
            self.load_work += float(np.einsum("ij,ij->", forces, moved))
        self.frame += 1
        renewed = stroke is not None and renew_if_full(self, stroke)
        renewing = time.perf_counter() - done if renewed else 0.0
        self.timers = {
            "instruments": 1e3 * (instruments - begun + renewing),
            "solver": 1e3 * (solved - instruments),
            "skinning": 1e3 * (done - solved),
            "finishing": 1e3 * (begun - start),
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
        """The most stretched or compressed live link (switched-off and unused slots, of
        infinite compliance, left out)."""
        model = self.model
        x = self.state.point_positions
        live = np.flatnonzero(np.isfinite(model.link_compliances) & (model.link_rest_lengths > 0))
        if live.size == 0:
            return "no live link"
        p, q = model.link_points[live, 0], model.link_points[live, 1]
        with np.errstate(invalid="ignore"):
            ratio = np.linalg.norm(x[p] - x[q], axis=1) / model.link_rest_lengths[live]
        ratio = np.where(np.isfinite(ratio), ratio, np.inf)
        at = int(np.argmax(np.abs(np.log(np.maximum(ratio, 1e-300)))))
        return (
            f"worst constraint: link {live[at]} (points {p[at]}-{q[at]}) at "
            f"{ratio[at]:.3g} x its rest length"
        )

    def reset(self) -> None:
        """Back to rest: rest positions, zero velocity, graspers open, pins at rest; tools stay."""
        self._settle()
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
        self.load_work = 0.0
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

    def surface_face_materials(self) -> np.ndarray:
        """(F,) int64 material of each face: ``CAPSULE`` (0, the organ's skin) or ``CUT_FACE``
        (1, made by a cut); see ``metacut.io.surface_mesh``."""
        return self.organ.surface.materials()

    def surface_corner_uvs(self) -> np.ndarray | None:
        """(F, 3, 2) float64 UV per face corner (capsule faces into the organ's texture, cut
        faces into :meth:`surface_textures`' second image), or None."""
        return self.organ.surface.corner_uvs

    def surface_textures(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The capsule image and the cut faces' image ((H, W, 3) uint8 each, or None)."""
        return self.organ.surface.texture, self.organ.surface.cut_texture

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

    def energy(self) -> dict[str, float]:
        """The energy balance so far, J: ``kinetic``; ``gravity``, the potential of gravity
        relative to rest (``-sum m g . (x - X)``); ``elastic``, stored in the body's
        constraints (``SolverXPBD.elastic_energy``); ``pins``, stored in soft pins'
        attachments; ``load_work``, the work the loads have done (``load_work``). What damping
        and contacts dissipated is the rest: ``load_work - kinetic - gravity - elastic - pins``
        (graspers' work is not counted). Numpy over all points: for monitoring, not every
        frame."""
        model, control, state = self.model, self.control, self.state
        moved = state.point_positions - model.point_rest_positions
        gravity = -float(model.point_masses @ (moved @ np.asarray(control.gravity)))
        soft = control.pin_compliances > 0.0
        stretch = state.point_positions[control.pin_points[soft]] - control.pin_targets[soft]
        pins = 0.5 * float(
            np.sum(np.einsum("ij,ij->i", stretch, stretch) / control.pin_compliances[soft])
        )
        return {
            "kinetic": self.kinetic_energy(),
            "gravity": gravity,
            "elastic": self.solver.elastic_energy(state),
            "pins": pins,
            "load_work": self.load_work,
        }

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
        return enclosed_volume(self.state.surface_vertices, self._faces)
