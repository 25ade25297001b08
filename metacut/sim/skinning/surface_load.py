"""A force on the skinned surface as forces on the material points (virtual work of the skinning).

The skin is ``v = sum_j w_j (c_j + s_j R_j (v0 - c0_j))`` (:mod:`metacut.sim.skinning.eval_skin`).
Linearised at rest, with ``r_j = v0 - c0_j``:

* the centre moves the vertex with it: ``dv = w_j dc_j``;
* the rotation is the polar part of the cluster's ``F = sum_p x_p D_p^T``, whose small rotation
  is ``dtheta = 1/2 sum_p D_p x dx_p``, and ``dv = w_j dtheta x r_j``;
* Pan's radius factor ``s = (d0 / d)^(1/2)``, ``d = sum_k |c_k - c_j|`` over the neighbours,
  gives ``ds = -(1 / (2 d0)) sum_k n_jk . (dc_k - dc_j)`` and ``dv = w_j ds r_j``.

A force ``f_v`` on vertex v then does the work of point forces ``f_p = J_vp^T f_v``. For a force
F spread over vertices with shares ``a_v`` (summing to 1) each point gets ``f_p = M_p F``, with
``sum_p M_p = I`` (the rotation and radius terms are self-equilibrated) and ``sum_p X_p x M_p F
= sum_v a_v v0 x F``: the points carry the same net force and moment as the surface load.
"""

from __future__ import annotations

import numpy as np

from metacut.model.body import BodyModel


def _cross_matrices(vectors: np.ndarray) -> np.ndarray:
    """(N, 3, 3) ``[a]x`` with ``[a]x b = a x b`` for (N, 3) vectors a."""
    out = np.zeros((len(vectors), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -vectors[:, 2], vectors[:, 1]
    out[:, 1, 0], out[:, 1, 2] = vectors[:, 2], -vectors[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -vectors[:, 1], vectors[:, 0]
    return out


def _csr_rows(offsets: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(N,) int64 entry indices of the given CSR rows, row after row."""
    starts, stops = offsets[rows], offsets[rows + 1]
    counts = stops - starts
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(starts, counts) + within


def surface_load_matrices(
    model: BodyModel,
    rest_vertices: np.ndarray,
    skin_indices: np.ndarray,
    skin_weights: np.ndarray,
    vertex_shares: np.ndarray,
    *,
    radius_rule: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """The point forces of a force spread over surface vertices.

    Args:
        model: the body (rest points, clusters, sphere neighbours).
        rest_vertices: (V, 3) float64 rest positions of the loaded vertices, m.
        skin_indices: (V, K) int64 their spheres; skin_weights: (V, K) float64 their weights.
        vertex_shares: (V,) float64 the share of the force on each vertex (sums to 1).
        radius_rule: whether the skin follows Pan's radius factor (volume preservation on).

    Returns:
        points: (Q,) int64 the material points that carry the load.
        matrices: (Q, 3, 3) float64 ``M_p``: a force F (N) on the vertices is ``M_p F`` on
            point ``points[p]``.
    """
    rest = model.point_rest_positions
    centre_points = model.sphere_centre_points
    centres = rest[centre_points]
    vertex, slot = np.nonzero(skin_weights > 0.0)
    sphere = skin_indices[vertex, slot]
    amount = vertex_shares[vertex] * skin_weights[vertex, slot]
    arm = rest_vertices[vertex] - centres[sphere]
    matrices = np.zeros((model.point_count, 3, 3))

    np.add.at(matrices, centre_points[sphere], amount[:, None, None] * np.eye(3))

    offsets = model.cluster_offsets
    pair = np.repeat(np.arange(len(sphere)), offsets[sphere + 1] - offsets[sphere])
    member = _csr_rows(offsets, sphere)
    spin = (
        -0.5
        * amount[pair, None, None]
        * (_cross_matrices(model.cluster_shape[member]) @ _cross_matrices(arm[pair]))
    )
    np.add.at(matrices, model.cluster_points[member], spin)

    if radius_rule:
        neighbor_offsets = model.sphere_neighbor_offsets
        pair = np.repeat(
            np.arange(len(sphere)), neighbor_offsets[sphere + 1] - neighbor_offsets[sphere]
        )
        neighbor = model.sphere_neighbor_indices[_csr_rows(neighbor_offsets, sphere)]
        span = centres[neighbor] - centres[sphere[pair]]
        length = np.linalg.norm(span, axis=1)
        direction = span / length[:, None]
        total = np.bincount(pair, weights=length, minlength=len(sphere))
        scale = (0.5 * amount / np.where(total > 0.0, total, np.inf))[pair]
        outer = scale[:, None, None] * direction[:, :, None] * arm[pair][:, None, :]
        np.add.at(matrices, centre_points[neighbor], -outer)
        np.add.at(matrices, centre_points[sphere[pair]], outer)

    points = np.flatnonzero(np.abs(matrices).reshape(model.point_count, 9).max(axis=1) > 0.0)
    return points.astype(np.int64), matrices[points]
