"""The XPBD kernels' argument bundles: typed by dtype and layout only, never by size, so a
change of size (pins, tools, meshfree nodes) runs the kernels already compiled."""

from __future__ import annotations

import numba
import numpy as np

import metacut as mc
from metacut.sim.xpbd import kernels
from metacut.sim.xpbd.bundles import NodeArrays, empty_nodes


def _sized(empty: NodeArrays, nodes: int, neighbors: int) -> NodeArrays:
    """``empty`` with N = ``nodes`` and K = ``neighbors`` (its zero-length axes, in order)."""
    arrays = []
    for array in empty:
        shape = [nodes if i == 0 else neighbors for i, n in enumerate(array.shape) if n == 0]
        shape += list(array.shape[len(shape) :])
        arrays.append(np.zeros(shape, dtype=array.dtype) if array.ndim else array.copy())
    return NodeArrays(*arrays)


def test_empty_nodes_are_contiguous_arrays_with_no_node():
    nodes = empty_nodes()
    assert isinstance(nodes, NodeArrays)
    for name, array in zip(nodes._fields, nodes, strict=True):
        assert isinstance(array, np.ndarray) and array.flags.c_contiguous, name
        assert array.ndim == 0 or array.shape[0] == 0, name
    assert nodes.node_points.dtype == np.int64
    assert nodes.node_active.dtype == np.bool_
    assert nodes.mu.shape == () and nodes.mu.dtype == np.float64


def test_nodes_of_any_count_have_the_type_of_no_nodes():
    empty = empty_nodes()
    nodes = _sized(empty, 7, 5)
    assert nodes.node_points.shape == (7,) and nodes.neighbors.shape == (7, 5)
    assert numba.typeof(nodes) == numba.typeof(empty)


def test_pins_tools_and_a_table_added_between_steps_run_the_compiled_kernels():
    sim = mc.Simulation(mc.default_organ(spheres=30))
    sim.step()
    sim.set_point_positions(sim.point_positions())  # enters sphere_frames from Python once
    kernels_used = (kernels.advance_frame, kernels.parts_side_by_side, kernels.sphere_frames)
    before = [len(k.signatures) for k in kernels_used]
    rest = sim.model.point_rest_positions
    sim.pin(points=[0, 1], compliance=1e-4)
    grasper = sim.add_grasper(jaw_radius=0.01, position=rest[np.argmin(rest[:, 1])])
    grasper.close()
    sim.add_probe(position=rest[np.argmax(rest[:, 1])] + np.array([0.0, 0.002, 0.0]))
    sim.set_table(float(rest[:, 1].min()) - 0.001)
    sim.step(2)
    sim.set_point_positions(sim.point_positions())
    assert np.isfinite(sim.point_positions()).all()
    assert [len(k.signatures) for k in kernels_used] == before
