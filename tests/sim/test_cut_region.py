"""The first tier of a cut (``metacut.sim.cutting.node_region``): nodes in a band around the
blade, mass moved exactly, every link the swept surface crosses removed."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import metacut as mc
from metacut import scalpel as scalpel_module
from metacut.scalpel import Stroke
from metacut.sim.cutting import node_region
from metacut.sim.cutting.cutter import Cutter
from metacut.sim.cutting.node_region import COUPLING_SLOTS
from metacut.sim.cutting.pieces import body_pieces
from metacut.sim.xpbd.solver_xpbd import SolverXPBD


@pytest.fixture(scope="module")
def organ() -> mc.Organ:
    return mc.default_organ(spheres=150)


def _stroke(
    organ: mc.Organ, depth: float, frames: int = 30, turn: float | None = None
) -> tuple[Stroke, np.ndarray, float]:
    """A straight stroke along +x across the organ at z = mid + 3 mm: a blade from ``depth``
    below the organ's top upward (through-cut when ``depth`` exceeds its height). With
    ``turn`` (m), the blade steps over by that much in z and comes back along -x, in the same
    stroke, cutting off a sliver."""
    sim = mc.Simulation(organ)
    rest = sim.model.point_rest_positions
    lower, upper = rest.min(axis=0), rest.max(axis=0)
    z = 0.5 * (lower[2] + upper[2]) + 0.003
    scalpel = sim.add_scalpel(length=depth + 0.05)
    start = np.array([lower[0] - 0.01, upper[1] - depth, z])
    scalpel.move_to(start)
    stroke = Stroke(sim, scalpel, Cutter(organ, 0.005, 0.01))
    extra = stroke.region.capacity
    state = sim.state
    state.point_positions = np.concatenate([state.point_positions, np.zeros((extra, 3))])
    state.point_velocities = np.concatenate([state.point_velocities, np.zeros((extra, 3))])
    travel = upper[0] - lower[0] + 0.02
    path = [start + np.array([travel * (frame + 1) / frames, 0.0, 0.0]) for frame in range(frames)]
    if turn is not None:
        path += [path[-1] + np.array([0.0, 0.0, turn * (k + 1) / 3]) for k in range(3)]
        path += [path[-1] - np.array([travel * (f + 1) / frames, 0.0, 0.0]) for f in range(frames)]
    for tip in path:
        scalpel.move_to(tip)
        stroke.frame(sim)
    return stroke, rest, z


def test_a_through_cut_leaves_two_pieces_and_no_link_across(organ: mc.Organ) -> None:
    stroke, _, z = _stroke(organ, depth=0.2)
    model = stroke.free_model
    region = stroke.region
    assert model.point_masses.sum() == pytest.approx(organ.sphere_masses.sum(), rel=1e-12)
    rest = model.point_rest_positions
    live = model.link_points[np.isfinite(model.link_compliances)]
    side = rest[:, 2] >= z
    assert np.count_nonzero(side[live[:, 0]] != side[live[:, 1]]) == 0
    active = np.flatnonzero(region.node_active)
    owner = np.repeat(region.node_points[active], region.neighbors.shape[1])
    other = region.neighbors[active].ravel()
    valid = other >= 0
    assert np.count_nonzero(side[owner[valid]] != side[other[valid]]) == 0
    pieces = body_pieces(model, region.node_points, region.neighbors)
    assert len(pieces) == 2
    assert sum(p.mass for p in pieces) == pytest.approx(organ.sphere_masses.sum(), rel=1e-12)
    assert region.node_count > 100


def test_a_shallow_incision_keeps_one_piece_and_nodes_stay_in_the_band(organ: mc.Organ) -> None:
    stroke, _, z = _stroke(organ, depth=0.015)
    region = stroke.region
    pieces = body_pieces(stroke.free_model, region.node_points, region.neighbors)
    assert len(pieces) == 1
    rest = stroke.free_model.point_rest_positions[region.node_points[region.node_active]]
    # Nodes only near the blade (band 1 cm, plus whole small spheres).
    assert np.abs(rest[:, 2] - z).max() < 0.035
    converted = region.node_count * 0.005**3
    assert converted < 0.4 * stroke.free_model.total_mass / stroke.free_model.density


@pytest.mark.parametrize("rounds", [1, 3])
def test_every_active_node_keeps_shape_vectors_that_sum_to_zero(
    organ: mc.Organ, rounds: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``d_i = -sum_j d_j`` for every node after every edit, however the merges cascade: stale
    shape vectors (a neighbour merged away after the last rebuild) no longer sum to zero and
    push the whole body (a soak stroke gained 7e-4 kg m/s of momentum a frame from three such
    nodes). After the last round of merges, their neighbours must still be rebuilt."""
    monkeypatch.setattr(node_region, "MERGE_ROUNDS", rounds)
    stroke, _, _ = _stroke(organ, depth=0.03, turn=0.006)
    region = stroke.region
    assert region.merged > 100  # the sliver's nodes merged, so their neighbours changed
    active = np.flatnonzero(region.node_active)
    valid = region.neighbors[active] >= 0
    sums = (region.shape[active] * valid[..., None]).sum(axis=1) + region.self_shape[active]
    scale = np.abs(region.self_shape[active]).max()
    assert np.abs(sums).max() <= 1e-12 * scale
    assert np.abs(region.shape[active] * ~valid[..., None]).max() == 0.0
    # merged nodes are gone for good: no live coupling of theirs, even after their spheres
    # gave more material (which rescales couplings from the base compliances)
    gone = np.flatnonzero(~region.node_active[: region.used] & ~region.lumps[: region.used])
    links = region.coupling_base + gone[:, None] * COUPLING_SLOTS + np.arange(COUPLING_SLOTS)
    assert not np.isfinite(stroke.free_model.link_compliances[links]).any()


