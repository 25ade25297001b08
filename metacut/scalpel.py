"""The scalpel: a straight blade that separates the tissue it passes through (docs/cutting.md).

``Simulation.add_scalpel`` makes one; ``press()`` starts a stroke, ``lift()`` ends it. While a
stroke runs, each frame maps the blade into rest coordinates, appends the ribbon it swept to the
swept surface, turns the material around it into meshfree nodes and removes every link the
ribbon crosses (``metacut.sim.cutting``). Lifting turns the nodes back into spheres and builds
the cut organ, which the simulation then continues with.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from metacut.errors import SimulationError
from metacut.model.body import BodyModel
from metacut.model.state import BodyState
from metacut.sim.cutting.cutter import BLADE_SEGMENTS, Cutter
from metacut.sim.cutting.finish import finish_stages, split_crossed
from metacut.sim.cutting.node_region import COUPLING_SLOTS, NodeRegion
from metacut.sim.cutting.region_checkpoint import RegionCheckpoint, checkpoint, restore

if TYPE_CHECKING:
    from metacut.simulation import Scalpel, Simulation

#: Default node lattice spacing, m (the benchmark's 5 mm).
NODE_SPACING = 0.005

#: Default half width of the node band around the blade, in node spacings.
BAND_SPACINGS = 2.0

#: Default cutting toughness of soft tissue, J/m^2: the work per area of new cut faces, so the
#: blade feels ``toughness x depth`` against its motion (liver parenchyma is of this order).
TOUGHNESS = 150.0


#: Most nodes a stroke holds: past it, the nodes turn back into spheres and the stroke goes on
#: from the blade's pose (:func:`renew_if_full`), so a long dissection keeps a bounded region.
MAX_STROKE_NODES = 3000

#: Whether this process has cut once (:func:`warm_up_cutting`).
_warmed_up = False


def warm_up_cutting() -> None:
    """Cut a small box through once per process, so that numba loads every compiled kernel a
    stroke uses now rather than during the first real stroke: each costs 5-30 ms on first use
    (about 100 ms at the first frame and 100 ms at the first lift on the SOFA liver bench),
    which would show as a hitch under the surgeon's hand. Takes about 1.5 s, once."""
    global _warmed_up
    if _warmed_up:
        return
    _warmed_up = True
    import trimesh

    from metacut.geometry import swept_surface
    from metacut.geometry.regions import Box
    from metacut.io.surface_mesh import SurfaceMesh
    from metacut.model.builder import build_organ
    from metacut.simulation import Simulation

    mesh = trimesh.creation.box(extents=[0.04, 0.02, 0.02]).subdivide()
    surface = SurfaceMesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        name="warm-up box",
    )
    sim = Simulation(
        build_organ(surface, spheres=12, seed=1, quiet=True),
        gravity=(0.0, 0.0, 0.0),
        node_spacing=0.004,
    )
    sim.pin(region=Box([-1.0, -1.0, -1.0], [-0.015, 1.0, 1.0]))
    scalpel = sim.add_scalpel(length=0.05)
    start = np.array([0.001, -0.03, -0.02])
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    for frame in range(4):
        scalpel.move_to(start + np.array([0.0, 0.0, 0.01 * (frame + 1)]))
        sim.step()
    scalpel.lift()
    sim.step()
    # the threaded swept-surface queries, which only large queries take (a finish's boundary
    # samples on a big organ): their first use cost 70 ms in the SOFA liver bench's first lift
    sweep = sim._cutter.sweep
    points = np.zeros((1, 3))
    last = sweep.triangle_count
    swept_surface.segments_cross_parallel(sweep.triangles, sweep.grid, points, points, 0, last)
    swept_surface.distances_to_surface_parallel(
        sweep.triangles, sweep.grid, points, 0, last, 1.0, 1
    )


def blade_polyline(position: np.ndarray, rotation: np.ndarray, length: float) -> np.ndarray:
    """(BLADE_SEGMENTS + 1, 3) samples of the blade from its tip along the tool's +y, m."""
    t = np.linspace(0.0, length, BLADE_SEGMENTS + 1)
    return position[None, :] + t[:, None] * rotation[:, 1][None, :]


