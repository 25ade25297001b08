"""Gravity sag, XPBD iteration independence, volume, grasping and the guard (docs/deformation.md)."""

from __future__ import annotations

import numpy as np
import pytest

import metacut as mc

SOFT = mc.Material(youngs_modulus=5e3, poisson_ratio=0.45, density=1060.0, damping=10.0)


def _hanging(organ: mc.Organ, material: mc.Material = SOFT, **options) -> mc.Simulation:
    """The organ pinned along its top 2 cm (all points whose rest y is that high)."""
    sim = mc.Simulation(organ, material=material, **options)
    rest = sim.model.point_rest_positions
    lower = rest.min(axis=0) - 1.0
    upper = rest.max(axis=0) + 1.0
    lower[1] = rest[:, 1].max() - 0.02
    sim.pin(region=mc.Box(lower, upper))
    return sim


def _sag(sim: mc.Simulation) -> np.ndarray:
    return sim.point_positions() - sim.model.point_rest_positions


def test_gravity_sag_settles_and_scales_inversely_with_youngs_modulus(small_organ):
    sags = []
    for modulus in (5e3, 1e4):
        material = mc.Material(youngs_modulus=modulus, poisson_ratio=0.45, damping=10.0)
        sim = _hanging(small_organ, material, gravity=(0.0, -1.0, 0.0), substeps=8)
        energies = []
        for _ in range(240):
            sim.step()
            energies.append(sim.kinetic_energy())
        assert energies[-1] < 1e-6 * max(energies)
        sags.append(np.linalg.norm(_sag(sim)))
    # Linear elasticity at small load: sag ~ rho g / E, so doubling E halves it. XPBD adds an
    # E-independent residual ~ g h^2 from the nearly rigid sphere cores, hence 8 substeps (the
    # default 4 gives a ratio of 1.58, 8 gives 1.82; docs/deformation.md).
    assert sags[0] / sags[1] == pytest.approx(2.0, rel=0.2)


def test_xpbd_sag_does_not_depend_on_how_substeps_and_iterations_are_split(small_organ):
    sags = []
    for substeps, iterations in ((2, 10), (10, 2)):
        sim = _hanging(small_organ, substeps=substeps, iterations=iterations, gravity=(0, -1.0, 0))
        sim.step(180)
        sags.append(_sag(sim))
    difference = np.linalg.norm(sags[0] - sags[1]) / np.linalg.norm(sags[1])
    assert difference < 0.05


def _pull(organ: mc.Organ, *, volume_preservation: bool) -> tuple[mc.Simulation, float]:
    """Grasp the organ's right end and pull it 20 % of its length along +x, the left end pinned."""
    sim = mc.Simulation(
        organ, material=SOFT, gravity=(0.0, 0.0, 0.0), volume_preservation=volume_preservation
    )
    rest = sim.model.point_rest_positions
    low, high = rest.min(axis=0), rest.max(axis=0)
    length = high[0] - low[0]
    sim.pin(region=mc.Box(low - 1.0, [low[0] + 0.1 * length, high[1] + 1.0, high[2] + 1.0]))
    tip = rest[np.argmax(rest[:, 0])]
    grasper = sim.add_grasper(jaw_radius=0.02, position=tip)
    assert grasper.close() > 0
    for frame in range(1, 121):
        grasper.move_to(tip + np.array([0.2 * length * min(1.0, frame / 90), 0.0, 0.0]))
        sim.step()
    return sim, sim.surface_volume() / organ.surface.volume() - 1.0


def test_pulling_by_a_fifth_of_the_length_keeps_the_volume_only_with_volume_preservation(
    small_organ,
):
    _, kept = _pull(small_organ, volume_preservation=True)
    _, lost = _pull(small_organ, volume_preservation=False)
    assert abs(kept) < 0.05
    assert abs(lost) > 1.5 * abs(kept)


