"""Volume cuts with the scalpel (docs/cutting.md): separation, exact mass, a stress-free rest
state after the stroke, pieces that move on their own, and a cut organ that saves and loads."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import metacut as mc
from metacut.errors import OrganFileError
from metacut.geometry.node_lattice import connected_pieces
from metacut.geometry.sphere_graph import adjacency_csr, laplacian_rest
from metacut.io.surface_mesh import triangle_quality
from tests.verification.conftest import (
    QUALITY_FLOOR,
    assert_pieces_closed,
    assert_two_pieces_split_by_plane,
    box_organ,
    largest_force_from_rest,
)

LENGTH, HEIGHT, WIDTH = 0.1, 0.04, 0.04
CUT_X = 0.5 * LENGTH + 0.0013


@pytest.fixture(scope="module")
def box() -> mc.Organ:
    return box_organ(LENGTH, HEIGHT, WIDTH, spheres=120)


def _through_cut(
    sim: mc.Simulation, frames: int = 20, below: float = 0.03, wait: bool = True
) -> mc.Scalpel:
    """A vertical blade from ``below`` under the box to 3 cm over it sweeps across its width
    at x = CUT_X (``wait``: as ``Scalpel.lift``)."""
    scalpel = sim.add_scalpel(length=HEIGHT + 0.03 + below)
    start = np.array([CUT_X, -0.5 * HEIGHT - below, -0.5 * WIDTH - 0.01])
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    for frame in range(frames):
        scalpel.move_to(start + np.array([0.0, 0.0, (WIDTH + 0.02) * (frame + 1) / frames]))
        sim.step()
    scalpel.lift(wait=wait)
    return scalpel


def test_a_planar_through_cut_makes_two_pieces_with_no_link_across(box: mc.Organ) -> None:
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    _through_cut(sim)
    assert_two_pieces_split_by_plane(sim, box, CUT_X)
    assert sim.organ.cut_triangles.shape[0] > 0


def test_a_finish_spread_over_frames_gives_the_same_cut_organ(box: mc.Organ) -> None:
    """``lift(wait=False)``: the finish runs a stage per frame while the nodes go on moving;
    the cut organ is the one a waiting lift makes, array for array, and the swap sets
    nothing moving (the box is cut at rest, with no gravity)."""
    waited = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    _through_cut(waited)
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    _through_cut(sim, wait=False)
    stages = 1
    while sim.finishing:
        sim.step()
        stages += 1
    assert stages >= 6
    for name in ("sphere_centers", "sphere_radii", "sphere_masses", "link_pairs", "skin_weights"):
        np.testing.assert_array_equal(getattr(sim.organ, name), getattr(waited.organ, name))
    mass = box.sphere_masses.sum()
    assert abs(sim.model.point_masses.sum() - mass) <= 1e-12 * mass
    assert len(sim.pieces()) == 2
    sim.step(10)
    assert float(np.linalg.norm(sim.state.point_velocities, axis=1).max()) < 1e-6


def test_pressing_during_a_spread_finish_completes_it_first(box: mc.Organ) -> None:
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    scalpel = _through_cut(sim, wait=False)
    assert sim.finishing
    scalpel.press()
    assert not sim.finishing
    assert sim.organ.cut_triangles.shape[0] > 0
    scalpel.lift()
    assert len(sim.pieces()) == 2


def test_a_new_instrument_during_a_spread_finish_completes_it_first(box: mc.Organ) -> None:
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    _through_cut(sim, wait=False)
    assert sim.finishing
    grasper = sim.add_grasper()
    assert not sim.finishing and len(sim.pieces()) == 2
    assert sim.control.tool_positions.shape == (2, 3) and grasper.index == 1


def test_after_the_stroke_the_rest_state_is_stress_free(box: mc.Organ) -> None:
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    _through_cut(sim)
    assert largest_force_from_rest(sim) < 1e-8


def test_a_piece_pinned_nowhere_falls_onto_the_table(box: mc.Organ) -> None:
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    sim.pin(region=mc.Box((-1.0, -1.0, -1.0), (0.02, 1.0, 1.0)))
    table = -0.5 * HEIGHT - 0.05
    sim.set_table(table)
    _through_cut(sim)
    sim.control.gravity = np.array([0.0, -9.81, 0.0])
    sim.step(90)
    pieces = sim.pieces()
    assert len(pieces) == 2
    x = sim.state.point_positions
    rest = sim.model.point_rest_positions
    centres = sim.model.sphere_centre_points
    for piece in pieces:
        held = rest[centres[piece.spheres], 0].mean() < CUT_X
        lowest = x[centres[piece.spheres], 1].min()
        if held:
            assert lowest > table + 0.02  # still hangs from its pin
        else:
            assert lowest < table + 0.015  # lies on the table (sphere radii above it)


def test_a_through_cut_of_a_hanging_organ_separates_it(box: mc.Organ) -> None:
    """The box hangs from one end and swings down while it is cut (its far end ~8 cm low at
    the blade's plane): a blade reaching 15 cm under it cuts it in two, since the blade maps
    to rest through the nodes' rotations."""
    sim = mc.Simulation(box)
    sim.pin(region=mc.Box((-1.0, -1.0, -1.0), (0.02, 1.0, 1.0)))
    _through_cut(sim, below=0.15)
    assert len(sim.pieces()) == 2
    # The cut organ starts near its constraints, so the swap kicks nothing: placed by the node
    # groups across the cut and unsettled, 477 links came out over 2.5x (the worst 171x).
    # Measured: 1 link over 2.5x, 4.2x (inside a new 2.2 mm sphere; 3.5x before the band's
    # edge was widened, 2.7x with couplings to two spheres).
    model, x = sim.model, sim.state.point_positions
    live = np.isfinite(model.link_compliances) & (model.link_rest_lengths > 0)
    ends = model.link_points[live]
    stretch = np.linalg.norm(x[ends[:, 0]] - x[ends[:, 1]], axis=1) / model.link_rest_lengths[live]
    assert np.count_nonzero(stretch > 2.5) <= 5
    assert stretch.max() < 5.0


def test_a_blade_that_misses_part_of_a_swinging_organ_leaves_it_whole(box: mc.Organ) -> None:
    """The same swing with a blade reaching only 3 cm under the box at rest: the section at
    the blade's plane hangs down to y = -8 cm, below the blade's lowest point (-5 cm), so
    the tissue under the blade stays joined and the organ stays one piece."""
    sim = mc.Simulation(box)
    sim.pin(region=mc.Box((-1.0, -1.0, -1.0), (0.02, 1.0, 1.0)))
    _through_cut(sim)
    assert len(sim.pieces()) == 1


def test_an_incision_that_ends_inside_leaves_one_piece_and_stays_stable(box: mc.Organ) -> None:
    sim = mc.Simulation(box)
    sim.pin(region=mc.Box((-1.0, -1.0, -1.0), (0.02, 1.0, 1.0)))
    scalpel = sim.add_scalpel(length=0.04)
    start = np.array([CUT_X, 0.5 * HEIGHT - 0.015, -0.5 * WIDTH - 0.01])
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    for frame in range(15):
        scalpel.move_to(start + np.array([0.0, 0.0, 0.03 * (frame + 1) / 15]))
        sim.step()
        assert np.isfinite(sim.state.point_positions).all()
    # (On this box no node loses a neighbour to the cut; the crack front's soundness is
    # checked on the default organ, tests/verification/test_cut_scenarios.py.)
    scalpel.lift()
    assert len(sim.pieces()) == 1
    sim.step(120)
    assert np.isfinite(sim.state.point_positions).all()
    assert len(sim.pieces()) == 1


def test_a_long_stroke_turns_the_nodes_behind_it_back_into_spheres(
    box: mc.Organ, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With room for 150 nodes, a through-cut along the box's whole length renews its region
    as it goes: the node count stays bounded, the cut goes through and mass is exact."""
    monkeypatch.setattr("metacut.scalpel.MAX_STROKE_NODES", 150)
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    scalpel = sim.add_scalpel(length=HEIGHT + 0.06)
    # blade vertical, edge along +x, in the plane z = 0.0013 (not on a lattice plane)
    rotation = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    start = np.array([-0.01, -0.5 * HEIGHT - 0.03, 0.0013])
    scalpel.move_to(start, rotation)
    sim.step()
    scalpel.press()
    counts = []
    for frame in range(30):
        scalpel.move_to(start + np.array([(LENGTH + 0.02) * (frame + 1) / 30, 0.0, 0.0]), rotation)
        sim.step()
        counts.append(sim._stroke.region.node_count)
    scalpel.lift()
    renewals = len(sim.stroke_seconds) - 1
    assert renewals >= 2
    assert max(counts) <= 150 + 200  # one frame's band at most past the bound
    assert len(sim.pieces()) == 2
    mass = box.sphere_masses.sum()
    assert abs(sim.model.point_masses.sum() - mass) <= 1e-12 * mass
    model = sim.model
    rest = model.point_rest_positions
    live = model.link_points[np.isfinite(model.link_compliances)]
    side = rest[:, 2] >= 0.0013
    assert np.count_nonzero(side[live[:, 0]] != side[live[:, 1]]) == 0


def test_the_blade_feels_the_cut_against_its_motion(box: mc.Organ) -> None:
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    scalpel = sim.add_scalpel(length=HEIGHT + 0.06, toughness=200.0)
    start = np.array([CUT_X, -0.5 * HEIGHT - 0.03, -0.5 * WIDTH - 0.01])
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    forces = []
    for frame in range(20):
        scalpel.move_to(start + np.array([0.0, 0.0, (WIDTH + 0.02) * (frame + 1) / 20]))
        sim.step()
        forces.append(scalpel.force)
    scalpel.lift()
    forces = np.array(forces)
    inside = np.linalg.norm(forces, axis=1) > 0.0
    assert inside.sum() >= 10
    assert (forces[inside, 2] < 0.0).all()  # the blade moves +z
    # toughness x depth: the whole blade height inside the box is the box's height.
    assert np.abs(forces[inside, 2]).max() == pytest.approx(200.0 * HEIGHT, rel=0.35)


def test_a_cut_organ_saves_and_loads_exactly(box: mc.Organ, tmp_path) -> None:
    sim = mc.Simulation(box, gravity=(0.0, 0.0, 0.0))
    _through_cut(sim)
    cut = sim.organ
    path = tmp_path / "cut.organ"
    cut.save(path)
    again = mc.load_organ(path)
    names = ("sphere_centers", "sphere_radii", "sphere_masses", "link_pairs", "cut_triangles")
    for name in (*names, "link_diagonals"):
        assert np.array_equal(getattr(again, name), getattr(cut, name))
    assert (cut.link_diagonals == -1).any()  # the cut's new pairs, chosen when built
    resumed = mc.Simulation(again, gravity=(0.0, 0.0, 0.0))
    # the same body: every point link, with its compliance, as the simulation cut it
    assert np.array_equal(resumed.model.link_points, sim.model.link_points)
    assert np.array_equal(resumed.model.link_compliances, sim.model.link_compliances)
    assert len(resumed.pieces()) == 2
    resumed.step(5)
    assert np.isfinite(resumed.state.point_positions).all()
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(OrganFileError, match="truncated or corrupt"):
        mc.load_organ(path)


@pytest.fixture(scope="module")
def small_liver() -> mc.Organ:
    return mc.default_organ(spheres=150)


STROKE = st.fixed_dictionaries(
    {
        "heading": st.floats(0.0, 2.0 * np.pi),
        "bend": st.floats(-3.0, 3.0),  # turn over the stroke, rad: curved paths
        "tilt": st.floats(-0.6, 0.6),
        "depth": st.floats(0.01, 0.08),
        "travel": st.floats(0.02, 0.2),
        "frames": st.integers(3, 12),  # speed: the same travel over fewer frames is faster
    }
)


def _random_stroke(
    sim: mc.Simulation, scalpel: mc.Scalpel, tip: np.ndarray, stroke: dict
) -> np.ndarray:
    """One stroke from ``tip`` along a circular arc; returns the blade tip per frame."""
    scalpel.length = stroke["depth"]
    frames, tilt = stroke["frames"], stroke["tilt"]
    tips = []
    for frame in range(frames + 1):
        t = frame / frames
        heading = stroke["heading"] + stroke["bend"] * t
        direction = np.array([np.cos(heading), 0.0, np.sin(heading)])
        if abs(stroke["bend"]) > 1e-9:
            arc = stroke["travel"] / stroke["bend"]
            offset = arc * np.array(
                [
                    np.sin(heading) - np.sin(stroke["heading"]),
                    0.0,
                    np.cos(stroke["heading"]) - np.cos(heading),
                ]
            )
        else:
            offset = stroke["travel"] * t * direction
        axis = np.array([np.sin(tilt) * -direction[2], np.cos(tilt), np.sin(tilt) * direction[0]])
        rotation = np.column_stack([np.cross(axis, -direction), axis, -direction])
        tips.append(tip + offset)
        scalpel.move_to(tips[-1], rotation)
        sim.step()
        if frame == 0:
            scalpel.press()
    scalpel.lift()
    return np.array(tips)


@settings(
    max_examples=100,
    deadline=None,
    derandomize=True,  # the same 200 strokes on every run (CI), besides the pinned example
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@example(  # found by hypothesis: a 0.66 mm sphere fitted against the first cut exploded
    start=(-0.19907292092208917, -0.3790706295574994, 0.22915469154062618),
    first={
        "heading": 4.632507649198508,
        "bend": -0.3718788917102538,
        "tilt": 0.16313746056998957,
        "depth": 0.04575236886998531,
        "travel": 0.0745107119290259,
        "frames": 3,
    },
    second={
        "heading": 3.1667022862716263,
        "bend": 2.249269944127944,
        "tilt": 0.0,
        "depth": 0.04,
        "travel": 0.049047422990516946,
        "frames": 5,
    },
    cross_at=0.25,
)
@given(
    start=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    first=STROKE,
    second=STROKE,
    cross_at=st.floats(0.0, 1.0),
)
def test_random_strokes_conserve_mass_and_never_fail(
    small_liver: mc.Organ, start, first, second, cross_at
) -> None:
    """200 random strokes in all (100 examples of two): curved, tilted, of any depth and
    speed, the second through a point of the first's path (it crosses or runs along the cut).
    No gravity: the pieces stay where they are, and a fast point is an explosion."""
    sim = mc.Simulation(small_liver, gravity=(0.0, 0.0, 0.0))
    rest = sim.model.point_rest_positions
    low, high = rest.min(axis=0), rest.max(axis=0)
    centre, half = 0.5 * (low + high), 0.5 * (high - low)
    tip = centre + np.asarray(start) * half
    scalpel = sim.add_scalpel()
    mass = small_liver.sphere_masses.sum()
    tips = _random_stroke(sim, scalpel, tip, first)
    _check_after_stroke(sim, mass)
    # halfway along its own path the second stroke meets the first's
    heading = np.array([np.cos(second["heading"]), 0.0, np.sin(second["heading"])])
    tip = tips[round(cross_at * (len(tips) - 1))] - 0.5 * second["travel"] * heading
    _random_stroke(sim, scalpel, tip, second)
    _check_after_stroke(sim, mass)


def _check_after_stroke(sim: mc.Simulation, mass: float) -> None:
    # Every sphere starts from near its rest shape: its extent points within 1.5x their rest
    # distance from its centre (torn nodes once placed new spheres' points 8x apart).
    model, x = sim.model, sim.state.point_positions
    points, rest = model.sphere_points, model.point_rest_positions
    spans = np.linalg.norm(x[points[:, 1:]] - x[points[:, :1]], axis=2)
    rest_spans = np.linalg.norm(rest[points[:, 1:]] - rest[points[:, :1]], axis=2)
    assert (spans / rest_spans).max() < 1.5
    sim.step(5)
    assert abs(sim.model.point_masses.sum() - mass) <= 1e-12 * mass
    assert np.isfinite(sim.state.point_positions).all()
    assert np.abs(sim.state.point_velocities).max() < 1.0  # m/s: no explosion
    assert sim._stroke is None and sim.model.point_count == 5 * sim.model.sphere_count
    # The cut surface: every piece closed and manifold (a thin slice between two strokes that
    # separates no sphere is a surface component of its own, skinned to its neighbour's
    # spheres: several components, each closed), no triangle under the quality floor. What
    # does not hold yet for every stroke (a skin left closed, vertices of a sphere-less slice
    # bound across a cut) is counted by bench/cut_surface_fuzz.py.
    assert_pieces_closed(sim, components=None)
    surface = sim.organ.surface
    assert triangle_quality(surface.vertices, surface.faces).min() > QUALITY_FLOOR


def _split_without_a_cut(organ: mc.Organ, x: float) -> mc.Organ:
    """``organ`` with every sphere link across the plane at ``x`` removed and no swept surface
    there: two pieces touching in rest (as merges and lumps can leave them in a long
    dissection)."""
    side = organ.sphere_centers[:, 0] < x
    keep = side[organ.link_pairs[:, 0]] == side[organ.link_pairs[:, 1]]
    links = organ.link_pairs[keep]
    offsets, neighbors = adjacency_csr(links, len(organ.sphere_radii))
    return replace(
        organ,
        link_pairs=links,
        link_rest_lengths=organ.link_rest_lengths[keep],
        sphere_neighbor_offsets=offsets,
        sphere_neighbor_indices=neighbors,
        sphere_laplacian_rest=laplacian_rest(organ.sphere_centers, offsets, neighbors),
        sphere_shells=connected_pieces(len(organ.sphere_radii), links)[0],
        link_diagonals=None if organ.link_diagonals is None else organ.link_diagonals[keep],
    )


def test_a_stroke_never_joins_two_pieces_that_touch_in_rest(box: mc.Organ) -> None:
    """Two pieces touching in rest at x = L/2, with no swept surface between them, the right
    one moved 30 cm away; a shallow stroke along x across both: the new spheres of either
    side stay in their piece (joined, the two pieces 30 cm apart blew up in the soak)."""
    organ = _split_without_a_cut(box, 0.5 * LENGTH)
    sim = mc.Simulation(organ, gravity=(0.0, 0.0, 0.0))
    assert len(sim.pieces()) == 2
    right = np.isin(
        sim.model.point_spheres, np.flatnonzero(organ.sphere_centers[:, 0] >= 0.5 * LENGTH)
    )
    sim.state.point_positions[right] += np.array([0.0, 0.3, 0.0])
    sim.step()
    scalpel = sim.add_scalpel(length=0.05)
    start = np.array([-0.01, 0.5 * HEIGHT - 0.015, 0.003])
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    for frame in range(12):
        scalpel.move_to(start + np.array([(LENGTH + 0.02) * (frame + 1) / 12, 0.0, 0.0]))
        sim.step()
    scalpel.lift()
    pieces = sim.pieces()
    assert len(pieces) == 2
    x = sim.state.point_positions
    for piece in pieces:
        heights = x[sim.model.sphere_centre_points[piece.spheres], 1]
        assert heights.max() - heights.min() < 0.1  # never across the 30 cm gap
    mass = box.sphere_masses.sum()
    assert abs(sim.model.point_masses.sum() - mass) <= 1e-12 * mass
    sim.step(30)
    assert float(np.linalg.norm(sim.state.point_velocities, axis=1).max()) < 0.1


def test_each_piece_keeps_its_own_volume(box: mc.Organ) -> None:
    """Two pieces touching in rest; one squeezed to 0.95 of its size, the other at rest: the
    volume term restores the squeezed piece's volume and leaves the other alone (with one
    term over both, the piece at rest swelled to make up the other's loss)."""
    organ = _split_without_a_cut(box, 0.5 * LENGTH)
    sim = mc.Simulation(organ, gravity=(0.0, 0.0, 0.0))
    left = np.isin(
        sim.model.point_spheres, np.flatnonzero(organ.sphere_centers[:, 0] < 0.5 * LENGTH)
    )
    x = sim.state.point_positions
    centre = x[left].mean(axis=0)
    x[left] = centre + 0.95 * (x[left] - centre)
    rest_right = x[~left].copy()
    solver = sim.solver
    model = sim.model
    shells = model.point_shells[model.sphere_centre_points]
    squeezed_shell = shells[organ.sphere_centers[:, 0] < 0.5 * LENGTH][0]
    assert len(np.unique(shells)) == 2

    def volume_change(positions: np.ndarray) -> np.ndarray:
        """Each shell's sum of V_i (det F_i - det F_i0), m^3."""
        owner = np.repeat(np.arange(model.sphere_count), np.diff(model.cluster_offsets))
        terms = positions[model.cluster_points][:, :, None] * model.cluster_shape[:, None, :]
        gradients = np.zeros((model.sphere_count, 3, 3))
        np.add.at(gradients, owner, terms)
        change = np.linalg.det(gradients) - solver._rest_dets
        return np.bincount(shells, model.cluster_volumes * change)

    squeezed = volume_change(x)[squeezed_shell]
    sim.step(3)
    assert np.abs(sim.state.point_positions[~left] - rest_right).max() < 1e-12
    assert abs(volume_change(sim.state.point_positions)[squeezed_shell]) < 0.7 * abs(squeezed)
