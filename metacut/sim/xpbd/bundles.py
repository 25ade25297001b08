"""The argument bundles of the XPBD kernels: a few typed NamedTuples of arrays.

Kernels take what they read and write in groups, as MuJoCo Warp passes ``Model`` and ``Data``:
``BodyArrays`` (the model's arrays, static while stepping), ``NodeArrays`` (meshfree nodes),
``StateArrays`` (the state the solver advances), ``ControlArrays`` (what the user and tools push
in), ``WorkArrays`` (buffers preallocated by the solver) and ``Settings`` (scalars). numba types
a NamedTuple by its class and each field's type (dtype, dimensions, layout), never by the sizes,
so a bundle whose arrays grow or shrink runs the same compiled kernels. Each field's dtype and
layout must therefore stay the same: the builders here convert what they are given.

``SolverXPBD`` builds ``BodyArrays`` and ``WorkArrays`` once (a bundle is rebuilt only when a
size changes); ``StateArrays``, ``ControlArrays`` and ``Settings`` are tuples of references to
the caller's arrays, made per step (no array is allocated).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class BodyArrays(NamedTuple):
    """The body's arrays the kernels read; P points, S spheres (clusters), L links, C cluster
    entries. Offsets are CSR bounds; ``*_part_offsets`` bound the groups of the solver parts
    (``metacut.model.body.SOLVER_PARTS``), then those between them."""

    #: (P,) float64, 1/kg.
    point_inv_masses: np.ndarray
    #: (P,) float64, kg.
    point_masses: np.ndarray
    #: (P,) float64, m: contact radius.
    point_radii: np.ndarray
    #: (P,) int64 shell (connected body) of each point.
    point_shells: np.ndarray
    #: (L, 2) int64 point pairs.
    link_points: np.ndarray
    #: (L,) float64, m.
    link_rest_lengths: np.ndarray
    #: (L,) float64, m/N.
    link_compliances: np.ndarray
    #: (SOLVER_PARTS + 2,) int64.
    link_part_offsets: np.ndarray
    #: (S + 1,) int64 CSR over ``cluster_points``.
    cluster_offsets: np.ndarray
    #: (C,) int64.
    cluster_points: np.ndarray
    #: (C, 3) float64, 1/m: ``F = sum_p x_p D_p^T``.
    cluster_shape: np.ndarray
    #: (S,) int64 clusters part by part.
    cluster_order: np.ndarray
    #: (SOLVER_PARTS + 2,) int64 bounds into ``cluster_order``.
    cluster_part_offsets: np.ndarray
    #: (S,) float64, m^3.
    cluster_volumes: np.ndarray
    #: (S,) float64 ``det F`` of each cluster at rest (with the kernels' arithmetic).
    cluster_rest_dets: np.ndarray
    #: (S,) float64, 1/(Pa m^3); inf when unused.
    volume_compliances: np.ndarray
    #: (S,) int64 centre point of each sphere.
    sphere_centre_points: np.ndarray
    #: (S + 1,) int64 CSR sphere adjacency.
    sphere_neighbor_offsets: np.ndarray
    #: (E,) int64.
    sphere_neighbor_indices: np.ndarray
    #: (S, 3) float64, m: rest Laplacian offsets (with the kernels' arithmetic).
    laplacian_rest: np.ndarray
    #: (S,) float64, m/N.
    laplacian_compliances: np.ndarray
    #: (S,) float64, m.
    sphere_rest_radii: np.ndarray
    #: (S,) float64, m: ``sum_j |c_j - c_s|`` over each sphere's neighbours at rest.
    sphere_rest_spans: np.ndarray


class NodeArrays(NamedTuple):
    """Meshfree nodes (N nodes of up to K neighbours each), threaded through
    :func:`metacut.sim.xpbd.kernels.advance_frame` for node constraints to be swept serially
    after the sphere sweep. Sizes are free: N = 0 (:func:`empty_nodes`) runs the same compiled
    code as any N. ``mu``, ``lam`` and ``kv`` are 0-d arrays (read ``nodes.mu[()]``), so they
    can change in place."""

    #: (P, 3) float64, m: rest positions of all points (the MLS fit is in rest space).
    rest_positions: np.ndarray
    #: (N,) int64 material point of each node.
    node_points: np.ndarray
    #: (N,) bool: the node takes part (capacity reserved for a cut fills in over a stroke).
    node_active: np.ndarray
    #: (N, K) int64 neighbour points (-1 pads).
    neighbors: np.ndarray
    #: (N, K, 3) float64, 1/m: shape-function gradients of the neighbours.
    shape: np.ndarray
    #: (N, 3) float64, 1/m: the node's own shape-function gradient.
    self_shape: np.ndarray
    #: (N, 3, 3) float64: the gradient at rest ``F0`` (identity unless regularised).
    rest_gradient: np.ndarray
    #: (N, K) float64: weights of the fit residuals (stabilisation).
    residual_weight: np.ndarray
    #: (N,) float64, m^3.
    volumes: np.ndarray
    #: (N, 8) float64 multipliers (``metacut.sim.mls.kernels.NodeMultiplier``).
    multipliers: np.ndarray
    #: (N, K, 3) float64 multipliers of the residual springs.
    residual_multipliers: np.ndarray
    #: 0-d float64, Pa: shear modulus.
    mu: np.ndarray
    #: 0-d float64, Pa: Lame's first parameter less ``kv``.
    lam: np.ndarray
    #: 0-d float64, Pa: volume stiffness.
    kv: np.ndarray
    #: 0-d float64, Pa: stabilisation stiffness.
    ks: np.ndarray


def empty_nodes() -> NodeArrays:
    """No meshfree nodes: every array with N = 0 (and K = 0), the scalars 0."""
    return NodeArrays(
        rest_positions=np.zeros((0, 3)),
        node_points=np.zeros(0, dtype=np.int64),
        node_active=np.zeros(0, dtype=np.bool_),
        neighbors=np.zeros((0, 0), dtype=np.int64),
        shape=np.zeros((0, 0, 3)),
        self_shape=np.zeros((0, 3)),
        rest_gradient=np.zeros((0, 3, 3)),
        residual_weight=np.zeros((0, 0)),
        volumes=np.zeros(0),
        multipliers=np.zeros((0, 8)),
        residual_multipliers=np.zeros((0, 0, 3)),
        mu=np.zeros(()),
        lam=np.zeros(()),
        kv=np.zeros(()),
        ks=np.zeros(()),
    )


class StateArrays(NamedTuple):
    """The state the kernels advance in place (``BodyState``'s arrays); T tools."""

    #: (P, 3) float64, m.
    point_positions: np.ndarray
    #: (P, 3) float64, m/s.
    point_velocities: np.ndarray
    #: (S, 4) float64 (w, x, y, z).
    sphere_quaternions: np.ndarray
    #: (S, 3, 3) float64.
    sphere_rotations: np.ndarray
    #: (S,) float64, m.
    sphere_radii: np.ndarray
    #: (T, 3) float64, N: mean reaction on each tool over the frame.
    tool_forces: np.ndarray
    #: (T, 3) float64, N m, about each tool's tip.
    tool_torques: np.ndarray


class ControlArrays(NamedTuple):
    """What the user and tools push in over a frame; K pins, G grasps, T tools. Tools and
    moving pins travel linearly from their start to their end pose."""

    #: (3,) float64, m/s^2.
    gravity: np.ndarray
    #: (P, 3) float64, N: dead loads.
    point_forces: np.ndarray
    #: (K,) int64.
    pin_points: np.ndarray
    #: (K, 3) float64, m: the pins' targets at the frame's start.
    pin_start: np.ndarray
    #: (K, 3) float64, m: and at its end.
    pin_end: np.ndarray
    #: (K,) float64, m/N; 0 is a hard pin.
    pin_compliances: np.ndarray
    #: (G,) int64.
    grasp_points: np.ndarray
    #: (G,) int64 tool holding each.
    grasp_tools: np.ndarray
    #: (G, 3) float64, m: the held point in its tool's frame.
    grasp_offsets: np.ndarray
    #: (G,) float64, m/N.
    grasp_compliances: np.ndarray
    #: (T,) int64 ``ToolKind``.
    tool_kinds: np.ndarray
    #: (T, 3) float64, m: tips at the frame's start.
    tool_start: np.ndarray
    #: (T, 3) float64, m: and at its end.
    tool_end: np.ndarray
    #: (T, 3, 3) float64 tool frames (columns are the axes).
    tool_rotations: np.ndarray
    #: (T,) float64, m.
    tool_radii: np.ndarray
    #: (T,) float64, m.
    tool_lengths: np.ndarray
    #: (T,) float64.
    tool_friction: np.ndarray
    #: whether there is a table plane.
    table_on: bool
    #: m, y of the table plane (0 when none).
    table_height: float
    #: the table's friction coefficient.
    table_friction: float


class WorkArrays(NamedTuple):
    """Buffers the kernels write (multipliers, per-substep gradients, contacts, tool tips),
    preallocated by the solver; P points, S spheres, L links, K pins, G grasps, T tools."""

    #: (P,) float64, 1/kg: inverse masses with hard-pinned points at 0.
    w: np.ndarray
    #: (P, 3) float64, m: positions at the substep's start.
    x_prev: np.ndarray
    #: (S,) float64.
    lam_volumes: np.ndarray
    #: (S, 3) float64.
    lam_laplacian: np.ndarray
    #: (shells,) float64: each shell's volume multiplier.
    lam_shell_volumes: np.ndarray
    #: (shells, 4) float64 scratch of ``solve_shell_volumes``.
    shell_volume_sums: np.ndarray
    #: (K, 3) float64.
    lam_pins: np.ndarray
    #: (G, 3) float64.
    lam_grasps: np.ndarray
    #: (K, 3) float64, m.
    pin_targets: np.ndarray
    #: (G, 3) float64, m.
    grasp_targets: np.ndarray
    #: (P, 3) float64: the shells' volume gradient (``solve_shell_volumes``).
    gradient: np.ndarray
    #: (P,) int64 contact of each point (tool, TABLE_CONTACT or NO_CONTACT).
    contact_tools: np.ndarray
    #: (P, 3) float64.
    contact_normals: np.ndarray
    #: (P,) float64, m.
    contact_depths: np.ndarray
    #: (T, 3) float64, m.
    tool_tips: np.ndarray
    #: (T, 3) float64.
    tool_axes: np.ndarray
    #: (T, 3) float64, m: each tip's move over the substep.
    tool_moves: np.ndarray
    #: (SOLVER_PARTS, 4, 3, 3) float64 scratch of ``sphere_frames``.
    frame_scratch: np.ndarray
    #: (shells, 22) float64 scratch of ``damp_deformation``.
    shell_sums: np.ndarray
    #: (S, 12) float64.
    laplacian_frames: np.ndarray
    #: (S, 9) float64.
    cofactors: np.ndarray
    #: (S,) float64.
    cofactor_norms: np.ndarray
    #: (L, 8) float64 (columns ``kernels.LINK_*``).
    link_work: np.ndarray


class Settings(NamedTuple):
    """The scalars of a frame."""

    #: s, the frame.
    dt: float
    substeps: int
    #: constraint sweeps per substep.
    iterations: int
    #: s, the links' stiffness-proportional (Rayleigh) damping time.
    link_damping: float
    #: 1/s, the rate of the once-per-frame damping toward each shell's rigid motion.
    damping_rate: float
    #: 1/Pa, compliance of each shell's volume constraint per m^3 of the shell (its compliance
    #: in m^3/Pa is this times the shell's volume); inf when unused.
    shell_volume_compliance: float
    #: Pan's radius rule (sphere radii follow their neighbourhoods).
    radius_rule: bool
