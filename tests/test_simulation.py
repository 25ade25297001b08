"""The Simulation facade: set-up, read-out and clear errors on bad input."""

from __future__ import annotations

import numpy as np
import pytest

import metacut as mc
from metacut.errors import SimulationError


@pytest.fixture(scope="module")
def organ() -> mc.Organ:
    return mc.default_organ(spheres=60)


def test_read_out_shapes_units_and_stage_timers(organ):
    sim = mc.Simulation(organ)
    grasper = sim.add_grasper()
    assert grasper.force.shape == (3,) and np.all(grasper.force == 0.0)
    sim.step(2)
    assert sim.frame == 2 and sim.time == pytest.approx(2.0 / 60.0)
    assert set(sim.timers) == {"instruments", "solver", "skinning", "finishing"}
    assert sim.timers["finishing"] < 0.1  # no stroke finishing: next to nothing
    assert all(t >= 0.0 for t in sim.timers.values())
    assert sim.surface_vertices().shape == organ.surface.vertices.shape
    normals = sim.surface_normals()
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert sim.sphere_centers().shape == (organ.sphere_count, 3)
    assert sim.point_positions().shape == (5 * organ.sphere_count, 3)
    # Masses are the organ's, split over five points per sphere.
    assert sim.model.total_mass == pytest.approx(organ.sphere_masses.sum(), rel=1e-12)


def test_pins_by_box_spheres_or_points(organ):
    sim = mc.Simulation(organ)
    pin = sim.pin(spheres=[0, 3])
    assert set(sim.model.point_spheres[pin.points]) == {0, 3}
    rest = sim.model.point_rest_positions
    centre = organ.sphere_centers[10]
    box = sim.pin(region=mc.Box(centre - 0.005, centre + 0.005))
    exact = box.points[np.isinf(box.hold.stiffness)]
    assert exact.size > 0
    assert np.all(np.abs(rest[exact] - centre) <= 0.005)
    sim.step()
    assert np.array_equal(sim.point_positions()[pin.points], rest[pin.points])
    pin.move_by([0.0, 0.01, 0.0])
    sim.step()
    assert np.allclose(sim.point_positions()[pin.points], rest[pin.points] + [0.0, 0.01, 0.0])
    chosen = sim.pin(points=[7, 2, 7])
    assert chosen.points.tolist() == [2, 7]
    sim.step()
    assert np.array_equal(sim.point_positions()[[2, 7]], rest[[2, 7]])


def _top_box(sim: mc.Simulation) -> mc.Box:
    """The box over the organ's top 2 cm (and beyond it on every side)."""
    top = sim.model.point_rest_positions[:, 1].max()
    return mc.Box([-1.0, top - 0.02, -1.0], [1.0, top + 1.0, 1.0])


def test_a_hard_region_pin_holds_its_points_and_attaches_the_material_reaching_in(organ):
    sim = mc.Simulation(organ)
    rest = sim.model.point_rest_positions
    box = _top_box(sim)
    pin = sim.pin(region=box)
    inside = np.flatnonzero(box.contains(rest))
    compliances = sim.control.pin_compliances
    exact = pin.points[compliances == 0.0]
    assert np.array_equal(np.sort(exact), inside)
    # The rest are free points of spheres whose material reaches into the box, held softly.
    attached = pin.points[compliances > 0.0]
    assert attached.size > 0 and np.isfinite(compliances).all()
    assert not box.contains(rest[attached]).any()
    spheres = sim.model.point_spheres[attached]
    centres, radii = organ.sphere_centers[spheres], organ.sphere_radii[spheres]
    assert np.all(centres[:, 1] + radii >= box.lower[1])  # their balls reach the box
    assert pin.hold.masses.sum() > sim.model.point_masses[inside].sum()
    # A pin by spheres or points holds exactly those points.
    for kwargs in ({"points": inside}, {"spheres": [0]}):
        other = mc.Simulation(organ).pin(**kwargs)
        assert np.isinf(other.hold.stiffness).all()