def test_grasped_points_follow_the_jaws_and_the_organ_returns_to_rest_after_release(
    small_organ,
):
    sim = mc.Simulation(small_organ, material=SOFT, gravity=(0.0, 0.0, 0.0))
    rest = sim.model.point_rest_positions
    low = rest.min(axis=0)
    sim.pin(region=mc.Box(low - 1.0, [np.median(rest[:, 0]) - 0.03, 1.0, 1.0]))
    tip = rest[np.argmax(rest[:, 0])]
    grasper = sim.add_grasper(jaw_radius=0.015, position=tip)
    grasper.close()
    held = grasper.grasped_points
    offsets = rest[held] - tip
    forces = []
    for pull in (0.01, 0.02, 0.03):
        target = tip + np.array([pull, 0.0, 0.01])
        for _ in range(60):
            grasper.move_to(target)
            sim.step()
        follow = np.linalg.norm(sim.point_positions()[held] - (target + offsets), axis=1)
        assert follow.max() < 1e-3
        forces.append(grasper.force)
    direction = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    pulls = [float(f @ direction) for f in forces]
    # The organ pulls the tool back: the reaction opposes the pull and grows with it.
    assert pulls[0] < 0.0
    assert pulls[0] > pulls[1] > pulls[2]
    grasper.open()
    sim.step(240)
    # Back to rest within 1 % of the 3 cm pull (0.09 mm measured; the last tenth of a
    # millimetre creeps back over seconds through the network's softest modes).
    assert np.abs(sim.point_positions() - rest).max() < 3e-4
    assert np.abs(grasper.force).max() == 0.0


def test_the_probe_pushes_the_organ_and_feels_it_push_back(small_organ):
    sim = mc.Simulation(small_organ, material=SOFT, gravity=(0.0, 0.0, 0.0))
    rest = sim.model.point_rest_positions
    sim.pin(region=mc.Box(rest.min(axis=0) - 1.0, [1.0, rest[:, 1].min() + 0.01, 1.0]))
    top = rest[np.argmax(rest[:, 1])]
    probe = sim.add_probe(radius=0.005, length=0.1, position=top + np.array([0.0, 0.05, 0.0]))
    for frame in range(1, 91):
        probe.move_to(top + np.array([0.0, 0.05 - 0.06 * min(1.0, frame / 60), 0.0]))
        sim.step()
    assert probe.force[1] > 0.0  # pushed up by the organ it presses down on
    radii = sim.model.point_radii
    tip = probe.position
    gap = np.linalg.norm(sim.point_positions() - tip, axis=1) - radii - probe.radius
    assert gap.min() > -1e-6


def test_the_table_holds_the_organ_up(small_organ):
    sim = mc.Simulation(small_organ, material=SOFT)
    height = sim.model.point_rest_positions[:, 1].min() - 0.005
    sim.set_table(height, friction=0.5)
    sim.step(120)
    bottom = sim.point_positions()[:, 1] - sim.model.point_radii
    assert bottom.min() > height - 1e-6


def test_an_exploding_step_raises_and_keeps_the_last_good_state(small_organ):
    sim = mc.Simulation(small_organ, material=SOFT, gravity=(0.0, -1e7, 0.0))
    before = sim.point_positions()
    with pytest.raises(mc.SimulationError, match=r"frame 1 .*m/s > 50.*worst constraint: link"):
        sim.step()
    assert np.array_equal(sim.point_positions(), before)
    assert sim.frame == 0


def test_a_soft_pin_carries_the_weight_through_its_compliance(small_organ):
    """``compliance`` is the pin's as a whole (m/N): hanging from it, the organ's weight M g
    moves the pin's material by about M g compliance. The attachments share the compliance in
    inverse proportion to the mass each holds (``attachment_compliances``), so at rest
    ``sum_i f_i = M g`` gives a hold-mass-weighted mean offset of ``M g compliance``, plus what
    the attachments of spheres reaching into the box give way in series: measured 1.063 of it.
    A shell held by soft pins only is damped toward rest, so it settles."""
    sim = mc.Simulation(small_organ, material=SOFT)
    rest = sim.model.point_rest_positions
    lower = rest.min(axis=0) - 1.0
    lower[1] = rest[:, 1].max() - 0.02
    compliance = 5e-4  # m/N: about 7 mm under the organ's 14 N
    pin = sim.pin(region=mc.Box(lower, rest.max(axis=0) + 1.0), compliance=compliance)
    sim.step(300)
    assert sim.kinetic_energy() < 1e-12
    moved = (sim.point_positions()[pin.points] - rest[pin.points])[:, 1]
    offset = moved @ pin.hold.masses / pin.hold.masses.sum()
    expected = -sim.model.total_mass * 9.81 * compliance
    assert offset == pytest.approx(expected, rel=0.1)
