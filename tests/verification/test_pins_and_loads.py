"""Pins that hold their region's material and loads of a known force: the clamped surface stays
put, a load accelerates the organ by F / M and its work shows in the energy
(docs/deformation.md, "Pins hold material" and "Loads")."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import metacut as mc
from tests.reference.network_static import equilibrium

SOFT = mc.Material(youngs_modulus=5e3, poisson_ratio=0.45, density=1060.0, damping=10.0)


def _regions(organ: mc.Organ) -> dict[str, object]:
    """A box over the lowest 10 % in x, a ball at that end, and a spot on its surface."""
    vertices = organ.surface.vertices
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    upper = high + 0.01
    upper[0] = low[0] + 0.1 * (high[0] - low[0])
    end = vertices[np.argmin(vertices[:, 0])]
    return {
        "box": mc.Box(low - 0.01, upper),
        "balls": mc.Balls([end], [0.03]),
        "spot": mc.SurfaceSpot(end, 0.02),
    }


@pytest.mark.parametrize("kind", ["box", "balls", "spot"])
def test_a_hard_pin_holds_every_surface_vertex_in_its_region(small_organ, kind):
    """600 frames under gravity with a grasper pulling the free end 3 cm: the skinned vertices
    inside the region stay where they were, to the last bit (they follow the pin, not the
    spheres around them), while the rest of the organ moves by centimetres."""
    region = _regions(small_organ)[kind]
    sim = mc.Simulation(small_organ, material=SOFT)
    sim.pin(region=region)
    rest_points = sim.model.point_rest_positions
    tip = rest_points[np.argmax(rest_points[:, 0])]
    grasper = sim.add_grasper(jaw_radius=0.015, position=tip)
    assert grasper.close() > 0
    for frame in range(600):
        grasper.move_to(tip + np.array([0.03, -0.02, 0.0]) * min(1.0, frame / 300))
        sim.step()
    rest = small_organ.surface.vertices
    moved = np.linalg.norm(sim.surface_vertices() - rest, axis=1)
    inside = region.contains(rest)
    assert inside.sum() >= 3
    assert moved[inside].max() < 1e-9
    assert moved[~inside].max() > 0.02
    # The surface leaves the region without a step: the vertices one edge outside move a few
    # per cent of the largest move (measured 3.3, 2.4 and 4.1 % for box, balls and spot;
    # 19, 13 and 11 % with the spheres' maps alone up to the boundary, sim/skinning/pin_skin).
    faces = small_organ.surface.faces
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    rim = edges[inside[edges[:, 0]] & ~inside[edges[:, 1]], 1]
    assert moved[rim].max() < 0.08 * moved.max()


def test_a_load_accelerates_a_free_organ_by_force_over_mass(small_organ):
    """Newton's second law for the centre of mass: dv = F dt / M (the constraints conserve
    momentum exactly, and a spot load's point forces sum to F, docs/deformation.md)."""
    sim = mc.Simulation(small_organ, material=SOFT, gravity=(0.0, 0.0, 0.0))
    spot = _regions(small_organ)["spot"]
    force = np.array([0.02, 0.05, -0.01])
    load = sim.add_load(region=spot, force=force)
    mass = sim.model.total_mass
    sim.step(30)
    velocity = sim.linear_momentum() / mass
    assert velocity == pytest.approx(force * 30 * sim.frame_dt / mass, rel=0.01)
    # A changed or removed load acts from the next frame on.
    load.force = (0.0, 0.0, 0.04)
    before = sim.linear_momentum()
    sim.step()
    assert sim.linear_momentum() - before == pytest.approx(
        [0.0, 0.0, 0.04 * sim.frame_dt], abs=1e-12
    )
    load.remove()
    before = sim.linear_momentum()
    sim.step()
    assert np.abs(sim.linear_momentum() - before).max() < 1e-12
    assert sim.control.point_forces.shape == (0, 3)


def test_the_work_of_a_uniform_load_is_the_kinetic_energy_it_gives(small_organ):
    """A load spread by mass over the whole organ accelerates it rigidly: all its work goes
    into kinetic energy (symplectic Euler over n substeps gives W / KE = (n + 1) / n)."""
    sim = mc.Simulation(small_organ, material=SOFT, gravity=(0.0, 0.0, 0.0))
    everything = mc.Box([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])
    sim.add_load(region=everything, force=(0.0, 0.1, 0.0))
    sim.step(60)
    energy = sim.energy()
    assert energy["load_work"] > 0.0
    assert energy["kinetic"] == pytest.approx(energy["load_work"], rel=0.01)
    assert energy["elastic"] < 1e-9 * energy["load_work"]


def test_half_the_work_of_a_dead_load_is_stored_at_equilibrium(small_organ):
    """Clapeyron's theorem: a linear elastic body at rest under a dead load F stores
    U = F . u / 2, half the load's work (the other half is dissipated on the way). Checked on
    the model's exact equilibrium (``equilibrium``, no Laplacian term): ``energy()``'s elastic
    and pin terms against the loads' work ``sum_p f_p . u_p``. On the way there with the
    real-time solver the energy produced never exceeds the work done (``load_work``)."""
    regions = _regions(small_organ)
    vertices = small_organ.surface.vertices
    tip = mc.SurfaceSpot(vertices[np.argmax(vertices[:, 0])], 0.015)

    def loaded(**options) -> mc.Simulation:
        sim = mc.Simulation(small_organ, material=SOFT, gravity=(0.0, 0.0, 0.0), **options)
        sim.pin(region=regions["box"])
        sim.add_load(region=tip, force=(0.0, 1e-4, 0.0))  # linear: 0.01 N reads 5.4 here
        return sim

    sim = loaded(laplacian_weight=0.0)
    displacement = equilibrium(sim)
    sim.set_point_positions(sim.model.point_rest_positions + displacement)
    energy = sim.energy()
    work = float(np.einsum("ij,ij->", sim.control.point_forces, displacement))
    assert energy["pins"] > 0.0  # the attachments of spheres reaching into the box strain too
    assert (energy["elastic"] + energy["pins"]) / work == pytest.approx(0.5, abs=0.01)

    sim = loaded()
    for _ in range(6):
        sim.step(50)
        energy = sim.energy()
        produced = energy["kinetic"] + energy["elastic"] + energy["pins"] + energy["gravity"]
        assert 0.0 < produced <= energy["load_work"]