def test_a_soft_region_pin_spreads_its_compliance_over_what_it_holds(organ):
    sim = mc.Simulation(organ)
    box = _top_box(sim)
    hard = sim.pin(region=box)
    soft = mc.Simulation(organ)
    soft.pin(region=box, compliance=0.1)
    # In parallel the springs add up to 1 / compliance, in series with each one's hold.
    hold_only = 1.0 / hard.hold.stiffness
    spread = soft.control.pin_compliances - hold_only
    assert np.sum(1.0 / spread) == pytest.approx(10.0, rel=1e-12)
    assert np.allclose(spread * hard.hold.masses, 0.1 * hard.hold.masses.sum())


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda s: s.pin(region=mc.Box([5, 5, 5], [6, 6, 6])),
            r"pin region box .* holds no material",
        ),
        (lambda s: s.pin(region=(0, 0, 0)), r"pin region must be a metacut.Box, metacut.Balls or"),
        (lambda s: s.pin(spheres=[]), r"pin spheres must be sphere indices in \[0, 60\), got 0"),
        (lambda s: s.pin(points=[0.5]), r"pin points must be material point indices"),
        (lambda s: s.pin(), r"exactly one of region"),
        (lambda s: s.pin(spheres=[10_000]), r"pin spheres must be sphere indices in \[0, 60\)"),
        (lambda s: s.pin(points=[-1]), r"pin points must be material point indices in \[0, 300\)"),
        (lambda s: s.pin(spheres=[0], points=[0]), r"exactly one of region"),
        (lambda s: s.add_grasper(jaw_radius=-1.0), r"jaw_radius must be a finite value > 0 m"),
        (lambda s: s.add_probe(radius=float("nan")), r"probe radius must be a finite value > 0"),
        (lambda s: s.set_table(float("inf")), r"table height must be a finite number"),
        (lambda s: s.add_grasper().move_to([0, 0]), r"tool position must be 3 finite numbers"),
        (
            lambda s: s.add_grasper().move_to([0, 0, 0], np.eye(3) * 2),
            r"rotation must be a proper rotation",
        ),
    ],
)
def test_bad_set_up_is_refused_with_a_message(organ, call, message):
    sim = mc.Simulation(organ)
    with pytest.raises(SimulationError, match=message):
        call(sim)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"youngs_modulus": 0.0}, r"youngs_modulus must be a finite value > 0 Pa, got 0.0"),
        ({"poisson_ratio": 0.5}, r"poisson_ratio must be in \[0.25, 0.5\), got 0.5"),
        ({"poisson_ratio": 0.1}, r"poisson_ratio must be in \[0.25, 0.5\)"),
        ({"density": -1.0}, r"density must be a finite value > 0 kg/m\^3"),
        ({"damping": -1.0}, r"damping must be a finite rate >= 0 1/s"),
    ],
)
def test_bad_material_is_refused_with_a_message(kwargs, message):
    with pytest.raises(SimulationError, match=message):
        mc.Material(**kwargs)


def test_bad_solver_settings_and_boxes_are_refused(organ):
    with pytest.raises(SimulationError, match=r"substeps must be an integer >= 1, got 0"):
        mc.Simulation(organ, substeps=0)
    with pytest.raises(SimulationError, match=r"frame_dt must be a finite value > 0 s"):
        mc.Simulation(organ, frame_dt=0.0)
    with pytest.raises(SimulationError, match=r"Box upper .* is below lower"):
        mc.Box([0, 0, 0], [1, -1, 1])
    with pytest.raises(SimulationError, match=r"needs an Organ"):
        mc.Simulation("liver.organ")


def test_reset_returns_to_rest_and_opens_the_graspers(organ):
    sim = mc.Simulation(organ)
    grasper = sim.add_grasper(position=organ.sphere_centers[0])
    assert grasper.close() > 0
    sim.step(5)
    sim.reset()
    assert not grasper.is_closed and grasper.grasped_points.size == 0
    assert np.array_equal(sim.point_positions(), sim.model.point_rest_positions)
    assert sim.frame == 0 and sim.time == 0.0


def test_results_do_not_depend_on_the_thread_count(organ):
    """The parts are swept side by side in a fixed arithmetic order: one thread or several give
    the same bits (docs/deformation.md, Performance)."""
    import numba

    def run(threads: int) -> tuple[np.ndarray, np.ndarray]:
        numba.set_num_threads(threads)
        sim = mc.Simulation(organ)
        rest = sim.model.point_rest_positions
        top = rest[:, 1].max()
        sim.pin(region=mc.Box([-1.0, top - 0.01, -1.0], [1.0, top + 1.0, 1.0]))
        grasper = sim.add_grasper(position=rest[np.argmin(rest[:, 1])])
        grasper.close()
        grasper.move_to(rest[np.argmin(rest[:, 1])] + [0.0, -0.01, 0.0])
        sim.step(10)
        assert np.abs(sim.point_positions() - rest).max() > 1e-3  # it moved
        return sim.point_positions(), sim.surface_normals()

    default = numba.get_num_threads()
    try:
        one = run(1)
        many = run(max(2, default))
    finally:
        numba.set_num_threads(default)
    np.testing.assert_array_equal(one[0], many[0])
    np.testing.assert_array_equal(one[1], many[1])
