"""The second tier of a cut: when a stroke ends, its nodes become spheres again and a new
organ model is built, with no link across any swept surface (docs/cutting.md).

Spheres the blade passed through are given to nodes whole first, so no sphere straddles a cut.
Each connected group of nodes (a piece, one side of the cut) is re-sphered in rest coordinates
(``metacut.geometry.resphere``): medial points of its boundary (the organ surface, the swept
surface and the group's one-sided nodes), radius = distance to the nearest boundary point, gaps
filled, every node's mass to exactly one sphere. Rest lengths, cluster shapes and Laplacian
coordinates all come from rest positions, so the new rest state is stress-free.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from metacut.geometry import resphere
from metacut.geometry.node_lattice import connected_pieces
from metacut.geometry.sphere_graph import adjacency_csr, laplacian_rest
from metacut.io.surface_mesh import SurfaceMesh
from metacut.model.body import EXTENT_DISTANCE, POINTS_PER_SPHERE, TETRAHEDRON, BodyModel
from metacut.model.organ import Organ
from metacut.sim.cutting.node_region import NodeRegion, polar_rotations
from metacut.sim.cutting.skin_cut import SkinCut, binding_positions

#: Nodes whose displacement field places a new sphere's point.
INTERPOLATION_NODES = 8

#: Links per new sphere (the organ builder's cap).
MAX_LINKS = 9

#: Shrinks by 0.8 a new sphere may take to keep its extent points off a cut (0.8^3 = 0.51 of
#: its radius); one that needs more gives its mass away. At 0.8^6 a 0.66 mm sphere with the
#: mass of a 2.5 mm one was left, so stiff for its size that it exploded a few frames later.
FIT_SHRINKS = 3

#: A node within this many spacings of a new ball counts as covered by it
#: (``resphere.nodes_to_spheres``).
COVER_MARGIN = 0.5

#: Gap, in lattice spacings, across which a group of spheres joins a group it sees (a sphere
#: whose dense neighbours gave their mass away can be left just short of touching the rest).
JOIN_REACH = 2.0

#: Heaviest sphere, in balls of tissue (rho 4/3 pi r^3): a new sphere above it gives its mass
#: away, a crossed sphere that would be is given to nodes whole. An uncut organ's spheres carry
#: 0.6 of their ball at most (they overlap); after 64 strokes of bench/cut_soak.py, 64 of 1 480
#: spheres carried over 8 balls (up to 93), and two such 1.3 mm spheres linked to each other
#: (mass ratio 12) blew up with no blade near them.
MAX_DENSITY = 4.0

#: Smallest new sphere, in lattice spacings; a smaller one gives its mass away. Its links to
#: neighbours 20-40 times heavier are too stiff for the substep (``(omega h)^2`` up to 45): at
#: stroke 113 of bench/cut_soak.py a 1.7 mm sphere (0.34 s) rang up to 4 m/s in five frames.
MIN_RADIUS = 0.4

#: Nearest spheres a new sphere without links looks among for one it sees.
LONELY_CANDIDATES = 9


@dataclass(frozen=True, eq=False)
class Finished:
    """A stroke's result, in rest coordinates.

    Attributes:
        organ: the cut organ (new spheres, links, skin binding, swept surface).
        survivors: (S_old,) int64 new index of each old sphere, -1 for those re-sphered.
        new_spheres: (M,) int64 indices of the spheres made from nodes.
        donors: (N,) int64 the node slots whose displacement field places the new spheres'
            points (:func:`finished_points`).
        donor_groups: (N,) int64 each donor's node group (one side of the cut).
        sphere_groups: (M,) int64 the node group each new sphere was made from; only its
            group's nodes place it (nodes across the cut, near in rest, are far now).
    """

    organ: Organ
    survivors: np.ndarray
    new_spheres: np.ndarray
    donors: np.ndarray
    donor_groups: np.ndarray
    sphere_groups: np.ndarray


def node_groups(region: NodeRegion) -> tuple[np.ndarray, np.ndarray, int]:
    """Active node slots, their group label and the group count (connected over the visible
    neighbour pairs)."""
    active = np.flatnonzero(region.node_active)
    if active.size == 0:
        return active, np.zeros(0, dtype=np.int64), 0
    local = np.full(region.capacity, -1, dtype=np.int64)
    local[active] = np.arange(len(active))
    rows = region.neighbors[active]
    owner = np.repeat(np.arange(len(active)), rows.shape[1])
    other = rows.ravel()
    valid = other >= 0
    other_slot = other[valid] - region.sphere_point_count
    pairs_a = owner[valid]
    pairs_b = local[other_slot]
    keep = pairs_b >= 0
    pairs = np.stack([pairs_a[keep], pairs_b[keep]], axis=1)
    labels, count = connected_pieces(len(active), pairs)
    return active, labels, int(count)


#: Skin vertices bound again per finish stage (about 15 ms on the SOFA liver bench).
REBIND_CHUNK = 256


def finish_stages(
    organ: Organ,
    region: NodeRegion,
    crosses: Callable[[np.ndarray, np.ndarray], np.ndarray],
    sweep_triangles: np.ndarray,
    rebind: Callable[[Organ, np.ndarray], tuple[np.ndarray, np.ndarray]],
    surface_cut: Callable[[SurfaceMesh], SkinCut | None] | None = None,
) -> Generator[None, None, Finished]:
    """The organ after the stroke whose nodes are in ``region``, in stages: the generator
    yields between them (each group's re-sphering, the new spheres' fit and links, the skin)
    and returns the :class:`Finished` result. Past its first stage (which gives isolated
    lumps' mass to nodes) it reads rest data only, so the nodes may go on moving between
    stages.

    Args:
        organ: the organ the stroke started from.
        region: its nodes and the edits made (the crossed spheres must already be absorbed).
        crosses: (starts, ends) -> bool mask of rest segments crossing any swept surface.
        sweep_triangles: (T, 3, 3) every swept triangle so far (rest), m.
        rebind: (new organ, (M, 3) rest binding positions, m) -> their skin indices and
            weights.
        surface_cut: the organ's surface -> the surface opened along the stroke and closed
            by cut faces (``skin_cut.cut_organ_surface``), or None where it misses; None
            keeps the surface as it is.
    """
    model = region.model
    s = region.lattice.spacing
    rest = model.point_rest_positions
    survivors_mask = ~region.dead
    old_count = model.sphere_count
    survivors = np.full(old_count, -1, dtype=np.int64)
    survivors[survivors_mask] = np.arange(int(survivors_mask.sum()))
    centres = [organ.sphere_centers[survivors_mask]]
    radii = [organ.sphere_radii[survivors_mask] * region.radius_scales[survivors_mask]]
    kept = 1.0 - region.taken / region.sphere_masses
    masses = [organ.sphere_masses[survivors_mask] * np.maximum(kept[survivors_mask], 0.0)]
    # the piece (shell) each sphere's material belonged to when the stroke began: a stroke
    # only separates, so no new link, merge or mass share joins two of them (two pieces
    # adjacent in rest with no swept surface between them, 0.7 m apart, were linked: the
    # settle after the swap diverged, bench/cut_soak.py stroke 291)
    pieces = [region.sphere_shells[survivors_mask]]
    _give_lumps(region, centres[0], masses[0], pieces[0])
    active, labels, count = node_groups(region)
    surface = organ.surface
    surface_triangles = surface.vertices[surface.faces]
    max_radius = max(4.0 * s, float(np.median(organ.sphere_radii)))
    donors: list[np.ndarray] = []
    made_by = [np.full(int(survivors_mask.sum()), -1, dtype=np.int64)]
    for group in range(count):
        slots = active[labels == group]
        node_rest = rest[region.node_points[slots]]
        node_masses = model.point_masses[region.node_points[slots]]
        boundary, normals = _boundary(region, slots, surface_triangles, sweep_triangles, s)
        c, r, m, _ = resphere.nodes_to_spheres(
            node_rest,
            node_masses,
            s,
            boundary,
            normals,
            max_radius=max_radius,
            center_spacing=1.0,
            cover_margin=COVER_MARGIN * s,
        )
        centres.append(c)
        radii.append(r)
        masses.append(m)
        donors.append(slots)
        made_by.append(np.full(len(r), group, dtype=np.int64))
        pieces.append(np.full(len(r), region.sphere_shells[region.node_owner[slots[0]]]))
        yield
    centres_all = np.concatenate(centres)
    radii_all = np.concatenate(radii)
    masses_all = np.concatenate(masses)
    pieces_all = np.concatenate(pieces)
    new_first = int(survivors_mask.sum())
    radii_all[new_first:], straddling = _fit_extent(
        centres_all[new_first:], radii_all[new_first:], crosses
    )
    # an old sphere too small to own a lattice site is not absorbed when the blade crosses it
    old_straddling = _straddling(centres_all[:new_first], radii_all[:new_first], crosses)
    dense = _too_dense(masses_all[new_first:], radii_all[new_first:], model.density)
    centres_all, radii_all, masses_all, kept = _merge_away(
        centres_all,
        radii_all,
        masses_all,
        new_first,
        np.concatenate(
            [old_straddling, straddling | dense | (radii_all[new_first:] < MIN_RADIUS * s)]
        ),
        crosses,
        pieces_all,
    )
    pieces_all = pieces_all[kept]
    position = np.cumsum(kept) - 1
    alive = survivors >= 0
    survivors[alive] = np.where(kept[survivors[alive]], position[survivors[alive]], -1)
    new_first = int(kept[:new_first].sum())
    new_spheres = np.arange(new_first, len(radii_all), dtype=np.int64)
    links = _links(
        organ, region, survivors, centres_all, radii_all, new_spheres, crosses, pieces_all
    )
    yield
    offsets, neighbors = adjacency_csr(links, len(radii_all))
    shells = _shells(links, len(radii_all))
    lengths = np.linalg.norm(centres_all[links[:, 0]] - centres_all[links[:, 1]], axis=1)
    skin_indices = organ.skin_sphere_indices.copy()
    skin_weights = organ.skin_weights.copy()
    remapped = survivors[skin_indices]
    lost = (remapped < 0) & (skin_weights > 0.0)
    cut = replace(
        organ,
        sphere_centers=centres_all,
        sphere_radii=radii_all,
        sphere_masses=masses_all,
        sphere_shells=shells,
        link_pairs=links,
        link_rest_lengths=lengths,
        sphere_neighbor_offsets=offsets,
        sphere_neighbor_indices=neighbors,
        sphere_laplacian_rest=laplacian_rest(centres_all, offsets, neighbors),
        skin_sphere_indices=np.where(remapped < 0, 0, remapped),
        skin_weights=skin_weights,
        cut_triangles=sweep_triangles,
        link_diagonals=_kept_diagonals(model.link_diagonals, organ.link_pairs, survivors, links),
    )
    yield
    redo = lost.any(axis=1)
    opened = None if surface_cut is None else surface_cut(organ.surface)
    if opened is not None:
        sources = opened.sources
        old = np.maximum(sources, 0)
        cut = replace(
            cut,
            surface=opened.surface,
            skin_sphere_indices=np.where(sources[:, None] >= 0, cut.skin_sphere_indices[old], 0),
            skin_weights=np.where(sources[:, None] >= 0, cut.skin_weights[old], 0.0),
        )
        redo = np.where(sources >= 0, redo[old], True) | opened.rebind
        yield
    positions = binding_positions(cut.surface)
    vertices = np.flatnonzero(redo | bound_across(cut, positions, crosses))
    if vertices.size:
        skin_indices = cut.skin_sphere_indices.copy()
        skin_weights = cut.skin_weights.copy()
        width = skin_indices.shape[1]
        for start in range(0, len(vertices), REBIND_CHUNK):
            if start:
                yield
            chunk = vertices[start : start + REBIND_CHUNK]
            indices, weights = rebind(cut, positions[chunk])
            skin_indices[chunk] = indices[:, :width]
            skin_weights[chunk] = weights[:, :width]
        cut = replace(cut, skin_sphere_indices=skin_indices, skin_weights=skin_weights)
    slots = np.concatenate(donors) if donors else np.zeros(0, dtype=np.int64)
    donor_groups = np.repeat(np.arange(count, dtype=np.int64), [len(d) for d in donors])
    sphere_groups = np.concatenate(made_by)[kept][new_first:]
    return Finished(cut, survivors, new_spheres, slots, donor_groups, sphere_groups)


def finished_points(
    region: NodeRegion,
    finished: Finished,
    positions: np.ndarray,
    velocities: np.ndarray,
    rotations: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(5 S_new, 3) current positions and velocities (m, m/s) of the cut organ's points in its
    sphere order (centre, then the four extent points, as ``metacut.model.body`` places them
    at rest), from the stroke's (P, 3) ``positions`` and ``velocities`` (sphere points, then
    node slots) and its spheres' (S_old, 3, 3) ``rotations``: old spheres keep theirs (one the
    blade went through takes its rest shape, turned by its rotation), new ones follow the
    nodes' displacement field."""
    organ = finished.organ
    return _new_points(
        region,
        positions,
        velocities,
        rotations,
        finished.survivors,
        organ.sphere_centers,
        organ.sphere_radii,
        finished.new_spheres,
        finished.donors,
        finished.donor_groups,
        finished.sphere_groups,
    )


def split_crossed(
    region: NodeRegion,
    spheres: np.ndarray,
    crosses: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """How the living ``spheres`` a cut passed through leave it at a stroke's end.

    A sphere keeps the lattice sites it sees from its centre (no cut between them) and gives
    the others to nodes; its radius shrinks by 0.8 at a time (at most ``FIT_SHRINKS``) until no
    extent point lies across a cut, and ``region.radius_scales`` records the factor. One that
    cannot be fitted so, or that would then carry more than ``MAX_DENSITY`` balls of tissue,
    is given whole. Giving them all whole turned 25 spheres of 15-32 mm
    into 1 258 nodes at bench/cut.py's first stroke, re-sphered into 137 spheres.

    Returns:
        whole: (W,) int64 spheres to give to nodes whole.
        sites: (K,) int64 lattice sites of the others, across a cut from their centre.
    """
    model = region.model
    lattice = region.lattice
    rest = model.point_rest_positions
    centres = rest[model.sphere_points[spheres, 0]]
    radii = model.sphere_rest_radii[spheres]
    scales = np.ones(len(spheres))
    todo = np.arange(len(spheres))
    for _ in range(FIT_SHRINKS + 1):
        ends = (
            centres[todo, None, :]
            + TETRAHEDRON[None] * (EXTENT_DISTANCE * radii[todo] * scales[todo])[:, None, None]
        )
        bad = crosses(np.repeat(centres[todo], 4, axis=0), ends.reshape(-1, 3))
        todo = todo[bad.reshape(-1, 4).any(axis=1)]
        if todo.size == 0:
            break
        scales[todo] *= 0.8
    fitted = np.ones(len(spheres), dtype=bool)
    fitted[todo] = False
    local = np.full(len(region.dead), -1, dtype=np.int64)
    local[spheres[fitted]] = np.flatnonzero(fitted)
    sites = np.flatnonzero((local[lattice.owners] >= 0) & (region.site_nodes < 0))
    owner = local[lattice.owners[sites]]
    seen = ~crosses(centres[owner], lattice.positions[sites])
    kept = np.bincount(
        owner[seen], weights=lattice.site_masses[sites[seen]], minlength=len(spheres)
    )
    fitted &= ~_too_dense(kept, radii * scales, model.density)
    seen &= fitted[owner]
    region.radius_scales[spheres[fitted]] = scales[fitted]
    return spheres[~fitted], sites[~seen & fitted[owner]]


def _kept_diagonals(
    diagonals: np.ndarray, pairs: np.ndarray, survivors: np.ndarray, links: np.ndarray
) -> np.ndarray:
    """(L,) int64 diagonal choice of each link of the cut organ: a pair the cut left keeps
    its own (``diagonals`` (L_old,) of the old ``pairs``), a new pair gets -1 (chosen when
    the body is built)."""
    count = max(int(survivors.max(initial=-1)) + 1, int(links.max(initial=-1)) + 1)
    old = survivors[pairs]
    kept = np.all(old >= 0, axis=1)
    keys = old[kept, 0] * count + old[kept, 1]
    order = np.argsort(keys)
    keys, choices = keys[order], diagonals[kept][order]
    wanted = links[:, 0] * count + links[:, 1]
    at = np.minimum(np.searchsorted(keys, wanted), max(len(keys) - 1, 0))
    found = (keys[at] == wanted) if len(keys) else np.zeros(len(links), dtype=bool)
    result = np.full(len(links), -1, dtype=np.int64)
    result[found] = choices[at[found]]
    return result


def _fit_extent(
    centres: np.ndarray,
    radii: np.ndarray,
    crosses: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """Radii shrunk (by 0.8 at a time, at most 0.8^FIT_SHRINKS) until no extent point of a
    new sphere lies across a cut from its centre (the points' links would cross it); and (M,)
    bool the spheres still straddling a cut then (their centre lies near it)."""
    radii = radii.copy()
    todo = np.arange(len(radii))
    for _ in range(FIT_SHRINKS + 1):
        if todo.size == 0:
            break
        offsets = TETRAHEDRON[None] * (EXTENT_DISTANCE * radii[todo])[:, None, None]
        ends = centres[todo, None, :] + offsets
        starts = np.repeat(centres[todo], 4, axis=0)
        bad = crosses(starts, ends.reshape(-1, 3)).reshape(-1, 4).any(axis=1)
        todo = todo[bad]
        radii[todo] *= 0.8
    straddling = np.zeros(len(radii), dtype=bool)
    straddling[todo] = True
    radii[todo] /= 0.8
    return radii, straddling


def _too_dense(masses: np.ndarray, radii: np.ndarray, density: float) -> np.ndarray:
    """(M,) bool spheres heavier than ``MAX_DENSITY`` times their ball of tissue."""
    return masses > MAX_DENSITY * density * (4.0 / 3.0 * np.pi) * radii**3


def _merge_away(
    centres: np.ndarray,
    radii: np.ndarray,
    masses: np.ndarray,
    new_first: int,
    straddling: np.ndarray,
    crosses: Callable[[np.ndarray, np.ndarray], np.ndarray],
    pieces: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Drop the spheres that straddle a cut (``straddling`` (S,) bool) and the new ones (from
    ``new_first`` on) that coincide with an earlier sphere, sharing each one's mass among the
    nearest remaining spheres that it sees (no cut between the centres) by their ball
    volumes, so total mass is unchanged. (All of it to the nearest one it sees made spheres
    of up to 190 balls of tissue after 140 strokes of bench/cut_soak.py.) Returns the centres,
    radii and masses kept and (S,) bool which were. Mass stays within its piece (``pieces``
    (S,) int64) where a sphere of it is seen."""
    count = len(radii)
    keep = ~straddling
    rounded = np.round(centres / 1e-7).astype(np.int64)
    _, first = np.unique(rounded, axis=0, return_index=True)
    duplicate = np.ones(count, dtype=bool)
    duplicate[first] = False
    duplicate[:new_first] = False
    keep &= ~duplicate
    gone = np.flatnonzero(~keep)
    kept = np.flatnonzero(keep)
    if gone.size == 0 or kept.size == 0:
        return centres, radii, masses, np.ones(count, dtype=bool)
    k = min(LONELY_CANDIDATES, len(kept))
    _, near = cKDTree(centres[kept]).query(centres[gone], k=k)
    near = kept[np.asarray(near).reshape(len(gone), k)]
    starts = np.repeat(centres[gone], k, axis=0)
    visible = ~crosses(starts, centres[near.ravel()]).reshape(near.shape)
    preferred = visible & (pieces[near] == pieces[gone][:, None])
    seen = np.where(preferred.any(axis=1)[:, None], preferred, visible)
    seen[~seen.any(axis=1), 0] = True  # none seen: the nearest
    weights = np.where(seen, radii[near] ** 3, 0.0)
    shares = masses[gone, None] * weights / weights.sum(axis=1, keepdims=True)
    masses = masses.copy()
    np.add.at(masses, near.ravel(), shares.ravel())
    return centres[keep], radii[keep], masses[keep], keep


def _straddling(
    centres: np.ndarray,
    radii: np.ndarray,
    crosses: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> np.ndarray:
    """(S,) bool spheres with an extent point across a cut from their centre."""
    ends = centres[:, None, :] + TETRAHEDRON[None] * (EXTENT_DISTANCE * radii)[:, None, None]
    starts = np.repeat(centres, 4, axis=0)
    return crosses(starts, ends.reshape(-1, 3)).reshape(-1, 4).any(axis=1)


def cut_link_mask(
    model: BodyModel, crosses: Callable[[np.ndarray, np.ndarray], np.ndarray]
) -> np.ndarray:
    """(L,) bool links of a cut organ's body whose rest segment crosses a swept surface (an
    extent-point link of two spheres on one side that passes across a curved cut)."""
    rest = model.point_rest_positions
    ends = model.link_points
    return crosses(rest[ends[:, 0]], rest[ends[:, 1]])


def _give_lumps(
    region: NodeRegion, survivor_centres: np.ndarray, masses: np.ndarray, pieces: np.ndarray
) -> None:
    """Isolated lumps give their mass to the nearest active node (a stroke's end), or, with no
    active node left, to the nearest surviving sphere (``survivor_centres`` (K, 3) m rest,
    ``masses`` (K,) kg, edited in place, ``pieces`` (K,) int64 their pieces), of the lump's
    piece where there is one: until then their mass left the organ."""
    model = region.model
    lumps = np.flatnonzero(region.lumps)
    active = np.flatnonzero(region.node_active)
    if lumps.size == 0:
        return
    rest = model.point_rest_positions
    if active.size == 0:
        if len(masses) == 0:
            region.node_active[lumps] = True  # each a group of its own, re-sphered
            region.lumps[lumps] = False
            return
        nearest = _nearest_of_piece(
            survivor_centres,
            pieces,
            rest[region.node_points[lumps]],
            region.sphere_shells[region.node_owner[lumps]],
        )
        np.add.at(masses, nearest, model.point_masses[region.node_points[lumps]])
        model.point_masses[region.node_points[lumps]] = 0.0
        region.lumps[lumps] = False
        return
    nearest = _nearest_of_piece(
        rest[region.node_points[active]],
        region.sphere_shells[region.node_owner[active]],
        rest[region.node_points[lumps]],
        region.sphere_shells[region.node_owner[lumps]],
    )
    for lump, target in zip(lumps, active[nearest], strict=True):
        model.point_masses[region.node_points[target]] += model.point_masses[
            region.node_points[lump]
        ]
        model.point_masses[region.node_points[lump]] = 0.0
        region.lumps[lump] = False


def _nearest_of_piece(
    points: np.ndarray, pieces: np.ndarray, queries: np.ndarray, query_pieces: np.ndarray
) -> np.ndarray:
    """(Q,) int64 index of the nearest of ``points`` (K, 3) of each query's piece among its
    LONELY_CANDIDATES nearest, else the nearest."""
    k = min(LONELY_CANDIDATES, len(points))
    _, near = cKDTree(points).query(queries, k=k)
    near = np.asarray(near).reshape(len(queries), k)
    same = pieces[near] == query_pieces[:, None]
    first = np.argmax(same, axis=1)
    return np.where(same.any(axis=1), near[np.arange(len(queries)), first], near[:, 0])


def _boundary(
    region: NodeRegion,
    slots: np.ndarray,
    surface_triangles: np.ndarray,
    sweep_triangles: np.ndarray,
    s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Boundary samples of one node group and their inward normals: the organ's surface and
    the swept surfaces near it. The interface with the old spheres around the group is left
    out (the new balls may grow into them, as spheres overlap anyway), unless nothing else
    bounds the group: with it the group is a thin shell and its balls are small (the first
    stroke of bench/cut_soak.py re-sphered 2 587 nodes into 433 spheres with it, 245 without;
    SOFA liver bench 500 -> 598 spheres with it, 563 without)."""
    rest = region.model.point_rest_positions
    nodes = rest[region.node_points[slots]]
    parts = []
    for triangles in (surface_triangles, sweep_triangles):
        if len(triangles):
            parts.append(
                resphere.boundary_samples_from_triangles(
                    triangles, nodes, s, sample_spacing=0.5 * s, max_distance=2.0 * s
                )
            )
    if sum(len(p[0]) for p in parts) == 0:
        parts.append(resphere.boundary_samples_from_nodes(nodes, s)[:2])
    points = np.concatenate([p[0] for p in parts])
    normals = np.concatenate([p[1] for p in parts])
    return points, normals


def _links(
    organ: Organ,
    region: NodeRegion,
    survivors: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    new_spheres: np.ndarray,
    crosses: Callable[[np.ndarray, np.ndarray], np.ndarray],
    pieces: np.ndarray,
) -> np.ndarray:
    """Sphere links of the cut organ: surviving old links whose point links were all kept, and
    links of overlapping new spheres (with each other and with survivors) that cross no cut
    and join no two pieces of the stroke's start (``pieces`` (S,) int64)."""
    model = region.model
    pairs = organ.link_pairs
    keep = (survivors[pairs[:, 0]] >= 0) & (survivors[pairs[:, 1]] >= 0)
    ends = model.link_points[region.link_cut]
    cut_a = model.point_spheres[ends[:, 0]]
    cut_b = model.point_spheres[ends[:, 1]]
    count = model.sphere_count
    cut_keys = np.concatenate([cut_a * count + cut_b, cut_b * count + cut_a])
    keep &= ~np.isin(pairs[:, 0] * count + pairs[:, 1], cut_keys)
    old = survivors[pairs[keep]]
    new = resphere.links_between(centres, radii, new_spheres, crosses)
    new = new[pieces[new[:, 0]] == pieces[new[:, 1]]]
    new = new[np.argsort(_span(new, centres, radii), kind="stable")]
    degree = np.bincount(old.ravel(), minlength=len(radii))
    chosen = _greedy_capped(new, degree, MAX_LINKS)
    links = np.concatenate(
        [
            old,
            new[chosen],
            _lonely_links(
                links_so_far(old, new[chosen], len(radii)), centres, new_spheres, crosses, pieces
            ),
        ]
    )
    links = _join_fragments(
        links.astype(np.int64),
        centres,
        radii,
        crosses,
        JOIN_REACH * region.lattice.spacing,
        pieces,
    )
    links = np.sort(links, axis=1)
    return np.unique(links[links[:, 0] != links[:, 1]], axis=0)


def _join_fragments(
    links: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    crosses: Callable[[np.ndarray, np.ndarray], np.ndarray],
    reach: float,
    pieces: np.ndarray,
) -> np.ndarray:
    """``links`` plus, for each connected group of spheres, its shortest link to a sphere of
    another group within ``reach`` (m) of touching it (``|c_i - c_j| < r_i + r_j + reach``)
    with no cut between their centres, in the same piece of the stroke's start (``pieces``):
    material on one side of a cut stays one piece, while pieces a cut separated have no such
    pair."""
    count = len(radii)
    for _ in range(3):
        labels = _shells(links, count)
        k = min(LONELY_CANDIDATES, count)
        distance, near = cKDTree(centres).query(centres, k=k)
        distance = np.asarray(distance).reshape(count, k)
        near = np.asarray(near).reshape(count, k)
        source = np.repeat(np.arange(count), k)
        target = near.ravel()
        gap = distance.ravel()
        touching = (
            (labels[source] != labels[target])
            & (pieces[source] == pieces[target])
            & (gap < radii[source] + radii[target] + reach)
        )
        source, target, gap = source[touching], target[touching], gap[touching]
        if source.size == 0:
            return links
        clear = ~crosses(centres[source], centres[target])
        source, target, gap = source[clear], target[clear], gap[clear]
        if source.size == 0:
            return links
        order = np.lexsort((gap, labels[source]))
        first = np.unique(labels[source][order], return_index=True)[1]
        links = np.concatenate([links, np.stack([source[order][first], target[order][first]], 1)])
    return links


def links_so_far(old: np.ndarray, new: np.ndarray, count: int) -> np.ndarray:
    """(S,) int64 links per sphere."""
    return np.bincount(np.concatenate([old.ravel(), new.ravel()]), minlength=count)


def _lonely_links(
    degree: np.ndarray,
    centres: np.ndarray,
    new_spheres: np.ndarray,
    crosses: Callable[[np.ndarray, np.ndarray], np.ndarray],
    pieces: np.ndarray,
) -> np.ndarray:
    """A link from each new sphere left without any to its nearest sphere of its piece
    (``pieces``) it sees (no cut between their centres), so no sphere of a piece floats free
    of it."""
    lonely = new_spheres[degree[new_spheres] == 0]
    if lonely.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    k = min(LONELY_CANDIDATES, len(centres))
    _, near = cKDTree(centres).query(centres[lonely], k=k)
    near = np.asarray(near).reshape(len(lonely), k)[:, 1:]
    starts = np.repeat(centres[lonely], near.shape[1], axis=0)
    blocked = crosses(starts, centres[near.ravel()]).reshape(near.shape)
    blocked |= pieces[near] != pieces[lonely][:, None]
    first = np.argmax(~blocked, axis=1)
    found = ~blocked[np.arange(len(lonely)), first]
    return np.stack([lonely[found], near[np.arange(len(lonely)), first][found]], axis=1)


def _span(pairs: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """``|c_i - c_j| / (r_i + r_j)`` of each pair (deepest overlap smallest)."""
    gap = np.linalg.norm(centres[pairs[:, 0]] - centres[pairs[:, 1]], axis=1)
    return gap / (radii[pairs[:, 0]] + radii[pairs[:, 1]])


def _greedy_capped(pairs: np.ndarray, degree: np.ndarray, cap: int) -> np.ndarray:
    """(P,) bool: pairs taken in order while both ends have fewer than ``cap`` links; then
    each sphere left without any link takes its first pair (so none is left alone)."""
    return _greedy_capped_kernel(
        np.ascontiguousarray(pairs, dtype=np.int64), degree.astype(np.int64), int(cap)
    )


@njit(cache=True)
def _greedy_capped_kernel(pairs, degree, cap):
    """:func:`_greedy_capped` over (P, 2) int64 ``pairs`` and (S,) int64 ``degree`` (edited:
    a copy). As a loop over Python lists, the few thousand small objects it made set off a
    full garbage collection in the SOFA liver bench's second finish (73 ms, over the 170 000
    objects a simulation holds)."""
    chosen = np.zeros(pairs.shape[0], dtype=np.bool_)
    for e in range(pairs.shape[0]):
        a, b = pairs[e, 0], pairs[e, 1]
        if degree[a] < cap and degree[b] < cap:
            chosen[e] = True
            degree[a] += 1
            degree[b] += 1
    for e in range(pairs.shape[0]):
        a, b = pairs[e, 0], pairs[e, 1]
        if not chosen[e] and (degree[a] == 0 or degree[b] == 0):
            chosen[e] = True
            degree[a] += 1
            degree[b] += 1
    return chosen


def _shells(links: np.ndarray, count: int) -> np.ndarray:
    return connected_pieces(count, links)[0]


def bound_across(
    organ: Organ,
    positions: np.ndarray,
    crosses: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> np.ndarray:
    """(V,) bool vertices (seen from their (V, 3) binding positions) bound to a sphere whose
    centre they cannot see across a cut."""
    indices = organ.skin_sphere_indices
    weights = organ.skin_weights
    vertices = np.repeat(positions[:, None, :], indices.shape[1], axis=1)
    centres = organ.sphere_centers[indices]
    used = weights > 0.0
    blocked = np.zeros(indices.shape, dtype=bool)
    blocked[used] = crosses(vertices[used], centres[used])
    return blocked.any(axis=1)


def _new_points(
    region: NodeRegion,
    positions: np.ndarray,
    velocities: np.ndarray,
    rotations: np.ndarray,
    survivors: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    new_spheres: np.ndarray,
    slots: np.ndarray,
    slot_groups: np.ndarray,
    sphere_groups: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Current positions and velocities of every point of the cut organ's body."""
    model = region.model
    count = len(radii)
    rest_points = np.concatenate(
        [
            centres[:, None, :],
            centres[:, None, :] + TETRAHEDRON[None] * (EXTENT_DISTANCE * radii)[:, None, None],
        ],
        axis=1,
    )
    new_x = np.empty((count, POINTS_PER_SPHERE, 3))
    new_v = np.empty((count, POINTS_PER_SPHERE, 3))
    old = np.flatnonzero(survivors >= 0)
    moved = positions[model.sphere_points[old]]
    speeds = velocities[model.sphere_points[old]]
    # A sphere the blade went through (its own links cut, so its points drifted apart: one
    # came out 6.6x its rest size at stroke 129 of bench/cut_soak.py) takes its rest shape,
    # turned by its rotation and moving with its centre.
    through = np.flatnonzero(region.crossed[old] | (region.radius_scales[old] != 1.0))
    if through.size:
        local = rest_points[survivors[old[through]], 1:] - rest_points[survivors[old[through]], :1]
        moved[through, 1:] = moved[through, :1] + np.einsum(
            "sij,sej->sei", rotations[old[through]], local
        )
        speeds[through, 1:] = speeds[through, :1]
    new_x[survivors[old]] = moved
    new_v[survivors[old]] = speeds
    if new_spheres.size:
        gradients = region.deformation_gradients(positions, np.arange(region.capacity))
    for group in np.unique(sphere_groups):
        spheres = new_spheres[sphere_groups == group]
        own = slots[slot_groups == group]
        new_x[spheres], new_v[spheres] = _field_placed(
            region, positions, velocities, own, gradients[own], rest_points[spheres]
        )
    return new_x.reshape(-1, 3), new_v.reshape(-1, 3)


def _field_placed(
    region: NodeRegion,
    positions: np.ndarray,
    velocities: np.ndarray,
    slots: np.ndarray,
    gradients: np.ndarray,
    rest_points: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(M, 5, 3) current positions and velocities of new spheres whose (M, 5, 3) rest points
    lie in the node group ``slots``, by that group's displacement field (``gradients``
    (len(slots), 3, 3), the slots' MLS deformation gradients)."""
    points = region.node_points[slots]
    rest = region.model.point_rest_positions[points]
    targets = rest_points.reshape(-1, 3)
    k = min(INTERPOLATION_NODES, len(slots))
    distance, nearest = cKDTree(rest).query(targets, k=k)
    distance = np.asarray(distance).reshape(len(targets), k)
    nearest = np.asarray(nearest).reshape(len(targets), k)
    h = np.maximum(distance[:, -1:] * 1.5, 1e-9)
    weight = np.maximum(h**2 - distance**2, 0.0) ** 3
    weight /= weight.sum(axis=1, keepdims=True)
    offsets = targets[:, None, :] - rest[nearest]
    moved = positions[points][nearest] + np.einsum("tkij,tkj->tki", gradients[nearest], offsets)
    placed = np.einsum("tk,tki->ti", weight, moved).reshape(-1, POINTS_PER_SPHERE, 3)
    # Extent points by the rotation of the field's gradient at the centre, so a new sphere
    # starts in its rest shape: through F itself, nodes torn at a cut placed them up to 8x
    # their rest distance (bench/cut_soak.py, stroke 100), and the sphere later blew up.
    at_centre = weight.reshape(-1, POINTS_PER_SPHERE, k)[:, 0]
    blend = np.einsum(
        "sk,skij->sij", at_centre, gradients[nearest.reshape(-1, POINTS_PER_SPHERE, k)[:, 0]]
    )
    local = rest_points[:, 1:] - rest_points[:, :1]
    placed[:, 1:] = placed[:, :1] + np.einsum("sij,sej->sei", polar_rotations(blend), local)
    speeds = np.einsum("tk,tki->ti", weight, velocities[points][nearest])
    return placed, speeds.reshape(-1, POINTS_PER_SPHERE, 3)