def extended_model(model: BodyModel, capacity: int, spacing: float) -> BodyModel:
    """``model`` with ``capacity`` node slots after its points and ``capacity x COUPLING_SLOTS``
    coupling link slots after its links (in the last, serial link group); all unused."""
    points = model.point_count
    couplings = capacity * COUPLING_SLOTS
    dummy = np.repeat(points + np.arange(capacity, dtype=np.int64), COUPLING_SLOTS)
    offsets = model.link_part_offsets.copy()
    offsets[-1] += couplings
    return replace(
        model,
        point_rest_positions=np.concatenate([model.point_rest_positions, np.zeros((capacity, 3))]),
        point_masses=np.concatenate([model.point_masses, np.zeros(capacity)]),
        point_radii=np.concatenate([model.point_radii, np.full(capacity, 0.5 * spacing)]),
        point_spheres=np.concatenate([model.point_spheres, np.full(capacity, -1, dtype=np.int64)]),
        point_shells=np.concatenate([model.point_shells, np.zeros(capacity, dtype=np.int64)]),
        link_points=np.concatenate([model.link_points, np.stack([dummy, dummy], axis=1)]),
        link_rest_lengths=np.concatenate([model.link_rest_lengths, np.zeros(couplings)]),
        link_compliances=np.concatenate([model.link_compliances, np.full(couplings, np.inf)]),
        link_part_offsets=offsets,
        cluster_shape=model.cluster_shape.copy(),
        cluster_volumes=model.cluster_volumes.copy(),
        volume_compliances=model.volume_compliances.copy(),
        laplacian_compliances=model.laplacian_compliances.copy(),
    )


class Stroke:
    """One running stroke: the node region and the blade's last pose (rest and world)."""

    def __init__(self, sim: Simulation, scalpel: Scalpel, cutter: Cutter) -> None:
        self.scalpel = scalpel
        self.cutter = cutter
        self.number = cutter.stroke
        model = sim._free_model
        lattice = cutter.lattice(sim.organ, model)
        capacity = lattice.site_count
        self.sphere_points = model.point_count
        coupling_base = model.link_count
        free = extended_model(model, capacity, cutter.spacing)
        held = None
        if sim.model is not sim._free_model:
            held = replace(
                free,
                link_compliances=np.concatenate(
                    [sim.model.link_compliances, free.link_compliances[model.link_count :]]
                ),
            )
        frozen = np.zeros(model.sphere_count, dtype=bool)
        pinned = np.concatenate([sim.control.pin_points, sim.control.grasp_points])
        frozen[model.point_spheres[pinned]] = True
        self.region = NodeRegion(
            free,
            self.sphere_points,
            capacity,
            lattice,
            cutter.crosses,
            frozen,
            coupling_base,
            () if held is None else (held.link_compliances,),
        )
        self.free_model = free
        self.model = held if held is not None else free
        world = scalpel.blade()
        self.blade_world = world
        self.blade_rest = cutter.blade_to_rest(
            world, sim._free_model, sim.state.point_positions, sim.state.sphere_rotations, None
        )
        self.force = np.zeros(3)
        self.peak_nodes = 0
        self.first_frame = True
        # the blade in rest coordinates at the press and after each frame: the sweep whose
        # surface cut opens the skin at the finish
        self.rest_polylines = [self.blade_rest]

    def frame(self, sim: Simulation) -> None:
        """This frame's cut, before the solver runs. An edit that fails leaves the region, the
        body and the swept surface as they were before this frame.

        Raises:
            SimulationError: an edit failed (its cause chained); nothing of it is kept.
        """
        cutter, region = self.cutter, self.region
        saved = checkpoint(region)
        triangles = cutter.sweep.triangle_count
        try:
            rest, world = self._edit(sim)
        except Exception as error:
            restore(region, saved)
            cutter.sweep.truncate(triangles)
            raise SimulationError(
                f"the cut of stroke {self.number} failed at this frame ({type(error).__name__}: "
                f"{error}); the organ is as it was before the frame. Lift the scalpel to finish "
                "the stroke so far, or move the blade on"
            ) from error
        self.first_frame = False
        self.peak_nodes = max(self.peak_nodes, region.node_count)
        depth = cutter.inside_fraction(rest) * self.scalpel.length
        motion = world[0] - self.blade_world[0]
        speed = float(np.linalg.norm(motion))
        if speed > 0.0 and depth > 0.0:
            self.force = -self.scalpel.toughness * depth * motion / speed
        else:
            self.force = np.zeros(3)
        self.blade_rest = rest
        self.blade_world = world
        self.rest_polylines.append(rest)

    def _edit(self, sim: Simulation) -> tuple[np.ndarray, np.ndarray]:
        """Sweep the blade's ribbon and edit the region; returns the blade's rest and world
        polylines."""
        cutter, region = self.cutter, self.region
        state = sim.state
        world = self.scalpel.blade()
        rest = cutter.blade_to_rest(
            world, self.free_model, state.point_positions, state.sphere_rotations, region
        )
        new = cutter.sweep.append_ribbon(self.blade_rest, rest, self.number)
        swept = cutter.sweep.triangles[new.start : new.stop].reshape(-1, 3)
        # The previous pose's band was converted last frame (or, on the first, not yet).
        polylines = (self.blade_rest, rest) if self.first_frame else (rest,)
        for polyline in polylines:
            region.advance(
                polyline,
                cutter.band,
                new.start,
                swept if polyline is rest else np.zeros((0, 3)),
                state.point_positions,
                state.point_velocities,
                state.sphere_rotations,
            )
        return rest, world