def _cutting_sim(organ: mc.Organ) -> tuple[mc.Simulation, mc.Scalpel, list[np.ndarray]]:
    """A simulation pressing a blade 2 cm deep into the organ, and the blade's path (12 frames
    along +x; no gravity)."""
    sim = mc.Simulation(organ, gravity=(0.0, 0.0, 0.0))
    rest = sim.model.point_rest_positions
    lower, upper = rest.min(axis=0), rest.max(axis=0)
    start = np.array([lower[0] - 0.01, upper[1] - 0.02, 0.5 * (lower[2] + upper[2]) + 0.003])
    scalpel = sim.add_scalpel(length=0.07)
    scalpel.move_to(start)
    sim.step()
    scalpel.press()
    path = [start + np.array([0.01 * (k + 1), 0.0, 0.0]) for k in range(12)]
    return sim, scalpel, path


def _cut_arrays(sim: mc.Simulation) -> dict[str, np.ndarray]:
    region, model, state = sim._stroke.region, sim.model, sim.state
    return {
        "positions": state.point_positions.copy(),
        "velocities": state.point_velocities.copy(),
        "masses": model.point_masses.copy(),
        "rest": model.point_rest_positions.copy(),
        "compliances": model.link_compliances.copy(),
        "link_points": model.link_points.copy(),
        "volume_compliances": model.volume_compliances.copy(),
        "cluster_shape": model.cluster_shape.copy(),
        "neighbors": region.neighbors.copy(),
        "active": region.node_active.copy(),
        "shape": region.shape[region.node_active].copy(),
        "site_nodes": region.site_nodes.copy(),
        "triangles": sim._cutter.sweep.triangles.copy(),
    }


