"""Rest stays rest, rigid motions are free, momentum is conserved (docs/deformation.md)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

import metacut as mc


def _free_sim(organ: mc.Organ, **options) -> mc.Simulation:
    return mc.Simulation(organ, gravity=(0.0, 0.0, 0.0), **options)


def test_rest_stays_rest_for_10000_steps(small_organ):
    sim = _free_sim(small_organ)
    rest = sim.model.point_rest_positions.copy()
    sim.step(10_000)
    # Every constraint is exactly satisfied at rest (rest lengths, det F = 1 and the Laplacian
    # offsets are computed from these very positions), so nothing may drift.
    assert np.abs(sim.point_positions() - rest).max() < 1e-9
    assert np.abs(sim.surface_vertices() - small_organ.surface.vertices).max() < 1e-9


def test_rigid_motion_of_the_rest_state_feels_no_correction_and_no_force(small_organ):
    sim = _free_sim(small_organ)
    grasper = sim.add_grasper(position=(1.0, 1.0, 1.0))
    rotation = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    shift = np.array([0.05, -0.02, 0.11])
    moved = sim.model.point_rest_positions @ rotation.T + shift
    sim.set_point_positions(moved)
    sim.step()
    scale = np.abs(moved).max()
    assert np.abs(sim.point_positions() - moved).max() < 1e-12 * scale
    assert np.abs(sim.state.point_velocities).max() < 1e-9
    assert np.abs(grasper.force).max() == 0.0
    # The skinned surface is the rigidly moved rest surface.
    expected = small_organ.surface.vertices @ rotation.T + shift
    assert np.abs(sim.surface_vertices() - expected).max() < 1e-9 * scale


def test_momentum_is_conserved_while_the_organ_wobbles(small_organ):
    sim = _free_sim(small_organ)
    rest = sim.model.point_rest_positions
    centre = rest.mean(axis=0)
    stretched = centre + (rest - centre) * [1.0, 1.08, 1.0]
    spin = np.cross([0.0, 2.0, 1.0], stretched - centre)
    sim.set_point_positions(stretched, spin)
    linear = sim.linear_momentum()
    angular = sim.angular_momentum()
    energies = []
    for _ in range(120):
        sim.step()
        energies.append(sim.kinetic_energy())
    assert min(energies) < 0.95 * max(energies)  # it does wobble
    mass = sim.model.total_mass
    # Every correction runs along gradients taken at the start of its substep, whose mass-
    # weighted sum and moment vanish (links, volumes; the Laplacian correction has its
    # rotational part removed), and the damping keeps each shell's momenta: p and L are kept
    # to rounding (L to 1e-4 with the Laplacian goal turning inside a substep).
    assert np.abs(sim.linear_momentum() - linear).max() < 1e-12 * mass
    assert np.abs(sim.angular_momentum() - angular).max() < 1e-3 * np.abs(angular).max()


def test_without_laplacian_angular_momentum_is_kept_to_rounding(small_organ):
    sim = _free_sim(small_organ, laplacian_weight=0.0)
    rng = np.random.default_rng(3)
    sim.set_point_positions(
        sim.model.point_rest_positions, rng.normal(scale=0.05, size=(sim.model.point_count, 3))
    )
    angular = sim.angular_momentum()
    sim.step(60)
    assert np.abs(sim.angular_momentum() - angular).max() < 1e-9 * np.abs(angular).max()


def test_two_simulations_in_one_process_are_independent(small_organ):
    still = _free_sim(small_organ)
    falling = mc.Simulation(small_organ)
    falling.step(10)
    still.step(10)
    assert np.abs(still.point_positions() - still.model.point_rest_positions).max() < 1e-12
    assert falling.point_positions()[:, 1].mean() < still.point_positions()[:, 1].mean() - 1e-3
