"""Coupling of meshfree nodes to spheres (docs/cutting.md, "Coupling"): a cantilever whose free
half is turned into nodes bends like the all-sphere cantilever, with no kink at the interface,
and neither conversion (spheres to nodes, nodes back to spheres at ``lift()``) moves the tissue.

The free half becomes nodes through the stroke's NodeRegion with the blade far from the tissue,
as ``Stroke.frame`` and ``Simulation._step_once`` do it (``absorb``, then the solver's refresh)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

import metacut as mc
from tests.reference.network_static import equilibrium
from tests.verification.conftest import box_organ

LENGTH, SIDE = 0.1, 0.02  # m: a 10 cm beam of 2 x 2 cm section along x
CLAMP = 0.025  # m: a hard pin holds x < CLAMP
INTERFACE = 0.5 * LENGTH  # spheres whose rest centre lies beyond become nodes
# E = 30 kPa sags the beam by 28 mm under gravity. At 64 substeps the all-sphere beam is within
# 2 % of its static equilibrium (tests.reference.network_static: 28.1 mm, measured 28.5), so the
# comparison is between the two models, not their XPBD convergence: at the real-time 4
# substeps both beams sag 60-70 mm for any E from 5 to 100 kPa (measured), the clamp turning
# like a hinge, and the two beams agree (0.98x) because both hang. Damping 20/s settles them
# in 40 frames (28.52 mm, against 28.55 mm after 60).
MATERIAL = mc.Material(youngs_modulus=3.0e4, poisson_ratio=0.45, density=1000.0, damping=20.0)
SUBSTEPS = 64
SETTLE = 40  # frames


@dataclass
class Beams:
    rest: np.ndarray  # (P, 3) rest positions of the sphere points (the same in both beams)
    spheres: np.ndarray  # (P, 3) settled all-sphere beam
    hybrid: np.ndarray  # (P, 3) settled half-node beam (the node half's points follow nodes)
    static: np.ndarray  # (P, 3) the all-sphere beam's static (linearised) equilibrium
    nodes: int
    jump_to_nodes: float  # m, largest move of a sphere point at spheres -> nodes
    surface_jump_to_nodes: float  # m, of a surface vertex
    surface_jump_to_spheres: float  # m, of a surface vertex at lift()
    one_frame_after: tuple[float, float]  # m, surface moves one frame after each conversion


def _beam(organ: mc.Organ) -> mc.Simulation:
    sim = mc.Simulation(organ, material=MATERIAL, substeps=SUBSTEPS)
    rest = sim.model.point_rest_positions
    sim.pin(region=mc.Box(rest.min(axis=0) - 1.0, (CLAMP, 1.0, 1.0)))
    return sim


def _largest_move(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=1).max())


@pytest.fixture(scope="module")
def beams() -> Beams:
    organ = box_organ(LENGTH, SIDE, SIDE, spheres=80)
    spheres = _beam(organ)
    spheres.step(SETTLE)

    sim = _beam(organ)
    scalpel = sim.add_scalpel(length=0.01, position=(INTERFACE, 0.3, 0.0))  # 30 cm above
    sim.step(SETTLE)
    points = sim.model.point_count
    before, surface = sim.point_positions(), sim.surface_vertices()
    scalpel.press()
    region = sim._stroke.region
    state = sim.state
    free = np.flatnonzero(organ.sphere_centers[:, 0] > INTERFACE)
    region.absorb(free, state.point_positions, state.point_velocities, state.sphere_rotations)
    sim.solver.refresh()
    # What the conversion alone does, before the solver moves anything: the dead spheres'
    # points follow the nodes, the skin follows them.
    region.follow(state.point_positions)
    sim.solver.update_frames(state)
    sim._skin()
    jump = _largest_move(state.point_positions[:points], before)
    surface_jump = _largest_move(sim.surface_vertices(), surface)
    sim.step()
    after_nodes = _largest_move(sim.surface_vertices(), surface)
    sim.step(SETTLE)
    hybrid = sim.point_positions()[:points]
    nodes = region.node_count
    surface = sim.surface_vertices()
    scalpel.lift()
    lift_jump = _largest_move(sim.surface_vertices(), surface)
    sim.step()
    after_spheres = _largest_move(sim.surface_vertices(), surface)
    return Beams(
        rest=spheres.model.point_rest_positions.copy(),
        spheres=spheres.point_positions(),
        hybrid=hybrid,
        static=spheres.model.point_rest_positions + equilibrium(spheres),
        nodes=nodes,
        jump_to_nodes=jump,
        surface_jump_to_nodes=surface_jump,
        surface_jump_to_spheres=lift_jump,
        one_frame_after=(after_nodes, after_spheres),
    )


def _tip_sag(beams: Beams, positions: np.ndarray) -> float:
    """Mean downward displacement of the points in the last centimetre, m."""
    tip = beams.rest[:, 0] > LENGTH - 0.01
    return float(-(positions[tip, 1] - beams.rest[tip, 1]).mean())


def _slope(beams: Beams, w: np.ndarray, lower: float, upper: float) -> float:
    """Least-squares slope of ``w`` (one value per sphere point) over rest x in [lower, upper]."""
    x = beams.rest[:, 0]
    inside = (x >= lower) & (x <= upper)
    return float(np.polyfit(x[inside], w[inside], 1)[0])


def test_the_all_sphere_beam_is_at_its_equilibrium_and_the_free_half_is_nodes(
    beams: Beams,
) -> None:
    # 42 spheres beyond the interface, 172 nodes at s = 5 mm (4 x 4 across the section).
    assert beams.nodes > 100
    sag = _tip_sag(beams, beams.spheres)
    assert sag == pytest.approx(_tip_sag(beams, beams.static), rel=0.05)
    assert 0.2 < sag / (LENGTH - CLAMP) < 0.5


def test_a_half_node_beam_sags_as_the_all_sphere_beam(beams: Beams) -> None:
    # Measured: 27.3 mm against 28.5 mm (0.958x); 0.95-1.10x for 60-200 spheres and an
    # interface at 6 cm. The node half is the stiffer-than-Euler-Bernoulli network's softer
    # neighbour (the network sags 0.73x Euler-Bernoulli here, the nodes 1.04x at a/4).
    hybrid, spheres = _tip_sag(beams, beams.hybrid), _tip_sag(beams, beams.spheres)
    ratio = hybrid / spheres
    print(
        f"tip sag: half-node {1e3 * hybrid:.2f} mm / all-sphere {1e3 * spheres:.2f} mm = {ratio:.3f}"
    )
    assert ratio == pytest.approx(1.0, abs=0.1)


def test_the_slope_is_continuous_across_the_interface(beams: Beams) -> None:
    # The slope jump of the half-node beam's deflection across the interface, less the
    # all-sphere beam's, both on the same material points: the slope jump of the difference
    # of their deflections (a linear fit is linear in the data). Each 2 cm window holds ~80
    # points; the fits' standard error is ~0.01, 3 % of the beam's slope at the interface.
    # Measured: 0.055 (0.25 with couplings to two spheres whose balls held the node).
    difference = beams.hybrid[:, 1] - beams.spheres[:, 1]
    kink = _slope(beams, difference, INTERFACE, INTERFACE + 0.02) - _slope(
        beams, difference, INTERFACE - 0.02, INTERFACE
    )
    slope = _slope(
        beams, beams.spheres[:, 1] - beams.rest[:, 1], INTERFACE - 0.01, INTERFACE + 0.01
    )
    print(f"slope jump at the interface / beam slope there = {kink / abs(slope):.3f}")
    assert abs(kink) < 0.1 * abs(slope)


def test_neither_conversion_moves_the_tissue(beams: Beams) -> None:
    # Measured: 1.7 mm (an extent point of a sphere at the interface, where the node field
    # ends), surface 0.45 mm; at lift() the surface moves 1.1 mm. Bound: half the node
    # spacing (the node field resolves nothing finer) and a tenth of the 28 mm tip sag.
    sag = _tip_sag(beams, beams.spheres)
    print(
        f"spheres -> nodes: points {1e3 * beams.jump_to_nodes:.2f} mm, surface "
        f"{1e3 * beams.surface_jump_to_nodes:.2f} mm; nodes -> spheres: surface "
        f"{1e3 * beams.surface_jump_to_spheres:.2f} mm; one frame after each: surface "
        f"{1e3 * beams.one_frame_after[0]:.2f} / {1e3 * beams.one_frame_after[1]:.2f} mm"
    )
    bound = min(0.5 * 0.005, 0.1 * sag)
    assert beams.jump_to_nodes < bound
    assert beams.surface_jump_to_nodes < bound
    assert beams.surface_jump_to_spheres < bound
