"""The deformable body the solver advances: material points with extent, links, volume clusters.

Each sphere becomes its centre plus four *extent points* at ``c + a t_k`` (``t_k`` the unit
vertices of a regular tetrahedron fixed in the world frame, ``a = sqrt(5/4) r``), each of mass
``m/5``: together they have the second moment ``(m r^2 / 3) I`` of the slab of thickness ``2r``
that a sheet of overlapping medial spheres stands for, so the medial sheet of centres gets the
bending stiffness of its real thickness in every direction (docs/deformation.md).

Stiffness comes from the material (Cauchy-Born, affine strain over an isotropic link network):
``k_e = c 15 mu V_e / l_e^2`` for link e of rest length ``l_e`` carrying volume ``V_e``, which
gives ``lambda = mu`` from links alone; a volume constraint per sphere cluster with bulk
stiffness ``lambda - mu`` brings the Poisson ratio to the one asked for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metacut.errors import SimulationError
from metacut.geometry.edge_colouring import greedy_edge_colours
from metacut.geometry.pair_diagonals import DIAGONAL_SUBSETS, pair_diagonals
from metacut.model.material import Material
from metacut.model.organ import Organ

#: Measured factor between the affine link stiffness and the stiffness that reproduces E
#: (non-affine relaxation of the network softens it); docs/deformation.md gives the fit.
LINK_STIFFNESS_CALIBRATION = 2.9

#: Material points per sphere: the centre and four extent points.
POINTS_PER_SPHERE = 5

#: Parts the solver sweeps side by side (one per thread). The body is split in two halves
#: along its principal axis; each half's internal constraints touch only its own points, the
#: few that cross are swept after them. A fixed count keeps results the same on any machine.
SOLVER_PARTS = 2

#: Unit vertices of a regular tetrahedron (fixed in the world frame: all spheres' extent points
#: are translated copies, so links between neighbours can match them one to one).
TETRAHEDRON = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])
TETRAHEDRON /= np.sqrt(3.0)

#: Distance of the extent points from the centre in radii: four points of mass m/5 at
#: distance a have second moment (4/5) m a^2 / 3 per axis, which is a slab's m r^2 / 3 (half
#: thickness r) when a^2 = 5 r^2 / 4. A ball's m r^2 / 5 (a^2 = 3 r^2 / 4) left a sheet's
#: bending 1.3x too soft against its stretching (docs/deformation.md). The points lie 0.12 r
#: beyond their own ball, inside the slab its overlapping neighbours fill.
EXTENT_DISTANCE = float(np.sqrt(1.25))


@dataclass(frozen=True, eq=False)
class BodyModel:
    """Rest state, topology and compliances of the point model of one organ.

    Attributes:
        material: the material the compliances were computed for.
        density: kg/m^3 the masses were computed for (the material's, else the organ's).
        point_rest_positions: (P, 3) float64, m.
        point_masses: (P,) float64, kg; they sum to the organ's mass.
        point_radii: (P,) float64, m: contact radius (the ball's extent beyond the point).
        point_spheres: (P,) int64 sphere of each point.
        point_shells: (P,) int64 surface shell (connected body) of each point.
        shell_count: number of shells.
        sphere_points: (S, 5) int64 the points of each sphere, its centre first. Points are
            stored part by part (``sphere_parts``), so the two solver threads write apart.
        sphere_parts: (S,) int64 solver part of each sphere (0 or 1).
        sphere_rest_radii: (S,) float64, m.
        link_points: (L, 2) int64 point pairs: the links inside part 0, those inside part 1,
            then those between the parts (``link_part_offsets``), each group in colour order.
        link_part_offsets: (SOLVER_PARTS + 2,) int64 bounds of those groups.
        link_rest_lengths: (L,) float64, m.
        link_compliances: (L,) float64, m/N (1 / stiffness).
        cluster_offsets: (S + 1,) int64 CSR over cluster_points: sphere i's cluster is its own
            five points and its neighbours' centres.
        cluster_points: (C,) int64.
        cluster_order: (S,) int64 the clusters inside part 0, inside part 1, then those whose
            points (or Laplacian group) span both parts (``cluster_part_offsets``).
        cluster_part_offsets: (SOLVER_PARTS + 2,) int64 bounds of those groups.
        cluster_shape: (C, 3) float64, 1/m: ``D_p = m_p A^-1 (X_p - X_bar)``, so that the
            cluster's deformation gradient is ``F = sum_p x_p D_p^T``.
        cluster_rest_offsets: (C, 3) float64, m: ``X_p - X_bar`` (mass-weighted centroid).
        cluster_volumes: (S,) float64, m^3: volume each cluster stands for (its sphere's share).
        volume_compliances: (S,) float64, 1/(Pa m^3) for ``C = det F - 1``; inf when unused.
        laplacian_rest: (S, 3) float64, m: rest centre minus the mean of neighbour centres.
        laplacian_compliances: (S,) float64, m/N.
        sphere_neighbor_offsets, sphere_neighbor_indices: CSR sphere adjacency (int64).
        link_diagonals: (L_s,) int64 per sphere link (the organ's ``link_pairs``), the row of
            ``DIAGONAL_SUBSETS`` its four diagonals were taken from.
    """

    material: Material
    density: float
    point_rest_positions: np.ndarray
    point_masses: np.ndarray
    point_radii: np.ndarray
    point_spheres: np.ndarray
    point_shells: np.ndarray
    shell_count: int
    sphere_points: np.ndarray
    sphere_parts: np.ndarray
    sphere_rest_radii: np.ndarray
    link_points: np.ndarray
    link_rest_lengths: np.ndarray
    link_compliances: np.ndarray
    link_part_offsets: np.ndarray
    cluster_offsets: np.ndarray
    cluster_points: np.ndarray
    cluster_order: np.ndarray
    cluster_part_offsets: np.ndarray
    cluster_shape: np.ndarray
    cluster_rest_offsets: np.ndarray
    cluster_volumes: np.ndarray
    volume_compliances: np.ndarray
    laplacian_rest: np.ndarray
    laplacian_compliances: np.ndarray
    sphere_neighbor_offsets: np.ndarray
    sphere_neighbor_indices: np.ndarray
    link_diagonals: np.ndarray

    @property
    def point_count(self) -> int:
        return int(self.point_masses.shape[0])

    @property
    def sphere_count(self) -> int:
        return int(self.sphere_rest_radii.shape[0])

    @property
    def link_count(self) -> int:
        return int(self.link_rest_lengths.shape[0])

    @property
    def sphere_centre_points(self) -> np.ndarray:
        """(S,) int64 index of each sphere's centre point."""
        return self.sphere_points[:, 0]

    @property
    def total_mass(self) -> float:
        return float(self.point_masses.sum())


def build_body(
    organ: Organ,
    material: Material,
    *,
    laplacian_weight: float = 0.05,
    volume_preservation: bool = True,
) -> BodyModel:
    """The point model of ``organ`` with compliances for ``material``.

    Args:
        organ: built organ model (rest spheres, links, masses).
        material: E, nu, density and damping.
        laplacian_weight: stiffness of the Laplacian-coordinate constraints as a fraction of
            ``mu V / l^2`` (shape memory on top of the material; 0 turns them off).
        volume_preservation: False drops the volume term (then nu = 1/4 whatever was asked).

    Returns:
        the body model; masses sum to the organ's mass scaled to ``material.density``.
    """
    if not np.isfinite(laplacian_weight) or laplacian_weight < 0.0:
        raise SimulationError(f"laplacian_weight must be >= 0, got {laplacian_weight!r}")
    centers = np.ascontiguousarray(organ.sphere_centers, dtype=np.float64)
    radii = np.ascontiguousarray(organ.sphere_radii, dtype=np.float64)
    density = organ.density if material.density is None else float(material.density)
    sphere_masses = organ.sphere_masses * (density / organ.density)
    offsets = organ.sphere_neighbor_offsets
    neighbors = organ.sphere_neighbor_indices

    sphere_parts = _bisect(centers)
    sphere_points = _sphere_points(sphere_parts)
    positions, masses, contact = _extent_points(centers, radii, sphere_masses, sphere_points)
    shells = np.unique(np.asarray(organ.sphere_shells, dtype=np.int64), return_inverse=True)[1]
    point_spheres = np.empty(len(masses), dtype=np.int64)
    point_spheres[sphere_points] = np.arange(len(radii))[:, None]
    point_parts = sphere_parts[point_spheres]

    link_points, link_part_offsets, diagonals = _link_points(
        organ.link_pairs, sphere_points, point_parts, positions, organ.link_diagonals
    )
    span = positions[link_points[:, 0]] - positions[link_points[:, 1]]
    # The kernel's own arithmetic (left to right), so the rest state is an exact equilibrium.
    rest_lengths = np.sqrt(
        span[:, 0] * span[:, 0] + span[:, 1] * span[:, 1] + span[:, 2] * span[:, 2]
    )
    mu = material.shear_modulus
    point_volumes = masses / density
    degree = np.bincount(link_points.ravel(), minlength=len(masses)).astype(np.float64)
    share = point_volumes / (2.0 * np.maximum(degree, 1.0))
    link_volumes = share[link_points[:, 0]] + share[link_points[:, 1]]
    link_stiffness = LINK_STIFFNESS_CALIBRATION * 15.0 * mu * link_volumes / rest_lengths**2

    cluster_offsets, cluster_points = _clusters(sphere_points, offsets, neighbors)
    cluster_order, cluster_part_offsets = _cluster_order(
        cluster_offsets, cluster_points, point_parts
    )
    shape, rest_offsets = _cluster_shape(positions, masses, cluster_offsets, cluster_points)
    cluster_volumes = sphere_masses / density
    bulk = material.lame_lambda - mu
    if volume_preservation and bulk > 0.0:
        volume_compliances = 1.0 / (bulk * cluster_volumes)
    else:
        volume_compliances = np.full(len(radii), np.inf)

    laplacian_rest = np.asarray(organ.sphere_laplacian_rest, dtype=np.float64)
    mean_length = _mean_neighbor_distance(centers, offsets, neighbors, radii)
    if laplacian_weight > 0.0:
        laplacian_compliances = mean_length**2 / (laplacian_weight * mu * cluster_volumes)
    else:
        laplacian_compliances = np.full(len(radii), np.inf)

    return BodyModel(
        material=material,
        density=density,
        point_rest_positions=positions,
        point_masses=masses,
        point_radii=contact,
        point_spheres=point_spheres,
        point_shells=shells[point_spheres],
        shell_count=int(shells.max()) + 1,
        sphere_points=sphere_points,
        sphere_parts=sphere_parts,
        sphere_rest_radii=radii,
        link_points=link_points,
        link_rest_lengths=rest_lengths,
        link_compliances=1.0 / link_stiffness,
        link_part_offsets=link_part_offsets,
        cluster_offsets=cluster_offsets,
        cluster_points=cluster_points,
        cluster_order=cluster_order,
        cluster_part_offsets=cluster_part_offsets,
        cluster_shape=shape,
        cluster_rest_offsets=rest_offsets,
        cluster_volumes=cluster_volumes,
        volume_compliances=volume_compliances,
        laplacian_rest=np.ascontiguousarray(laplacian_rest),
        laplacian_compliances=laplacian_compliances,
        sphere_neighbor_offsets=np.ascontiguousarray(offsets, dtype=np.int64),
        sphere_neighbor_indices=np.ascontiguousarray(neighbors, dtype=np.int64),
        link_diagonals=diagonals,
    )


def _bisect(centers: np.ndarray) -> np.ndarray:
    """(S,) int64 part of each sphere: 0 or 1 on either side of the median along the centres'
    principal axis (equal sphere counts, a short cut across the body)."""
    count = len(centers)
    parts = np.zeros(count, dtype=np.int64)
    if count < 2:
        return parts
    spread = centers - centers.mean(axis=0)
    axis = np.linalg.svd(spread, full_matrices=False)[2][0]
    parts[np.argsort(spread @ axis, kind="stable")[count // 2 :]] = 1
    return parts


def _sphere_points(sphere_parts: np.ndarray) -> np.ndarray:
    """(S, 5) int64 point indices of each sphere: part 0's spheres first, in sphere order."""
    order = np.argsort(sphere_parts, kind="stable")
    slots = np.empty(len(sphere_parts), dtype=np.int64)
    slots[order] = np.arange(len(sphere_parts))
    return slots[:, None] * POINTS_PER_SPHERE + np.arange(POINTS_PER_SPHERE)[None, :]


def _extent_points(
    centers: np.ndarray, radii: np.ndarray, masses: np.ndarray, sphere_points: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (5S, 3), masses (5S,) and contact radii (5S,) of centre and extent points.

    Sphere i owns points ``sphere_points[i]``: its centre and four extent points at
    ``c + a t_k`` with ``t_k`` the unit vertices of a regular tetrahedron and
    ``a = sqrt(5/4) r``; each point has mass ``m/5``, so the points' second moment is
    ``(m r^2 / 3) I``, that of a slab of half thickness r, in every direction. An extent
    point's contact radius is what its ball reaches beyond it: none, as it lies outside.
    """
    count = len(radii) * POINTS_PER_SPHERE
    offsets = TETRAHEDRON[None, :, :] * (EXTENT_DISTANCE * radii)[:, None, None]
    positions = np.empty((count, 3))
    positions[sphere_points] = np.concatenate(
        [centers[:, None, :], centers[:, None, :] + offsets], axis=1
    )
    contact = np.empty(count)
    contact[sphere_points] = np.concatenate(
        [radii[:, None], np.repeat((max(1.0 - EXTENT_DISTANCE, 0.0) * radii)[:, None], 4, axis=1)],
        axis=1,
    )
    point_masses = np.empty(count)
    point_masses[sphere_points] = (masses / POINTS_PER_SPHERE)[:, None]
    return positions, point_masses, contact


def _link_points(
    sphere_links: np.ndarray,
    sphere_points: np.ndarray,
    point_parts: np.ndarray,
    positions: np.ndarray,
    fixed_diagonals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L, 2) point pairs grouped by solver part, the (SOLVER_PARTS + 2,) group bounds and
    the (L_s,) diagonal choice of each sphere link (:func:`_diagonals`).

    Within a sphere every pair of its five points is linked (the sphere keeps its shape).
    Between linked spheres i and j: extent point k to extent point k (their tetrahedra are
    translated copies, so these carry bending in every direction), and four diagonals from a
    centre to the other sphere's extent points (:func:`_diagonals`). The matched links are
    parallel and resist only axial stretch and bending; the diagonals take the two transverse
    shears and the torsion about the link. No link joins two centres: on the medial sheet it
    would add stretching stiffness and no bending (a sheet then bent 1.3x too easily against
    its stretching; docs/deformation.md). Links inside part 0, inside part 1
    and between them come in that order, each group in colour order, so that a Gauss-Seidel
    sweep runs links of one colour without waiting on each other.
    """
    own = np.triu_indices(POINTS_PER_SPHERE, k=1)
    intra = np.stack([sphere_points[:, own[0]], sphere_points[:, own[1]]], axis=2).reshape(-1, 2)
    ci = sphere_points[sphere_links[:, 0], :1]
    cj = sphere_points[sphere_links[:, 1], :1]
    ei = sphere_points[sphere_links[:, 0], 1:]
    ej = sphere_points[sphere_links[:, 1], 1:]
    diagonal_links, choices = _diagonals(ci[:, 0], cj[:, 0], ei, ej, positions, fixed_diagonals)
    between = [np.stack([ei, ej], axis=2).reshape(-1, 2), diagonal_links]
    links = np.concatenate([intra, *between]).astype(np.int64)
    part_p, part_q = point_parts[links[:, 0]], point_parts[links[:, 1]]
    group = np.where(part_p == part_q, part_p, SOLVER_PARTS)
    ordered = []
    for g in range(SOLVER_PARTS + 1):
        members = links[group == g]
        colours = greedy_edge_colours(members, len(point_parts))
        ordered.append(members[np.argsort(colours, kind="stable")])
    bounds = np.concatenate([[0], np.cumsum([len(m) for m in ordered])]).astype(np.int64)
    return np.ascontiguousarray(np.concatenate(ordered)), bounds, choices


def _diagonals(
    ci: np.ndarray,
    cj: np.ndarray,
    ei: np.ndarray,
    ej: np.ndarray,
    positions: np.ndarray,
    fixed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(4 P, 2) diagonal links of P linked sphere pairs and (P,) the row of
    ``DIAGONAL_SUBSETS`` each came from: per pair, the four of the eight candidates (centre i
    to extent points of j, centre j to extent points of i) that leave the pair stiffest
    against its weakest relative rigid motion.

    ``fixed`` (P,) int64, when given, is the organ's own choice per pair (a cut organ keeps the
    choice of every pair it leaves): rows >= 0 are taken as they are, and -1 (the pairs a cut
    made) chooses by the weakest of the five motions other than the twist
    (:func:`metacut.geometry.pair_diagonals.pair_diagonals`, a numba kernel, so a stroke's
    end takes milliseconds). Without it every pair chooses by the rule below.

    For sphere j moving rigidly against sphere i (translation t, rotation w about c_j, scaled
    by the pair's mean extent so both are lengths), link e of length l stretches by
    ``g_e . (t, w)``; with stiffness ~ 1/l^2 the pair's 6x6 stiffness is ``sum g_e g_e^T / l^2``
    over its matched links plus the chosen diagonals, and the choice maximises its
    smallest eigenvalue. Always taking the four from centre i (the first version) left some
    pairs nearly free to shear: the default organ with 150 spheres sagged 1.22x the finite-
    element solution at its points, against 1.03x with this choice (docs/deformation.md).

    Caution: no link of a pair resists the twist about its line of centres (each ends on that
    line or runs along it up to the radii's difference), so every candidate set's smallest
    eigenvalue is 0 up to rounding (~1e-15 of the largest) and rounding in ``eigvalsh``
    decides the choice. This loop (70 batches of eigenvalue problems) is most of the time.
    """
    start = np.concatenate([np.repeat(ci[:, None], 4, axis=1), ei], axis=1)
    end = np.concatenate([ej, np.repeat(cj[:, None], 4, axis=1)], axis=1)
    if fixed is None:
        choice = _six_motion_choice(ci, cj, ei, ej, positions, start, end)
    else:
        choice = np.asarray(fixed, dtype=np.int64).copy()
        chosen = choice < 0
        if chosen.any():
            choice[chosen] = pair_diagonals(
                positions, ci[chosen], cj[chosen], ei[chosen], ej[chosen]
            )
    subsets = DIAGONAL_SUBSETS[choice]
    links = np.stack(
        [np.take_along_axis(start, subsets, 1), np.take_along_axis(end, subsets, 1)], axis=2
    ).reshape(-1, 2)
    return links, choice


def _six_motion_choice(
    ci: np.ndarray,
    cj: np.ndarray,
    ei: np.ndarray,
    ej: np.ndarray,
    positions: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
) -> np.ndarray:
    """(P,) row of ``DIAGONAL_SUBSETS`` whose 6x6 stiffness has the largest smallest
    eigenvalue (the rule of :func:`_diagonals`, numpy)."""
    pairs = len(ci)
    centre_j = positions[cj]
    scale = 0.5 * (
        np.linalg.norm(positions[ei[:, 0]] - positions[ci], axis=1)
        + np.linalg.norm(positions[ej[:, 0]] - centre_j, axis=1)
    )

    def gradients(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        span = positions[b] - positions[a]
        length = np.maximum(np.linalg.norm(span, axis=-1), 1e-12)
        direction = span / length[..., None]
        arm = (positions[b] - centre_j[:, None, :]) / scale[:, None, None]
        return np.concatenate([direction, np.cross(arm, direction)], axis=-1) / length[..., None]

    base = gradients(ei, ej)
    candidates = gradients(start, end)
    base_stiffness = np.einsum("pli,plj->pij", base, base)
    best = np.full(pairs, -np.inf)
    choice = np.zeros(pairs, dtype=np.int64)
    for row, combo in enumerate(DIAGONAL_SUBSETS):
        chosen = candidates[:, combo]
        weakest = np.linalg.eigvalsh(base_stiffness + np.einsum("pli,plj->pij", chosen, chosen))
        better = weakest[:, 0] > best
        best[better] = weakest[better, 0]
        choice[better] = row
    return choice


def _clusters(
    sphere_points: np.ndarray, offsets: np.ndarray, neighbors: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """CSR of each sphere's cluster: its own five points, then its neighbours' centres."""
    offsets = np.asarray(offsets, dtype=np.int64)
    ring_sizes = np.diff(offsets)
    cluster_offsets = np.concatenate([[0], np.cumsum(POINTS_PER_SPHERE + ring_sizes)]).astype(
        np.int64
    )
    cluster_points = np.empty(cluster_offsets[-1], dtype=np.int64)
    cluster_points[cluster_offsets[:-1, None] + np.arange(POINTS_PER_SPHERE)] = sphere_points
    owner = np.repeat(np.arange(len(ring_sizes)), ring_sizes)
    entries = np.arange(offsets[0], offsets[-1])
    slots = cluster_offsets[owner] + POINTS_PER_SPHERE + entries - offsets[owner]
    cluster_points[slots] = sphere_points[neighbors[entries], 0]
    return cluster_offsets, cluster_points


def _cluster_order(
    cluster_offsets: np.ndarray, cluster_points: np.ndarray, point_parts: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(S,) clusters grouped as inside part 0, inside part 1, spanning both; and the bounds.

    A cluster holds every point its volume and Laplacian constraints move, so a cluster inside
    one part can be swept alongside the other part's.
    """
    owner = np.repeat(np.arange(len(cluster_offsets) - 1), np.diff(cluster_offsets))
    parts = point_parts[cluster_points]
    low = np.full(len(cluster_offsets) - 1, SOLVER_PARTS)
    high = np.full(len(cluster_offsets) - 1, -1)
    np.minimum.at(low, owner, parts)
    np.maximum.at(high, owner, parts)
    group = np.where(low == high, low, SOLVER_PARTS)
    order = np.argsort(group, kind="stable").astype(np.int64)
    counts = np.bincount(group, minlength=SOLVER_PARTS + 1)
    return order, np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def _cluster_shape(
    positions: np.ndarray,
    masses: np.ndarray,
    cluster_offsets: np.ndarray,
    cluster_points: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per cluster member ``D_p = m_p A^-1 (X_p - X_bar)`` and ``X_p - X_bar``.

    Clusters of one size are stacked and go through the same numpy calls one cluster at a time
    would (matmul, reductions and LAPACK act on each stacked matrix alone), so the result does
    not depend on the batching, bit for bit.
    """
    shape = np.empty((len(cluster_points), 3))
    rest_offsets = np.empty((len(cluster_points), 3))
    sizes = np.diff(cluster_offsets)
    degenerate = []
    for size in np.unique(sizes):
        clusters = np.flatnonzero(sizes == size)
        rows = cluster_offsets[clusters, None] + np.arange(size)
        members = cluster_points[rows]
        m = masses[members]
        points = positions[members]
        mean = (m[:, None, :] @ points)[:, 0, :] / m.sum(axis=1)[:, None]
        rel = points - mean[:, None, :]
        weighted = (rel * m[:, :, None]).transpose(0, 2, 1)
        moment = weighted @ rel
        bad = np.linalg.cond(moment) > 1e10
        if bad.any():
            degenerate.append((int(clusters[bad][0]), int(size)))
            continue
        shape[rows] = np.linalg.solve(moment, weighted).transpose(0, 2, 1)
        rest_offsets[rows] = rel
    if degenerate:
        i, size = min(degenerate)
        raise SimulationError(
            f"sphere {i}: its cluster of {size} points is degenerate (moment matrix "
            "singular); rebuild the organ"
        )
    return shape, rest_offsets


def _mean_neighbor_distance(
    centers: np.ndarray, offsets: np.ndarray, neighbors: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    """(S,) mean distance from each sphere's centre to its neighbours' (its radius if none), m.

    Rings of one size are stacked (numpy reduces each stacked row as it would the ring alone).
    """
    out = radii.copy()
    offsets = np.asarray(offsets, dtype=np.int64)
    ring_sizes = np.diff(offsets)
    for size in np.unique(ring_sizes[ring_sizes > 0]):
        spheres = np.flatnonzero(ring_sizes == size)
        ring = neighbors[offsets[spheres, None] + np.arange(size)]
        distances = np.linalg.norm(centers[ring] - centers[spheres, None, :], axis=2)
        out[spheres] = distances.mean(axis=1)
    return out