def test_a_failed_cut_frame_keeps_the_last_good_state_and_the_cut_goes_on(
    organ: mc.Organ, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An edit failing half way through a frame (after nodes were added and links cut) leaves
    the body, the region and the swept surface as before the frame: stepping that frame again
    gives, bit for bit, what a simulation without the failure has."""
    plain, plain_scalpel, path = _cutting_sim(organ)
    failing, failing_scalpel, _ = _cutting_sim(organ)
    for tip in path[:6]:
        for sim, scalpel in ((plain, plain_scalpel), (failing, failing_scalpel)):
            scalpel.move_to(tip)
            sim.step()
    before = _cut_arrays(failing)
    region = failing._stroke.region
    nodes, used = region.node_count, region.used
    used_at_failure = []

    def fail(*args: object) -> None:
        used_at_failure.append(region.used)
        raise RuntimeError("injected")

    monkeypatch.setattr(region, "_rebuild_shapes", fail)
    failing_scalpel.move_to(path[6])
    with pytest.raises(mc.SimulationError, match=r"injected.*as it was before the frame"):
        failing.step()
    assert used_at_failure[0] > used > 0  # the frame had added nodes when it failed
    assert region.used == used and region.node_count == nodes
    after = _cut_arrays(failing)
    for name, value in before.items():
        np.testing.assert_array_equal(after[name], value, err_msg=name)
    monkeypatch.undo()
    for tip in path[6:]:
        for sim, scalpel in ((plain, plain_scalpel), (failing, failing_scalpel)):
            scalpel.move_to(tip)
            sim.step()
    assert failing._stroke.region.node_count > nodes
    end, expected = _cut_arrays(failing), _cut_arrays(plain)
    for name, value in expected.items():
        np.testing.assert_array_equal(end[name], value, err_msg=name)
    for scalpel in (plain_scalpel, failing_scalpel):
        scalpel.lift()
    mass = organ.sphere_masses.sum()
    assert abs(failing.model.point_masses.sum() - mass) <= 1e-12 * mass
    np.testing.assert_array_equal(failing.state.point_positions, plain.state.point_positions)


def _cut_halfway(organ: mc.Organ) -> tuple[mc.Simulation, mc.Scalpel]:
    sim, scalpel, path = _cutting_sim(organ)
    for tip in path[:8]:
        scalpel.move_to(tip)
        sim.step()
    return sim, scalpel


def _cut_organ_arrays(sim: mc.Simulation) -> dict[str, np.ndarray]:
    organ = sim.organ
    return {
        "centres": organ.sphere_centers,
        "radii": organ.sphere_radii,
        "masses": organ.sphere_masses,
        "links": organ.link_pairs,
        "skin": organ.skin_sphere_indices,
        "positions": sim.state.point_positions,
        "velocities": sim.state.point_velocities,
    }


def _assert_back_at_the_lift(sim: mc.Simulation, scalpel: mc.Scalpel, lifted: dict) -> None:
    assert sim._stroke is not None and scalpel.is_pressed and not sim.finishing
    assert sim.frame == lifted["frame"] and sim.state.time == lifted["time"]
    now = _cut_arrays(sim)
    for name, value in lifted["arrays"].items():
        np.testing.assert_array_equal(now[name], value, err_msg=name)


def test_a_finish_whose_settle_diverges_leaves_the_stroke_as_it_was_at_the_lift(
    organ: mc.Organ, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The swap's settle sending every point to 1e41 m (as stroke 291 of the soak once did):
    lift() raises, and the simulation is back at the lift, the stroke still open; lifting
    again finishes it as an unfailed run does, array for array."""
    plain, plain_scalpel = _cut_halfway(organ)
    failing, failing_scalpel = _cut_halfway(organ)
    lifted = {"frame": failing.frame, "time": failing.state.time, "arrays": _cut_arrays(failing)}
    settle = SolverXPBD.settle

    def diverge(self, state, *args) -> None:
        settle(self, state, *args)
        state.point_positions *= 1e41

    monkeypatch.setattr(SolverXPBD, "settle", diverge)
    with pytest.raises(mc.SimulationError, match=r"did not settle.*back as it was when the"):
        failing_scalpel.lift()
    monkeypatch.undo()
    _assert_back_at_the_lift(failing, failing_scalpel, lifted)
    failing_scalpel.lift()
    plain_scalpel.lift()
    assert failing.stroke_seconds and len(failing.stroke_seconds) == len(plain.stroke_seconds)
    expected, result = _cut_organ_arrays(plain), _cut_organ_arrays(failing)
    for name, value in expected.items():
        np.testing.assert_array_equal(result[name], value, err_msg=name)


def test_a_finish_failing_over_frames_undoes_them_and_can_be_done_again(
    organ: mc.Organ, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A finish handed to the coming frames (lift(wait=False)) failing in its third stage, after
    the crossed spheres went to nodes and lumps gave their mass away: the frames stepped since
    the lift are undone with the finish, and the finish done again gives the cut organ of an
    unfailed run."""
    plain, plain_scalpel = _cut_halfway(organ)
    failing, failing_scalpel = _cut_halfway(organ)
    lifted = {"frame": failing.frame, "time": failing.state.time, "arrays": _cut_arrays(failing)}
    stages = scalpel_module.finish_stages

    def fail_later(*args):
        yield from itertools.islice(stages(*args), 2)
        raise RuntimeError("injected")

    monkeypatch.setattr(scalpel_module, "finish_stages", fail_later)
    failing_scalpel.lift(wait=False)
    stepped = 0
    with pytest.raises(mc.SimulationError, match=r"injected.*frames stepped since are undone"):
        for _ in range(10):
            failing.step()
            stepped += 1
    assert stepped >= 1  # the nodes moved on between the stages
    monkeypatch.undo()
    _assert_back_at_the_lift(failing, failing_scalpel, lifted)
    assert failing.model.point_masses.sum() == lifted["arrays"]["masses"].sum()
    failing_scalpel.lift()
    plain_scalpel.lift()
    expected, result = _cut_organ_arrays(plain), _cut_organ_arrays(failing)
    for name, value in expected.items():
        np.testing.assert_array_equal(result[name], value, err_msg=name)
