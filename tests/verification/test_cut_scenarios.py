"""Cutting scenarios (docs/cutting.md): a cut while a grasper lifts one side, an incision that
ends inside the organ and stays sound for 10 s, and a planar through-cut of the SOFA liver."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

import metacut as mc
from metacut.sim.cutting.node_region import MAX_CONDITION, MIN_NEIGHBORS
from tests.verification.conftest import (
    assert_two_pieces_split_by_plane,
    box_organ,
    cut_sofa_liver,
    largest_force_from_rest,
)

LENGTH, HEIGHT, WIDTH = 0.1, 0.04, 0.04
CUT_X = 0.5 * LENGTH + 0.0013
JAWS = np.array([0.012, 0.0, 0.0])  # the grasper's tip at rest, inside the box's left end
LIFT = 0.03  # m the jaws rise


def _table_under(sim: mc.Simulation) -> float:
    """A table touching the organ's lowest point (counting point radii) at rest."""
    rest = sim.model.point_rest_positions
    height = float((rest[:, 1] - sim.model.point_radii).min())
    sim.set_table(height)
    return height


def _jaw_error(sim: mc.Simulation) -> float:
    """Largest distance of a grasped point from its jaw target (tip + R offset), m."""
    control = sim.control
    tools = control.grasp_tools
    targets = control.tool_positions[tools] + np.einsum(
        "gij,gj->gi", control.tool_rotations[tools], control.grasp_offsets
    )
    return float(
        np.linalg.norm(sim.state.point_positions[control.grasp_points] - targets, axis=1).max()
    )