def test_a_spot_load_does_the_work_of_the_same_force_on_the_skinned_surface(small_organ):
    """Virtual work: for a small move du of the material points, the point forces of a spot
    load do the work that the force does on the skinned spot, ``F . sum_v a_v dv`` (shares
    ``a_v`` by area), to first order; the skin is moved by ``set_point_positions``. The
    difference is second order: 6e-4, 6e-5 and 6e-6 relative for moves of 1e-6, 1e-7 and
    1e-8 m (a wrong term would leave an O(1) difference at every size)."""
    sim = mc.Simulation(small_organ, material=SOFT)
    spot = _regions(small_organ)["spot"]
    force = np.array([0.3, -0.2, 0.5])
    load = sim.add_load(region=spot, force=force)
    rest = sim.model.point_rest_positions
    rest_vertices = small_organ.surface.vertices
    inside = np.flatnonzero(spot.contains(rest_vertices))
    corners = rest_vertices[small_organ.surface.faces]
    face_areas = 0.5 * np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    areas = np.bincount(
        small_organ.surface.faces.ravel(), np.repeat(face_areas / 3, 3), len(rest_vertices)
    )[inside]
    shares = areas / areas.sum()
    rng = np.random.default_rng(3)
    for _ in range(3):
        move = rng.normal(size=rest.shape) * 1e-8
        sim.set_point_positions(rest + move)
        surface_work = force @ (shares @ (sim.surface_vertices()[inside] - rest_vertices[inside]))
        point_work = np.einsum("qij,j,qi->", load.matrices, force, move[load.points])
        assert point_work == pytest.approx(surface_work, rel=1e-4)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda s, r: s.add_load(region=r["spot"], force=(0.0, float("nan"), 0.0)),
            r"load force must be 3 finite numbers",
        ),
        (lambda s, r: s.add_load(region=r["spot"], force=(1.0, 2.0)), r"load force must be 3"),
        (lambda s, r: s.add_load(region=(0.0, 0.0, 0.0), force=(1, 0, 0)), r"load region must be"),
        (
            lambda s, r: s.add_load(region=mc.Box([5, 5, 5], [6, 6, 6]), force=(1, 0, 0)),
            r"load region box .* holds no material point",
        ),
        (
            lambda s, r: s.add_load(region=mc.SurfaceSpot([5, 5, 5], 0.01), force=(1, 0, 0)),
            r"load region surface spot .* holds no surface vertex \(the nearest is .* m away\)",
        ),
        (
            lambda s, r: s.pin(region=mc.SurfaceSpot([5, 5, 5], 0.01)),
            r"pin region surface spot .* holds no material",
        ),
        (lambda s, r: setattr(s.add_load(region=r["box"], force=(1, 0, 0)), "force", [1, 2]), r"3"),
        (lambda s, r: mc.SurfaceSpot([0, 0, 0], -0.01), r"radius must be a finite value > 0 m"),
        (lambda s, r: mc.Balls([[0, 0, 0]], [-0.01]), r"as many radii > 0 m as centres"),
    ],
)
def test_bad_loads_and_regions_are_refused_with_a_message(small_organ, call, message):
    sim = mc.Simulation(small_organ)
    with pytest.raises(mc.SimulationError, match=message):
        call(sim, _regions(small_organ))


def test_a_load_removed_twice_is_refused(small_organ):
    sim = mc.Simulation(small_organ)
    load = sim.add_load(region=_regions(small_organ)["box"], force=(0.0, 1.0, 0.0))
    load.remove()
    with pytest.raises(mc.SimulationError, match=r"this load was already removed"):
        load.remove()


_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(-3, 3),
    st.text(max_size=3),
    st.none(),
)
_VALUES = st.one_of(
    _NUMBERS, st.lists(_NUMBERS, max_size=4), st.lists(st.lists(_NUMBERS, max_size=4), max_size=3)
)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(kind=st.sampled_from(["box", "balls", "spot"]), first=_VALUES, second=_VALUES, force=_VALUES)
def test_any_region_or_force_is_taken_or_refused_with_a_message(
    small_organ, kind, first, second, force
):
    """Whatever a user passes as a region's two fields and as a load's force, the result is a
    load or a SimulationError, never another exception."""
    sim = _sim_for_bad_input(small_organ)
    try:
        region = {"box": mc.Box, "balls": mc.Balls, "spot": mc.SurfaceSpot}[kind](first, second)
        load = sim.add_load(region=region, force=force)
    except mc.SimulationError:
        return
    assert np.isfinite(load.force).all() and load.force.shape == (3,)
    assert np.isfinite(sim.control.point_forces).all()


_SIMULATIONS: dict[int, mc.Simulation] = {}


def _sim_for_bad_input(organ: mc.Organ) -> mc.Simulation:
    """One simulation per organ for the property test (its loads are taken off each time)."""
    sim = _SIMULATIONS.setdefault(id(organ), mc.Simulation(organ))
    for load in list(sim.loads):
        load.remove()
    return sim
