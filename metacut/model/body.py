"""The deformable body the solver advances: material points with extent, links, volume clusters.

Each sphere becomes its centre plus pairs of *extent points* at ``±a`` along the directions in
which its neighbourhood is thin (always the sheet normal of the medial surface; a second or third
direction where the neighbourhood is a line or a lone sphere). With ``n`` points of mass ``m/n``
and ``a = r sqrt(n / 10)`` every pair gives the sphere the second moment of a solid ball,
``m r^2 / 5``, along its direction, so the medial sheet gets the bending stiffness of its real
thickness (docs/deformation.md).

Stiffness comes from the material (Cauchy-Born, affine strain over an isotropic link network):
``k_e = c 15 mu V_e / l_e^2`` for link e of rest length ``l_e`` carrying volume ``V_e``, which
gives ``lambda = mu`` from links alone; a volume constraint per sphere cluster with bulk
stiffness ``lambda - mu`` brings the Poisson ratio to the one asked for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metacut.errors import SimulationError
from metacut.model.material import Material
from metacut.model.organ import Organ

#: Measured factor between the affine link stiffness and the stiffness that reproduces E
#: (non-affine relaxation of the network softens it); docs/deformation.md gives the fit.
LINK_STIFFNESS_CALIBRATION = 1.0

#: A principal spread of a sphere's neighbourhood below this fraction of its largest spread
#: gets a pair of extent points (the thinnest always does).
THIN_SPREAD = 0.25

#: Extent points of linked spheres are linked when their offset directions agree this well.
SAME_SIDE = 0.5


@dataclass(frozen=True, eq=False)
class BodyModel:
    """Rest state, topology and compliances of the point model of one organ.

    Attributes:
        material: the material the compliances were computed for.
        point_rest_positions: (P, 3) float64, m.
        point_masses: (P,) float64, kg; they sum to the organ's mass.
        point_radii: (P,) float64, m: contact radius (the ball's extent beyond the point).
        point_spheres: (P,) int64 sphere of each point.
        sphere_point_offsets: (S + 1,) int64; sphere i owns points offsets[i]:offsets[i+1], the
            first of them its centre.
        sphere_rest_radii: (S,) float64, m.
        link_points: (L, 2) int64 point pairs.
        link_rest_lengths: (L,) float64, m.
        link_compliances: (L,) float64, m/N (1 / stiffness).
        cluster_offsets: (S + 1,) int64 CSR over cluster_points: sphere i's cluster is its own
            points and its neighbours' points.
        cluster_points: (C,) int64.
        cluster_shape: (C, 3) float64, 1/m: ``D_p = m_p A^-1 (X_p - X_bar)``, so that the
            cluster's deformation gradient is ``F = sum_p x_p D_p^T``.
        cluster_rest_offsets: (C, 3) float64, m: ``X_p - X_bar`` (mass-weighted centroid).
        cluster_volumes: (S,) float64, m^3: volume each cluster stands for (its sphere's share).
        volume_compliances: (S,) float64, 1/(Pa m^3) for ``C = det F - 1``; inf when unused.
        laplacian_rest: (S, 3) float64, m: rest centre minus the mean of neighbour centres.
        laplacian_compliances: (S,) float64, m/N.
        sphere_neighbor_offsets, sphere_neighbor_indices: CSR sphere adjacency (int64).
    """

    material: Material
    point_rest_positions: np.ndarray
    point_masses: np.ndarray
    point_radii: np.ndarray
    point_spheres: np.ndarray
    sphere_point_offsets: np.ndarray
    sphere_rest_radii: np.ndarray
    link_points: np.ndarray
    link_rest_lengths: np.ndarray
    link_compliances: np.ndarray
    cluster_offsets: np.ndarray
    cluster_points: np.ndarray
    cluster_shape: np.ndarray
    cluster_rest_offsets: np.ndarray
    cluster_volumes: np.ndarray
    volume_compliances: np.ndarray
    laplacian_rest: np.ndarray
    laplacian_compliances: np.ndarray
    sphere_neighbor_offsets: np.ndarray
    sphere_neighbor_indices: np.ndarray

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
        return self.sphere_point_offsets[:-1]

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

    axes = [
        _extent_axes(i, centers, radii, sphere_masses, offsets, neighbors)
        for i in range(len(radii))
    ]
    counts = np.array([1 + 2 * len(a) for a in axes], dtype=np.int64)
    point_offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    positions, masses, contact = _extent_points(centers, radii, sphere_masses, axes, counts)
    point_spheres = np.repeat(np.arange(len(radii), dtype=np.int64), counts)

    link_points = _link_points(organ.link_pairs, point_offsets, positions)
    rest_lengths = np.linalg.norm(
        positions[link_points[:, 0]] - positions[link_points[:, 1]], axis=1
    )
    mu = material.shear_modulus
    point_volumes = masses / density
    degree = np.bincount(link_points.ravel(), minlength=len(masses)).astype(np.float64)
    share = point_volumes / (2.0 * np.maximum(degree, 1.0))
    link_volumes = share[link_points[:, 0]] + share[link_points[:, 1]]
    link_stiffness = LINK_STIFFNESS_CALIBRATION * 15.0 * mu * link_volumes / rest_lengths**2

    cluster_offsets, cluster_points = _clusters(point_offsets, offsets, neighbors)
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
        point_rest_positions=positions,
        point_masses=masses,
        point_radii=contact,
        point_spheres=point_spheres,
        sphere_point_offsets=point_offsets,
        sphere_rest_radii=radii,
        link_points=link_points,
        link_rest_lengths=rest_lengths,
        link_compliances=1.0 / link_stiffness,
        cluster_offsets=cluster_offsets,
        cluster_points=cluster_points,
        cluster_shape=shape,
        cluster_rest_offsets=rest_offsets,
        cluster_volumes=cluster_volumes,
        volume_compliances=volume_compliances,
        laplacian_rest=np.ascontiguousarray(laplacian_rest),
        laplacian_compliances=laplacian_compliances,
        sphere_neighbor_offsets=np.ascontiguousarray(offsets, dtype=np.int64),
        sphere_neighbor_indices=np.ascontiguousarray(neighbors, dtype=np.int64),
    )


def _extent_axes(
    sphere: int,
    centers: np.ndarray,
    radii: np.ndarray,
    masses: np.ndarray,
    offsets: np.ndarray,
    neighbors: np.ndarray,
) -> list[np.ndarray]:
    """Unit directions along which sphere ``sphere`` gets a pair of extent points.

    The principal directions of the mass-weighted spread of the sphere and its neighbours'
    centres, thinnest first; a direction counts as thin when its spread is below
    ``THIN_SPREAD`` times the largest. The thinnest always counts (the medial sheet's normal);
    a sphere with fewer than two neighbours gets all three.
    """
    ring = np.concatenate([[sphere], neighbors[offsets[sphere] : offsets[sphere + 1]]])
    if len(ring) < 3:
        return [np.eye(3)[k] for k in range(3)]
    weights = masses[ring] / masses[ring].sum()
    mean = weights @ centers[ring]
    spread = centers[ring] - mean
    covariance = (spread * weights[:, None]).T @ spread
    values, vectors = np.linalg.eigh(covariance)
    sigma = np.sqrt(np.maximum(values, 0.0))
    chosen = [vectors[:, 0]]
    if sigma[1] < THIN_SPREAD * sigma[2]:
        chosen.append(vectors[:, 1])
    return chosen


def _extent_points(
    centers: np.ndarray,
    radii: np.ndarray,
    masses: np.ndarray,
    axes: list[list[np.ndarray]],
    counts: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (P, 3), masses (P,) and contact radii (P,) of centre and extent points."""
    total = int(counts.sum())
    positions = np.empty((total, 3))
    point_masses = np.empty(total)
    contact = np.empty(total)
    start = 0
    for i, directions in enumerate(axes):
        n = int(counts[i])
        a = radii[i] * np.sqrt(n / 10.0)
        positions[start] = centers[i]
        contact[start] = radii[i]
        for k, direction in enumerate(directions):
            positions[start + 1 + 2 * k] = centers[i] + a * direction
            positions[start + 2 + 2 * k] = centers[i] - a * direction
        contact[start + 1 : start + n] = radii[i] - a
        point_masses[start : start + n] = masses[i] / n
        start += n
    return positions, point_masses, contact


def _link_points(
    sphere_links: np.ndarray, point_offsets: np.ndarray, positions: np.ndarray
) -> np.ndarray:
    """(L, 2) point pairs, ordered by colour (no two links of a colour share a point).

    Within a sphere every pair of its points is linked. Between linked spheres i and j: centre
    to centre, each centre to the other's extent points, and extent points on the same side
    (offset directions with cosine above ``SAME_SIDE``). Colour order lets the Gauss-Seidel sweep
    run links of one colour without waiting on each other (instruction-level parallelism).
    """
    pairs = []
    for i in range(len(point_offsets) - 1):
        own = np.arange(point_offsets[i], point_offsets[i + 1])
        a, b = np.triu_indices(len(own), k=1)
        pairs.append(np.stack([own[a], own[b]], axis=1))
    for i, j in sphere_links:
        ci, cj = point_offsets[i], point_offsets[j]
        ei = np.arange(ci + 1, point_offsets[i + 1])
        ej = np.arange(cj + 1, point_offsets[j + 1])
        pairs.append(np.array([[ci, cj]]))
        pairs.append(np.stack([np.full(len(ej), ci), ej], axis=1))
        pairs.append(np.stack([ei, np.full(len(ei), cj)], axis=1))
        ui = positions[ei] - positions[ci]
        uj = positions[ej] - positions[cj]
        ui /= np.linalg.norm(ui, axis=1, keepdims=True)
        uj /= np.linalg.norm(uj, axis=1, keepdims=True)
        a, b = np.nonzero(ui @ uj.T > SAME_SIDE)
        pairs.append(np.stack([ei[a], ej[b]], axis=1))
    links = np.concatenate(pairs).astype(np.int64)
    colours = _edge_colours(links, len(positions))
    return np.ascontiguousarray(links[np.argsort(colours, kind="stable")])


def _edge_colours(links: np.ndarray, point_count: int) -> np.ndarray:
    """Greedy edge colouring: (L,) colour of each link, first free colour at both ends."""
    used: list[set[int]] = [set() for _ in range(point_count)]
    colours = np.empty(len(links), dtype=np.int64)
    for e, (p, q) in enumerate(links.tolist()):
        taken = used[p] | used[q]
        c = 0
        while c in taken:
            c += 1
        colours[e] = c
        used[p].add(c)
        used[q].add(c)
    return colours


def _clusters(
    point_offsets: np.ndarray, offsets: np.ndarray, neighbors: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """CSR of each sphere's cluster: its own points, then its neighbours' points."""
    members = []
    for i in range(len(point_offsets) - 1):
        spheres = np.concatenate([[i], neighbors[offsets[i] : offsets[i + 1]]])
        members.append(
            np.concatenate([np.arange(point_offsets[s], point_offsets[s + 1]) for s in spheres])
        )
    cluster_offsets = np.concatenate([[0], np.cumsum([len(m) for m in members])]).astype(np.int64)
    return cluster_offsets, np.concatenate(members).astype(np.int64)


def _cluster_shape(
    positions: np.ndarray,
    masses: np.ndarray,
    cluster_offsets: np.ndarray,
    cluster_points: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per cluster member ``D_p = m_p A^-1 (X_p - X_bar)`` and ``X_p - X_bar``."""
    shape = np.empty((len(cluster_points), 3))
    rest_offsets = np.empty((len(cluster_points), 3))
    for i in range(len(cluster_offsets) - 1):
        members = cluster_points[cluster_offsets[i] : cluster_offsets[i + 1]]
        m = masses[members]
        mean = m @ positions[members] / m.sum()
        rel = positions[members] - mean
        moment = (rel * m[:, None]).T @ rel
        if np.linalg.cond(moment) > 1e10:
            raise SimulationError(
                f"sphere {i}: its cluster of {len(members)} points is degenerate (moment matrix "
                "singular); rebuild the organ"
            )
        shape[cluster_offsets[i] : cluster_offsets[i + 1]] = np.linalg.solve(
            moment, (rel * m[:, None]).T
        ).T
        rest_offsets[cluster_offsets[i] : cluster_offsets[i + 1]] = rel
    return shape, rest_offsets


def _mean_neighbor_distance(
    centers: np.ndarray, offsets: np.ndarray, neighbors: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    """(S,) mean distance from each sphere's centre to its neighbours' (its radius if none), m."""
    out = radii.copy()
    for i in range(len(radii)):
        ring = neighbors[offsets[i] : offsets[i + 1]]
        if len(ring):
            out[i] = np.linalg.norm(centers[ring] - centers[i], axis=1).mean()
    return out