def _centre_of_mass(sim: mc.Simulation, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass (3,) m and its velocity (3,) m/s of ``points``."""
    masses = sim.model.point_masses[points]
    x = sim.state.point_positions[points]
    v = sim.state.point_velocities[points]
    return masses @ x / masses.sum(), masses @ v / masses.sum()


@dataclass
class GraspedCut:
    jaw_errors: list[float] = field(default_factory=list)
    forces: list[np.ndarray] = field(default_factory=list)
    blade_velocities: list[np.ndarray] = field(default_factory=list)
    held_heights: list[float] = field(default_factory=list)
    free_heights: list[float] = field(default_factory=list)
    free_speeds_down: list[float] = field(default_factory=list)
    piece_masses: list[float] = field(default_factory=list)
    piece_spheres: list[int] = field(default_factory=list)


@pytest.fixture(scope="module")
def grasped_cut() -> GraspedCut:
    """The box on a table; a grasper lifts its left end by 3 cm and holds it; a vertical blade
    taller than the box sweeps through it at x = CUT_X; then 0.5 s more."""
    out = GraspedCut()
    sim = mc.Simulation(box_organ(LENGTH, HEIGHT, WIDTH, spheres=120))
    table = _table_under(sim)
    grasper = sim.add_grasper(jaw_radius=0.012, position=JAWS)
    assert grasper.close() > 10
    for frame in range(45):
        grasper.move_to(JAWS + np.array([0.0, LIFT * min(1.0, (frame + 1) / 30), 0.0]))
        sim.step()
        out.jaw_errors.append(_jaw_error(sim))
    scalpel = sim.add_scalpel(length=0.16)
    start = np.array([CUT_X, table - 0.05, -0.5 * WIDTH - 0.015])
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    for frame in range(20):
        before = scalpel.position
        scalpel.move_to(start + np.array([0.0, 0.0, (WIDTH + 0.03) * (frame + 1) / 20]))
        sim.step()
        out.forces.append(scalpel.force)
        out.blade_velocities.append((scalpel.position - before) / sim.frame_dt)
        out.jaw_errors.append(_jaw_error(sim))
    scalpel.lift()
    pieces = sim.pieces()
    out.piece_masses = [p.mass for p in pieces]
    out.piece_spheres = [len(p.spheres) for p in pieces]
    grasped = sim.control.grasp_points
    held = next(p for p in pieces[:2] if np.isin(grasped, p.points).any())
    free = next(p for p in pieces[:2] if p is not held)
    for _ in range(30):
        sim.step()
        out.jaw_errors.append(_jaw_error(sim))
        out.held_heights.append(float(_centre_of_mass(sim, held.points)[0][1]))
        centre, velocity = _centre_of_mass(sim, free.points)
        out.free_heights.append(float(centre[1]))
        out.free_speeds_down.append(float(-velocity[1]))
    return out


def test_the_grasped_side_follows_the_jaws_while_the_scalpel_cuts(grasped_cut) -> None:
    # Measured: 0.65 mm at most (while the blade passes), 5 um after the stroke.
    assert max(grasped_cut.jaw_errors) < 0.002
    # The held piece is lifted with the jaws (its centre at rest is at y = 0).
    assert min(grasped_cut.held_heights) > 0.5 * LIFT


def test_the_side_let_go_drops_below_the_grasped_side(grasped_cut) -> None:
    assert grasped_cut.piece_masses[1] > 0.3 * sum(grasped_cut.piece_masses)  # two halves
    held, free = grasped_cut.held_heights, grasped_cut.free_heights
    # Measured: the free piece's centre 2.5 cm below the held one's, falling at 4 cm/s just
    # after the lift and 2.6 mm lower 0.5 s later, where its cut end lies on the table (it
    # lands 3 mm lower and rebounds by 0.5 mm; 3.2 mm lower, still ringing, with couplings to
    # two spheres).
    assert max(free) < min(held) - 0.02
    assert grasped_cut.free_speeds_down[0] > 0.02
    assert free[-1] < free[0] - 0.002


def test_the_blade_feels_the_cut_against_its_motion_while_grasped(grasped_cut) -> None:
    forces = np.array(grasped_cut.forces)
    velocities = np.array(grasped_cut.blade_velocities)
    cutting = np.linalg.norm(forces, axis=1) > 0.0
    assert cutting.sum() >= 5
    assert (np.einsum("ij,ij->i", forces[cutting], velocities[cutting]) < 0.0).all()


def test_a_cut_through_grasped_material_leaves_no_lone_point(grasped_cut) -> None:
    # The spheres the jaws hold and the blade crosses turn into nodes at the lift too (before,
    # they straddled the cut: 3 one-point pieces of 1.4-1.5 g).
    assert min(grasped_cut.piece_spheres) > 0


@dataclass
class Incision:
    active_nodes: list[int] = field(default_factory=list)
    fewest_neighbors: list[int] = field(default_factory=list)  # of every active node
    worst_condition: list[float] = field(default_factory=list)
    front_nodes: list[int] = field(default_factory=list)  # nodes that lost neighbours to the cut
    front_fewest_neighbors: list[int] = field(default_factory=list)
    front_worst_condition: list[float] = field(default_factory=list)
    pieces_during: list[int] = field(default_factory=list)
    last_force: float = 0.0
    pieces_after: list[int] = field(default_factory=list)
    finite: bool = True
    table: float = 0.0
    lowest: float = np.inf
    displacement: list[float] = field(default_factory=list)  # largest, once a second
    fastest: float = 0.0  # m/s at 10 s
    kinetic: float = 0.0  # J at 10 s


@pytest.fixture(scope="module")
def incision(small_organ: mc.Organ) -> Incision:
    """The default organ (150 spheres) on a table under gravity; a blade from 2.5 cm below its
    top sweeps in from the +x end over half its length and stops inside; then 10 s."""
    out = Incision()
    sim = mc.Simulation(small_organ)
    out.table = _table_under(sim)
    rest = sim.model.point_rest_positions
    lower, upper = rest.min(axis=0), rest.max(axis=0)
    scalpel = sim.add_scalpel(length=0.1)
    start = np.array([upper[0] + 0.01, upper[1] - 0.025, 0.5 * (lower[2] + upper[2]) + 0.003])
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    for frame in range(20):
        travel = 0.5 * (upper[0] - lower[0]) * (frame + 1) / 20
        scalpel.move_to(start - np.array([travel, 0.0, 0.0]))
        sim.step()
        region = sim._stroke.region
        active = np.flatnonzero(region.node_active)
        front = np.flatnonzero(region.node_active & region.lost_neighbors)
        for nodes, fewest, worst in (
            (active, out.fewest_neighbors, out.worst_condition),
            (front, out.front_fewest_neighbors, out.front_worst_condition),
        ):
            fewest.append(int((region.neighbors[nodes] >= 0).sum(axis=1).min(initial=26)))
            worst.append(float(region.condition[nodes].max(initial=1.0)))
        out.active_nodes.append(active.size)
        out.front_nodes.append(front.size)
        out.pieces_during.append(len(sim.pieces()))
        out.finite &= bool(np.isfinite(sim.state.point_positions).all())
    out.last_force = float(np.linalg.norm(scalpel.force))
    scalpel.lift()
    out.pieces_after.append(len(sim.pieces()))
    rest = sim.model.point_rest_positions
    radii = sim.model.point_radii
    for _ in range(10):
        sim.step(60)
        x = sim.state.point_positions
        out.finite &= bool(np.isfinite(x).all())
        out.lowest = min(out.lowest, float((x[:, 1] - radii).min()))
        out.displacement.append(float(np.linalg.norm(x - rest, axis=1).max()))
    out.pieces_after.append(len(sim.pieces()))
    out.fastest = float(np.linalg.norm(sim.state.point_velocities, axis=1).max())
    out.kinetic = sim.kinetic_energy()
    return out


def test_an_incision_that_ends_inside_keeps_a_sound_crack_front(incision) -> None:
    # The blade is still in the tissue at its last frame: the incision ends inside.
    assert incision.last_force > 0.0
    assert incision.pieces_during == [1] * 20
    assert incision.pieces_after[0] == 1
    # Measured: up to 348 nodes, 79 on the crack front, whose nodes keep 8 neighbours or more
    # and a moment-matrix condition of 4.1 at most.
    assert max(incision.active_nodes) > 200
    assert min(incision.front_nodes[5:]) > 0
    assert incision.front_nodes[-1] >= 20
    assert min(incision.front_fewest_neighbors) >= MIN_NEIGHBORS
    assert max(incision.front_worst_condition) <= MAX_CONDITION


def test_during_an_incision_every_active_node_is_sound(incision) -> None:
    # Measured: 4 neighbours or more, condition 47 at most. Before the band's edge was closed
    # (NodeRegion._close_band), two nodes at the first frame had 3 neighbours or 4 in a plane.
    assert min(incision.fewest_neighbors) >= MIN_NEIGHBORS
    assert max(incision.worst_condition) <= MAX_CONDITION


def test_ten_seconds_after_an_incision_the_organ_is_finite_and_bounded(incision) -> None:
    assert incision.finite
    assert incision.pieces_after == [1, 1]
    # Lying on the table (the uncut organ sags there by 3.3 cm at most, the cut one 3.6 cm),
    # and no longer moving: the shape at 10 s is the shape at 5 s within 1 mm.
    assert incision.lowest > incision.table - 0.001
    assert max(incision.displacement) < 0.05
    assert abs(incision.displacement[-1] - incision.displacement[4]) < 0.001


def test_ten_seconds_after_an_incision_the_organ_is_at_rest(incision) -> None:
    # Measured: 8e-4 m/s at most, kinetic energy 2.8e-10 J (the uncut organ: 4e-8 m/s at 5 s).
    # With over-dense new spheres kept (up to 93 balls of tissue), a small one still moved at
    # 0.047-0.41 m/s here.
    assert incision.fastest < 0.01


@dataclass
class LiverCut:
    organ: mc.Organ
    sim: mc.Simulation
    plane: float


@pytest.fixture(scope="module")
def liver_cut(shared_data) -> LiverCut:
    """A planar through-cut of the SOFA liver (200 spheres) at x = its middle + 1.3 mm: a
    vertical blade taller than the liver sweeps across it along z, gravity off, no pins."""
    organ = mc.build_organ(
        shared_data / "sofa" / "liver-smoothUV.obj", scale=0.03, spheres=200, seed=1, quiet=True
    )
    sim, plane = cut_sofa_liver(organ)
    return LiverCut(organ, sim, plane)


def test_a_planar_cut_of_the_sofa_liver_makes_two_pieces_with_no_link_across(liver_cut) -> None:
    assert_two_pieces_split_by_plane(liver_cut.sim, liver_cut.organ, liver_cut.plane)


def test_the_cut_sofa_liver_settles_stress_free(liver_cut) -> None:
    sim = liver_cut.sim
    before = sim.point_positions()
    sim.step(30)
    # Gravity off, no pins: nothing moves the pieces (measured: nothing at all).
    assert np.linalg.norm(sim.point_positions() - before, axis=1).max() < 1e-6
    assert largest_force_from_rest(sim) < 1e-8  # measured 2.5e-15 N