def begin_stroke(sim: Simulation, scalpel: Scalpel) -> Stroke:
    """Reserve the node slots and switch the simulation onto the extended model."""
    if sim._cutter is None:
        sim._cutter = Cutter(sim.organ, sim.node_spacing, BAND_SPACINGS * sim.node_spacing)
    stroke = Stroke(sim, scalpel, sim._cutter)
    sim._use_stroke_model(stroke)
    return stroke


def end_stroke_stages(sim: Simulation, stroke: Stroke) -> Iterator[None]:
    """Finish ``stroke`` in stages, yielding between them; the last one puts the cut organ in
    place. Between stages the simulation may step: the stroke's nodes go on moving (the
    blade is lifted), and the cut organ takes their positions when it is put in place.

    Stages: the crossed spheres' material to nodes; each node group's re-sphering; the new
    spheres' fit and links; the skin binding; the new body and solver; the pins' holds; the
    swap."""
    region = stroke.region
    state = sim.state
    model = region.model
    rest = model.point_rest_positions
    centres = np.repeat(model.sphere_points[:, :1], 4, axis=1).ravel()
    extents = model.sphere_points[:, 1:].ravel()
    # Spheres whose own points lie across a cut (the blade went through their ball), held
    # ones too: the stroke is over, and graspers re-close on the cut organ.
    cutter = stroke.cutter
    across = cutter.crosses(rest[centres], rest[extents]).reshape(-1, 4).any(axis=1)
    crossed = np.flatnonzero((region.crossed | across) & ~region.dead)
    if crossed.size:
        whole, sites = split_crossed(region, crossed, cutter.crosses)
        region.absorb(
            whole, state.point_positions, state.point_velocities, state.sphere_rotations, sites
        )
        sim.solver.refresh()
    yield
    finished = yield from finish_stages(
        sim.organ,
        region,
        cutter.crosses,
        cutter.sweep.triangles.copy(),
        sim._rebind_vertices,
        lambda surface: sim._open_surface(surface, np.stack(stroke.rest_polylines)),
    )
    sim.solver.refresh()
    cutter.stroke += 1
    yield from sim._continue_stages(finished, region)


@dataclass(frozen=True, eq=False)
class FinishUndo:
    """The simulation as it was when a stroke's blade lifted, so that a finish that fails (in
    any stage, the swap and its settle included) leaves it so, with the stroke still open.

    The finish replaces the attributes of the simulation, its control, tools, pins and loads
    (it never writes into their arrays), so shallow copies of those keep them; it edits the
    stroke's region and model in place (a region checkpoint keeps those), and the frames
    stepped while it runs over them move the state (a copy keeps it)."""

    stroke: Stroke
    attributes: list[tuple[object, dict[str, object]]]
    state: BodyState
    region: RegionCheckpoint


def finish_undo(sim: Simulation, stroke: Stroke) -> FinishUndo:
    """Take what :func:`undo_finish` puts back, before ``stroke``'s finish starts."""
    owners = [sim, sim.control, stroke.cutter, *sim.tools, *sim.pins, *sim.loads]
    return FinishUndo(
        stroke=stroke,
        attributes=[(owner, _shallow(vars(owner))) for owner in owners],
        state=copy.deepcopy(sim.state),
        region=checkpoint(stroke.region),
    )


def undo_finish(sim: Simulation, undo: FinishUndo) -> None:
    """Put the simulation back as it was at ``undo``'s lift: its stroke running again (the
    scalpel pressed), its region, model, state, frame count and instruments as they were
    (``undo``'s copies themselves: it is used once)."""
    for owner, attributes in undo.attributes:
        vars(owner).clear()
        vars(owner).update(attributes)
    sim.state = undo.state
    restore(undo.stroke.region, undo.region)
    sim.solver.refresh()
    undo.stroke.scalpel._pressed = True


def _shallow(attributes: dict[str, object]) -> dict[str, object]:
    """A copy of ``attributes`` whose lists and dicts are copies too (appended to in place)."""
    return {
        name: value.copy() if isinstance(value, list | dict) else value
        for name, value in attributes.items()
    }


def renew_if_full(sim: Simulation, stroke: Stroke) -> bool:
    """End ``stroke`` and start the next one at the same blade pose when it holds more than
    ``MAX_STROKE_NODES`` nodes (behind a long stroke, the tissue the blade has left goes back
    to spheres). Returns whether it did."""
    if stroke.region.node_count <= MAX_STROKE_NODES:
        return False
    sim._end_stroke(stroke.scalpel)
    sim._begin_stroke(stroke.scalpel)
    return True
