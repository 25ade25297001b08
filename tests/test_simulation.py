"""The Simulation facade: set-up, read-out and clear errors on bad input."""

from __future__ import annotations

import numpy as np
import pytest

import metacut as mc
from metacut.errors import SimulationError
from metacut.simulation import HELD_LINK_FLOOR


@pytest.fixture(scope="module")
def organ() -> mc.Organ:
    return mc.default_organ(spheres=60)


def test_read_out_shapes_units_and_stage_timers(organ):
    sim = mc.Simulation(organ)
    grasper = sim.add_grasper()
    assert grasper.force.shape == (3,) and np.all(grasper.force == 0.0)
    sim.step(2)
    assert sim.frame == 2 and sim.time == pytest.approx(2.0 / 60.0)
    assert set(sim.timers) == {"instruments", "solver", "skinning"}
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
    assert box.points.size > 0
    assert np.all(np.abs(rest[box.points] - centre) <= 0.005)
    sim.step()
    assert np.array_equal(sim.point_positions()[pin.points], rest[pin.points])
    pin.move_by([0.0, 0.01, 0.0])
    sim.step()
    assert np.allclose(sim.point_positions()[pin.points], rest[pin.points] + [0.0, 0.01, 0.0])
    chosen = sim.pin(points=[7, 2, 7])
    assert chosen.points.tolist() == [2, 7]
    sim.step()
    assert np.array_equal(sim.point_positions()[[2, 7]], rest[[2, 7]])


def test_a_hard_region_pin_holds_the_links_that_cross_into_it(organ):
    sim = mc.Simulation(organ)
    unpinned = sim.model.link_compliances.copy()
    rest = sim.model.point_rest_positions
    top = rest[:, 1].max()
    box = mc.Box([-1.0, top - 0.02, -1.0], [1.0, top + 1.0, 1.0])
    pin = sim.pin(region=box)
    held = np.zeros(sim.model.point_count, dtype=bool)
    held[pin.points] = True
    links = sim.model.link_points
    crossing = held[links[:, 0]] != held[links[:, 1]]
    assert 0 < crossing.sum() < len(links)
    # The free part of each crossing link: measured along it, independently of the pin code.
    t = (np.arange(1000) + 0.5) / 1000
    span = rest[links[crossing, 1]] - rest[links[crossing, 0]]
    heights = rest[links[crossing, 0], 1][:, None] + span[:, 1][:, None] * t[None, :]
    free = (heights < top - 0.02).mean(axis=1)
    expected = unpinned[crossing] * np.maximum(free, HELD_LINK_FLOOR)
    assert sim.model.link_compliances[crossing] == pytest.approx(expected, rel=0.07)
    assert np.array_equal(sim.model.link_compliances[~crossing], unpinned[~crossing])
    assert sim.solver.model is sim.model
    pin.move_by([0.0, 0.01, 0.0])
    assert sim.model.link_compliances[crossing] == pytest.approx(expected, rel=0.07)
    # A soft pin, and a pin by points or spheres, hold points, not a region's material.
    for kwargs in ({"region": box, "compliance": 1e-3}, {"points": pin.points}, {"spheres": [0]}):
        other = mc.Simulation(organ)
        other.pin(**kwargs)
        assert np.array_equal(other.model.link_compliances, unpinned)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda s: s.pin(region=mc.Box([5, 5, 5], [6, 6, 6])), r"holds no material point"),
        (lambda s: s.pin(), r"exactly one of region"),
        (lambda s: s.pin(spheres=[10_000]), r"pin spheres must be indices in \[0, 60\)"),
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
