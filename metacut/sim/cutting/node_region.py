"""The first tier of a cut: during a stroke, spheres near the blade give their material to
meshfree nodes and links the blade passes through are removed, all as local edits of arrays
reserved when the stroke starts (docs/cutting.md).

Node slots follow the sphere points in the body's point arrays (point ``P_s + n`` is slot n), so
nodes, spheres and the links between them are solved in one XPBD sweep. Per frame:

1. lattice sites within the band around the blade become nodes; their mass is taken from the
   sphere whose power cell holds them (mass is moved, never created); a sphere left with less
   than ``KEEP_MIN`` of its mass, or a small one, gives all of it and dies (its points then
   follow the nodes, for the skin);
2. every link, node neighbour pair and node-sphere coupling whose rest segment crosses the
   triangles swept this frame is removed (the visibility criterion);
3. the MLS moment matrices of every node that gained or lost a neighbour are rebuilt; a node
   left with fewer than ``MIN_NEIGHBORS`` neighbours, or an ill-conditioned moment matrix, is
   merged away (its mass shared among its visible neighbours).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from metacut.model.body import LINK_STIFFNESS_CALIBRATION, POINTS_PER_SPHERE, BodyModel
from metacut.sim.cutting.site_lattice import NEIGHBOR_OFFSETS, SiteLattice
from metacut.sim.mls import kernels as mls

#: A sphere keeping less than this fraction of its mass gives the rest to its nodes.
KEEP_MIN = 0.3

#: Nodes need this many visible neighbours (a 3-D moment matrix needs 4 non-coplanar).
MIN_NEIGHBORS = 4

#: Rounds of merging weak nodes per edit (a merge can leave a neighbour weak in turn).
MERGE_ROUNDS = 3

#: Rounds of widening the band where its edge nodes see too few neighbours.
EDGE_ROUNDS = 2

#: Largest moment-matrix condition number a node may keep.
MAX_CONDITION = 1e6

#: Neighbour slots per node (the 26 of the lattice block).
NEIGHBOR_SLOTS = 26

#: Spheres a node couples to at most: those whose balls its lattice cell reaches. Two (and
#: only nodes inside a ball) left the interface of a half-node beam a hinge (1.22x the
#: all-sphere sag, slope jump 0.25x); four over cells reach 0.95-1.10x, slope jumps under
#: 0.08x, at 60-200 spheres (docs/cutting.md, Coupling).
COUPLED_SPHERES = 4

#: Coupling slots per node: the five points of each coupled sphere.
COUPLING_SLOTS = COUPLED_SPHERES * POINTS_PER_SPHERE

#: Follower slots: nodes a dead sphere's point follows.
FOLLOWER_SLOTS = 8

#: A segment-crossing test: (starts (M, 3), ends (M, 3), first triangle) -> (M,) bool.
Crossing = Callable[[np.ndarray, np.ndarray, int], np.ndarray]


class NodeRegion:
    """The nodes of one stroke and the edits it has made to the body.

    Args:
        model: the body (its point arrays hold ``capacity`` node slots after the sphere points;
            its masses, link compliances, clusters and constraint compliances are edited in
            place).
        sphere_points: P_s, the number of sphere points.
        capacity: node slots.
        lattice: the organ's site lattice with owners for ``model``'s spheres.
        crosses: the swept surface's crossing test.
        frozen: (S,) bool spheres that never give material (held by pins or graspers).
        coupling_base: index of the first of the ``capacity * COUPLING_SLOTS`` link slots
            reserved for node-sphere couplings (node n's are ``coupling_base + n K_c + k``).
        linked_compliances: further arrays of link compliances to edit like the model's (the
            solver's held copy).
    """

    def __init__(
        self,
        model: BodyModel,
        sphere_points: int,
        capacity: int,
        lattice: SiteLattice,
        crosses: Crossing,
        frozen: np.ndarray,
        coupling_base: int,
        linked_compliances: tuple[np.ndarray, ...] = (),
    ) -> None:
        self.model = model
        self.sphere_point_count = sphere_points
        self.capacity = capacity
        self.lattice = lattice
        self.crosses = crosses
        self.frozen = frozen
        self.coupling_base = coupling_base
        self.link_arrays = (model.link_compliances, *linked_compliances)
        s = lattice.spacing
        self.support = 2.0 * s
        material = model.material
        self.mu = material.shear_modulus
        self.lam = material.lame_lambda
        spheres = model.sphere_count
        self.sphere_masses = model.point_masses[model.sphere_points].sum(axis=1)
        self.taken = np.zeros(spheres)
        self.dead = np.zeros(spheres, dtype=bool)
        self.crossed = np.zeros(spheres, dtype=bool)
        #: (S,) int64 the piece (shell) of each sphere when the stroke began: material of two
        #: pieces never links again, even where no swept surface lies between them in rest (a
        #: piece a finish left apart, 0.35 m away, pulled a new node of another to 21 m/s).
        self.sphere_shells = model.point_shells[model.sphere_points[:, 0]].copy()
        self.radius_scales = np.ones(spheres)
        self.base_link_compliances = tuple(a.copy() for a in self.link_arrays)
        self.link_cut = np.zeros(model.link_count, dtype=bool)
        self.base_volume_compliances = model.volume_compliances.copy()
        self.base_laplacian_compliances = model.laplacian_compliances.copy()
        self.base_cluster_shape = model.cluster_shape.copy()
        self.node_points = sphere_points + np.arange(capacity, dtype=np.int64)
        self.node_active = np.zeros(capacity, dtype=bool)
        self.node_sites = np.full(capacity, -1, dtype=np.int64)
        self.site_nodes = np.full(lattice.site_count, -1, dtype=np.int64)
        self.node_owner = np.full(capacity, -1, dtype=np.int64)
        self.neighbors = np.full((capacity, NEIGHBOR_SLOTS), -1, dtype=np.int64)
        self.shape = np.zeros((capacity, NEIGHBOR_SLOTS, 3))
        self.self_shape = np.zeros((capacity, 3))
        self.rest_gradient = np.zeros((capacity, 3, 3))
        self.residual_weight = np.zeros((capacity, NEIGHBOR_SLOTS))
        self.condition = np.ones(capacity)
        self.supports = np.full(capacity, self.support)
        self.volumes = np.zeros(capacity)
        self.follower_points = np.zeros(0, dtype=np.int64)
        self.follower_nodes = np.zeros((0, FOLLOWER_SLOTS), dtype=np.int64)
        rest = model.point_rest_positions
        ends = model.link_points[:coupling_base]
        self.link_midpoints = cKDTree(0.5 * (rest[ends[:, 0]] + rest[ends[:, 1]]))
        self.link_reach = 0.5 * float(
            np.linalg.norm(rest[ends[:, 0]] - rest[ends[:, 1]], axis=1).max(initial=0.0)
        )
        self._gradients: np.ndarray | None = None
        #: (N,) bool nodes that lost a neighbour to the cut (the crack front's).
        self.lost_neighbors = np.zeros(capacity, dtype=bool)
        #: (N,) int64 adjacent sites each node sees that are still sphere material (they may
        #: become its neighbours later in the stroke).
        self.pending_neighbors = np.zeros(capacity, dtype=np.int64)
        self.lumps = np.zeros(capacity, dtype=bool)
        self.cluster_excluded = np.zeros(len(model.cluster_points), dtype=bool)
        self._cluster_owner = np.repeat(np.arange(spheres), np.diff(model.cluster_offsets))
        #: sorted keys ``a S + b`` (both orders) of sphere pairs with a cut link
        self._cut_pair_keys = np.zeros(0, dtype=np.int64)
        link_spheres = model.point_spheres[ends]
        order = np.argsort(link_spheres.ravel(), kind="stable")
        self._sphere_links = np.repeat(np.arange(len(ends)), 2)[order]
        self._sphere_link_offsets = np.searchsorted(
            link_spheres.ravel()[order], np.arange(spheres + 1)
        )
        self.used = 0
        self.merged = 0

    # ----------------------------------------------------------------------------- queries
    @property
    def node_count(self) -> int:
        return int(self.node_active.sum())

    def full(self, wanted: int) -> bool:
        return self.used + wanted > self.capacity

    def live_counts(self) -> tuple[int, int, int]:
        """Points, links and node slots in use so far: slots fill in order, so everything
        after these counts is unused (no mass, no link, no neighbour)."""
        return (
            self.sphere_point_count + self.used,
            self.coupling_base + self.used * COUPLING_SLOTS,
            self.used,
        )

    # ----------------------------------------------------------------------------- per frame
    def advance(
        self,
        band_polyline: np.ndarray,
        band: float,
        first_triangle: int,
        swept_starts: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray,
        rotations: np.ndarray,
    ) -> np.ndarray:
        """One frame's edits: nodes in the band around ``band_polyline`` (rest, (B, 3) m,
        ``band`` m), then separation across the triangles from ``first_triangle`` on, whose
        rest vertices are ``swept_starts`` ((T, 3), to find what may cross them).

        ``positions`` / ``velocities`` ((P, 3)) receive the new nodes; ``rotations`` (S, 3, 3)
        are the spheres' current frames. Returns the (P,) inverse-mass changes as the new
        masses ``model.point_masses`` (edited in place) imply; the caller refreshes the solver.
        """
        sites = self.lattice.sites_near(band_polyline, band)
        sites = sites[self.site_nodes[sites] < 0]
        sites = sites[~self.frozen[self.lattice.owners[sites]]]
        changed = self._add_nodes(sites, positions, velocities, rotations)
        changed = self._close_band(changed, positions, velocities, rotations)
        cut = np.zeros(self.capacity, dtype=bool)
        if len(swept_starts):
            cut = self._separate(first_triangle, swept_starts)
        self._rebuild_shapes(changed | cut, cut)
        return changed

    def absorb(
        self,
        spheres: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray,
        rotations: np.ndarray,
        sites: np.ndarray | None = None,
    ) -> None:
        """Give all the material of ``spheres``, and the lattice ``sites`` of others, to nodes
        (at a stroke's end, the material of the spheres a cut passed through that lies across
        it, so that no sphere straddles the cut)."""
        whole = np.flatnonzero(np.isin(self.lattice.owners, spheres) & (self.site_nodes < 0))
        if sites is not None:
            whole = np.union1d(whole, sites[self.site_nodes[sites] < 0])
        changed = self._add_nodes(whole, positions, velocities, rotations, spheres)
        self._rebuild_shapes(changed, np.zeros(self.capacity, dtype=bool))

    def follow(self, positions: np.ndarray) -> None:
        """Place the points of dead spheres by the nodes' displacement field (MLS
        interpolation, exact for affine motion), so the skin bound to them follows."""
        if self.follower_points.size == 0:
            return
        self._all_gradients(positions)
        out = positions[self.follower_points]
        mls.interpolate(
            positions,
            self.model.point_rest_positions,
            self.node_points,
            self.node_active,
            self.supports,
            self._gradients,
            self.rest_gradient,
            np.ascontiguousarray(self.model.point_rest_positions[self.follower_points]),
            self.follower_nodes,
            out,
        )
        positions[self.follower_points] = out

    def deformation_gradients(self, positions: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """(len(slots), 3, 3) MLS deformation gradients of the given node slots."""
        return self._all_gradients(positions)[slots]

    def _all_gradients(self, positions: np.ndarray) -> np.ndarray:
        """Every active node's MLS deformation gradient, into one (N, 3, 3) buffer kept for
        the stroke (the blade mapping and the followers need it every frame)."""
        if self._gradients is None:
            self._gradients = np.zeros((self.capacity, 3, 3))
        mls.deformation_gradients(
            positions,
            self.node_points,
            self.node_active,
            self.neighbors,
            self.shape,
            self._gradients,
        )
        return self._gradients

    def _add_nodes(
        self,
        sites: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray,
        rotations: np.ndarray,
        forced: np.ndarray | None = None,
    ) -> np.ndarray:
        """Turn ``sites`` into nodes (and whole spheres, when they fall below KEEP_MIN or are
        ``forced``)."""
        lattice = self.lattice
        model = self.model
        changed = np.zeros(self.capacity, dtype=bool)
        if sites.size == 0:
            return changed
        owners = lattice.owners[sites]
        taken = np.bincount(owners, weights=lattice.site_masses[sites], minlength=len(self.dead))
        after = self.taken + taken
        radii = model.sphere_rest_radii
        touched = np.flatnonzero(taken > 0.0)
        dying = touched[
            (after[touched] > (1.0 - KEEP_MIN) * self.sphere_masses[touched])
            | (radii[touched] <= 2.0 * lattice.spacing)
        ]
        if forced is not None:
            dying = np.union1d(dying, forced[self.lattice.owner_counts[forced] > 0])
        dying = dying[~self.dead[dying]]
        if dying.size:
            rest = np.flatnonzero(np.isin(lattice.owners, dying) & (self.site_nodes < 0))
            sites = np.union1d(sites, rest)
        if self.full(len(sites)):
            raise OverflowError(len(sites))
        slots = np.arange(self.used, self.used + len(sites))
        self.used += len(sites)
        owners = lattice.owners[sites]
        masses = lattice.site_masses[sites].copy()
        self.site_nodes[sites] = slots
        self.node_sites[slots] = sites
        self.node_owner[slots] = owners
        self.node_active[slots] = True
        points = self.node_points[slots]
        rest = lattice.positions[sites]
        positions[points], velocities[points] = self._placed(
            rest, owners, int(slots[0]), positions, velocities, rotations
        )
        model.point_rest_positions[points] = rest
        model.point_radii[points] = 0.5 * lattice.spacing
        self.taken += np.bincount(owners, weights=masses, minlength=len(self.dead))
        model.point_masses[points] = masses
        for sphere in dying:
            # Its nodes (new and earlier) take what is left of its mass, in proportion.
            mine = self.node_points[(self.node_owner == sphere) & (self.node_sites >= 0)]
            left = self.sphere_masses[sphere] - self.taken[sphere]
            share = model.point_masses[mine]
            if share.sum() > 0.0:
                model.point_masses[mine] += left * share / share.sum()
            self.taken[sphere] = self.sphere_masses[sphere]
            self.dead[sphere] = True
        self.volumes[: self.used] = (
            model.point_masses[self.node_points[: self.used]] / model.density
        )
        self._update_sphere_masses(np.unique(np.concatenate([owners, dying])))
        if dying.size:
            self._kill(dying)
        changed[slots] = True
        rows = self._rebuild_rows(slots)
        touched = rows[rows >= 0] - self.sphere_point_count
        self._rebuild_rows(np.setdiff1d(touched, slots))
        changed[touched] = True
        self._couple(slots)
        return changed

    def _placed(
        self,
        rest: np.ndarray,
        owners: np.ndarray,
        first_new: int,
        positions: np.ndarray,
        velocities: np.ndarray,
        rotations: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Current positions and velocities ((M, 3) m, m/s) of new nodes at ``rest`` (M, 3) m
        taken from ``owners`` (M,), in the slots from ``first_new`` on: through the owner's
        centre and rotation, or, for an owner the blade went through (its points drift apart
        across the cut, so its frame is no guide), from the nearest active node of its piece
        that the new node sees, turned by that node's rotation (at the stroke's end, a crossed
        sphere's nodes placed by its centre came out 20-30x their rest distance from their
        neighbours across the cut)."""
        model = self.model
        centres = model.sphere_points[owners, 0]
        rest_centres = model.point_rest_positions[centres]
        offset = np.einsum("nij,nj->ni", rotations[owners], rest - rest_centres)
        x = positions[centres] + offset
        v = velocities[centres].copy()
        crossed = np.flatnonzero(self.crossed[owners])
        active = np.flatnonzero(self.node_active[:first_new])
        active = active[self.node_sites[active] >= 0]
        if crossed.size == 0 or active.size == 0:
            return x, v
        active_shells = self.sphere_shells[self.node_owner[active]]
        node_rest = model.point_rest_positions[self.node_points[active]]
        k = min(FOLLOWER_SLOTS, active.size)
        _, nearest = cKDTree(node_rest).query(rest[crossed], k=k)
        nearest = np.asarray(nearest).reshape(len(crossed), k)
        starts = np.repeat(rest[crossed], k, axis=0)
        blocked = self.crosses(starts, node_rest[nearest.ravel()], 0).reshape(nearest.shape)
        blocked |= active_shells[nearest] != self.sphere_shells[owners[crossed]][:, None]
        first = np.argmax(~blocked, axis=1)
        seen = ~blocked[np.arange(len(crossed)), first]
        crossed, reference = crossed[seen], active[nearest[seen, first[seen]]]
        if crossed.size:
            turns = polar_rotations(self.deformation_gradients(positions, reference))
            anchors = self.node_points[reference]
            local = rest[crossed] - model.point_rest_positions[anchors]
            x[crossed] = positions[anchors] + np.einsum("nij,nj->ni", turns, local)
            v[crossed] = velocities[anchors]
        return x, v

    def _update_sphere_masses(self, spheres: np.ndarray) -> None:
        """Point masses, link and volume compliances of spheres that gave material."""
        model = self.model
        kept = np.where(
            self.dead[spheres], 0.0, 1.0 - self.taken[spheres] / self.sphere_masses[spheres]
        )
        kept = np.maximum(kept, 0.0)
        model.point_masses[model.sphere_points[spheres]] = (
            (self.sphere_masses[spheres] * kept) / POINTS_PER_SPHERE
        )[:, None]
        model.cluster_volumes[spheres] = self.sphere_masses[spheres] * kept / model.density
        with np.errstate(divide="ignore"):
            model.volume_compliances[spheres] = np.where(
                kept > 0.0, self.base_volume_compliances[spheres] / kept, np.inf
            )
        all_kept = np.where(self.dead, 0.0, 1.0 - self.taken / self.sphere_masses)
        touched = self._links_touching(spheres)
        ends = model.link_points[touched]
        kept_ends = np.ones(ends.shape)
        sphere_of = model.point_spheres[ends]
        on_sphere = sphere_of >= 0
        kept_ends[on_sphere] = all_kept[sphere_of[on_sphere]]
        scale = kept_ends.min(axis=1)
        for array, base in zip(self.link_arrays, self.base_link_compliances, strict=True):
            value = np.full(len(touched), np.inf)
            np.divide(base[touched], scale, out=value, where=scale > 0.0)
            array[touched] = np.where(self.link_cut[touched], np.inf, value)

    def _links_touching(self, spheres: np.ndarray) -> np.ndarray:
        """(M,) int64 links (sphere links and live couplings) with an end on ``spheres``."""
        model = self.model
        starts = self._sphere_link_offsets[spheres]
        counts = self._sphere_link_offsets[spheres + 1] - starts
        own = np.unique(self._sphere_links[_ranges(starts, counts)])
        live = np.arange(self.coupling_base, self.coupling_base + self.used * COUPLING_SLOTS)
        on = np.zeros(model.sphere_count + 1, dtype=bool)  # the last entry stands for -1
        on[spheres] = True
        ends = model.point_spheres[model.link_points[live]]
        return np.concatenate([own, live[on[ends].any(axis=1)]])

    def _kill(self, spheres: np.ndarray) -> None:
        """Spheres that gave all their material: their points follow the nodes."""
        model = self.model
        model.laplacian_compliances[spheres] = np.inf
        model.volume_compliances[spheres] = np.inf
        offsets = model.sphere_neighbor_offsets
        starts = offsets[spheres]
        around = model.sphere_neighbor_indices[_ranges(starts, offsets[spheres + 1] - starts)]
        self._exclude_from_clusters(np.concatenate([spheres, around]))
        points = model.sphere_points[spheres].ravel()
        self.follower_points = np.concatenate([self.follower_points, points])
        nodes = np.full((len(points), FOLLOWER_SLOTS), -1, dtype=np.int64)
        active = np.flatnonzero(self.node_active)
        rest = model.point_rest_positions
        if active.size:
            k = min(FOLLOWER_SLOTS, active.size)
            _, nearest = cKDTree(rest[self.node_points[active]]).query(rest[points], k=k)
            nodes[:, :k] = active[np.asarray(nearest).reshape(len(points), k)]
        self.follower_nodes = np.concatenate([self.follower_nodes, nodes])

    def _exclude_from_clusters(self, owners: np.ndarray) -> None:
        """Recompute the cluster shapes of ``owners`` (spheres next to newly dead or cut-off
        members) with those members at zero weight (their rest determinant stays 1)."""
        model = self.model
        owners = np.unique(owners)
        offsets = model.cluster_offsets
        members = model.cluster_points
        entries = _ranges(offsets[owners], offsets[owners + 1] - offsets[owners])
        owner = self._cluster_owner[entries]
        sphere_of = model.point_spheres[members[entries]]
        excluded = self.dead[sphere_of] & (sphere_of != owner)
        if self._cut_pair_keys.size:
            keys = owner * model.sphere_count + sphere_of
            excluded |= np.isin(keys, self._cut_pair_keys) & (owner != sphere_of)
        affected = np.unique(owner[excluded != self.cluster_excluded[entries]])
        self.cluster_excluded[entries] = excluded
        excluded = self.cluster_excluded
        rest = model.point_rest_positions
        masses = model.point_masses
        for sphere in affected:
            lo, hi = offsets[sphere], offsets[sphere + 1]
            weight = np.where(excluded[lo:hi], 0.0, masses[members[lo:hi]])
            if self.dead[sphere] or weight.sum() <= 0.0:
                continue
            x = rest[members[lo:hi]]
            mean = (weight[:, None] * x).sum(axis=0) / weight.sum()
            offset = x - mean
            moment = np.einsum("p,pi,pj->ij", weight, offset, offset)
            if np.linalg.cond(moment) > MAX_CONDITION:
                model.volume_compliances[sphere] = np.inf
                continue
            model.cluster_shape[lo:hi] = weight[:, None] * np.linalg.solve(moment, offset.T).T
            model.laplacian_compliances[sphere] = np.inf

    def _add_cut_pairs(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Record the sphere pairs (a[i], b[i]) of newly cut links; returns their spheres."""
        pair = (a >= 0) & (b >= 0) & (a != b)
        a, b = a[pair], b[pair]
        count = self.model.sphere_count
        self._cut_pair_keys = np.union1d(
            self._cut_pair_keys, np.concatenate([a * count + b, b * count + a])
        )
        return np.concatenate([a, b])

    def _adjacent(self, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What ``slots`` (M,) see of their 26 adjacent lattice sites: the sites (M, 26) int64
        (-1 off the lattice), the visible active nodes (M, 26) bool, and the visible sites
        still held by a sphere that may give them later (M, 26) bool. Both within the stroke's
        piece of the node, and no swept triangle crossing the rest segment."""
        lattice = self.lattice
        keys = lattice.keys[self.node_sites[slots]][:, None, :] + NEIGHBOR_OFFSETS[None]
        shape = np.array(lattice.grid.shape)
        inside = np.all((keys >= 0) & (keys < shape), axis=2)
        keys = np.where(inside[..., None], keys, 0)
        sites = np.where(inside, lattice.grid[keys[..., 0], keys[..., 1], keys[..., 2]], -1)
        others = np.where(sites >= 0, self.site_nodes[np.maximum(sites, 0)], -1)
        shells = self.sphere_shells
        own_shell = shells[self.node_owner[slots]][:, None]
        same = (sites >= 0) & (shells[lattice.owners[np.maximum(sites, 0)]] == own_shell)
        valid = (others >= 0) & same
        valid[valid] = self.node_active[others[valid]]
        pending = same & (others < 0)
        pending[pending] = ~self.frozen[lattice.owners[sites[pending]]]
        rest = self.model.point_rest_positions
        starts = np.broadcast_to(rest[self.node_points[slots]][:, None, :], (*others.shape, 3))
        ends = np.where(
            valid[..., None],
            rest[self.node_points[np.maximum(others, 0)]],
            lattice.positions[np.maximum(sites, 0)],
        )
        pairs = np.flatnonzero(valid | pending)
        if pairs.size:
            blocked = self.crosses(starts.reshape(-1, 3)[pairs], ends.reshape(-1, 3)[pairs], 0)
            for seen in (valid, pending):
                flat = seen.ravel()
                flat[pairs[blocked]] = False
        return sites, valid, pending

    def _rebuild_rows(self, slots: np.ndarray) -> np.ndarray:
        """Neighbour rows of ``slots`` from scratch: the active nodes on adjacent lattice sites
        that the node sees (no swept triangle crosses the rest segment). The relation is
        symmetric, so rebuilding a node and the nodes around it keeps both sides equal."""
        slots = np.asarray(slots, dtype=np.int64)
        if slots.size == 0:
            return np.zeros((0, NEIGHBOR_SLOTS), dtype=np.int64)
        sites, valid, pending = self._adjacent(slots)
        self.pending_neighbors[slots] = pending.sum(axis=1)
        others = self.site_nodes[np.maximum(sites, 0)]
        points = np.where(valid, self.node_points[np.maximum(others, 0)], -1)
        order = np.argsort(~valid, axis=1, kind="stable")
        rows = np.take_along_axis(points, order, axis=1)
        self.neighbors[slots] = rows
        return rows

    def refresh_shapes(self, slots: np.ndarray) -> None:
        """MLS shape functions of ``slots`` (M,) int64 from their rest positions and neighbour
        rows (compacted first: the neighbours at the front, -1 after them)."""
        for slot in slots:
            row = self.neighbors[slot]
            valid = row[row >= 0]
            row[:] = -1
            row[: len(valid)] = valid
        mls.rest_shape(
            self.model.point_rest_positions,
            self.node_points,
            self.node_active,
            self.neighbors,
            self.supports,
            self.shape,
            self.self_shape,
            self.rest_gradient,
            self.residual_weight,
            self.condition,
            np.asarray(slots, dtype=np.int64),
        )

    def _close_band(
        self,
        changed: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray,
        rotations: np.ndarray,
    ) -> np.ndarray:
        """Nodes at the band's edge with fewer than MIN_NEIGHBORS visible neighbours, or an
        ill-conditioned moment matrix, take the sites they see that spheres still hold, for up
        to EDGE_ROUNDS rounds, so that no node starts singular (two did at a stroke's first
        frame: 3 neighbours, or 4 in one plane)."""
        for _ in range(EDGE_ROUNDS):
            # only nodes that see sites still held by spheres can be helped
            slots = np.flatnonzero(changed & self.node_active & (self.pending_neighbors > 0))
            self.refresh_shapes(slots)
            counts = (self.neighbors[slots] >= 0).sum(axis=1)
            unsound = (counts < MIN_NEIGHBORS) | (self.condition[slots] > MAX_CONDITION)
            weak = slots[unsound]
            if weak.size == 0:
                break
            sites, _, pending = self._adjacent(weak)
            more = np.unique(sites[pending])
            more = more[self.site_nodes[more] < 0]
            if more.size == 0:
                break
            changed |= self._add_nodes(more, positions, velocities, rotations)
        return changed

    def _coupling_slots(self, slot: int) -> slice:
        start = self.coupling_base + slot * COUPLING_SLOTS
        return slice(start, start + COUPLING_SLOTS)

    def _couple(self, slots: np.ndarray) -> None:
        """Links from new nodes to the five points of up to ``COUPLED_SPHERES`` living spheres
        whose balls their lattice cells (cubes of side s about the site) reach, nearest by
        power distance first (stiffness by the network's own rule, ``c 15 mu V / l^2`` with
        the node's volume shared among its couplings), written into the node's reserved link
        slots."""
        model = self.model
        rest = model.point_rest_positions
        x = rest[self.node_points[slots]]
        centres = rest[model.sphere_points[:, 0]]
        radii = model.sphere_rest_radii
        offset = x[:, None, :] - centres[None]
        power = np.einsum("nsi,nsi->ns", offset, offset) - radii[None] ** 2
        # from the ball's centre to the nearest point of the node's cell
        gap = np.maximum(np.abs(offset) - 0.5 * self.lattice.spacing, 0.0)
        power[np.einsum("nsi,nsi->ns", gap, gap) >= radii[None] ** 2] = np.inf
        power[:, self.dead] = np.inf
        shells = self.sphere_shells
        power[shells[None, :] != shells[self.node_owner[slots]][:, None]] = np.inf
        if power.shape[1] < COUPLED_SPHERES:
            padding = np.full((len(slots), COUPLED_SPHERES - power.shape[1]), np.inf)
            power = np.concatenate([power, padding], axis=1)
        # the nearest by power distance, in order (a partial sort: a stroke's end couples a
        # thousand nodes at once); ties by sphere index
        nearest = np.argpartition(power, COUPLED_SPHERES - 1, axis=1)[:, :COUPLED_SPHERES]
        least = np.take_along_axis(power, nearest, axis=1)
        order = np.lexsort((nearest, least), axis=1)
        nearest = np.take_along_axis(nearest, order, axis=1)
        covering = np.isfinite(np.take_along_axis(least, order, axis=1))
        nearest = np.minimum(nearest, model.sphere_count - 1)
        points = model.sphere_points[nearest]
        valid = np.repeat(covering[:, :, None], POINTS_PER_SPHERE, axis=2).reshape(len(slots), -1)
        points = points.reshape(len(slots), -1)
        ends = rest[points]
        lengths = np.linalg.norm(ends - x[:, None, :], axis=2)
        valid &= lengths > 1e-9
        pairs = np.flatnonzero(valid)
        if pairs.size:
            starts = np.repeat(x, points.shape[1], axis=0)[pairs]
            blocked = self.crosses(starts, ends.reshape(-1, 3)[pairs], 0)
            flat = valid.ravel()
            flat[pairs[blocked]] = False
            valid = flat.reshape(valid.shape)
        count = valid.sum(axis=1)
        share = self.volumes[slots] / np.maximum(count, 1)
        with np.errstate(divide="ignore"):
            stiffness = LINK_STIFFNESS_CALIBRATION * 15.0 * self.mu * share[:, None] / lengths**2
        links = self.coupling_base + slots[:, None] * COUPLING_SLOTS + np.arange(COUPLING_SLOTS)
        model.link_points[links, 0] = self.node_points[slots][:, None]
        model.link_points[links, 1] = np.where(valid, points, self.node_points[slots][:, None])
        model.link_rest_lengths[links] = np.where(valid, lengths, 0.0)
        compliance = np.where(valid, 1.0 / np.where(valid, stiffness, 1.0), np.inf)
        for array, base in zip(self.link_arrays, self.base_link_compliances, strict=True):
            base[links] = compliance
            array[links] = compliance

    def _separate(self, first_triangle: int, swept: np.ndarray) -> np.ndarray:
        """Remove every link, neighbour pair and coupling crossing the new triangles."""
        model = self.model
        rest = model.point_rest_positions
        changed = np.zeros(self.capacity, dtype=bool)
        lower = swept.min(axis=0)
        upper = swept.max(axis=0)

        def near(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return np.all((np.minimum(a, b) <= upper) & (np.maximum(a, b) >= lower), axis=1)

        ends = model.link_points
        centre = 0.5 * (lower + upper)
        reach = 0.5 * float(np.linalg.norm(upper - lower)) + self.link_reach
        sphere_links = np.asarray(
            self.link_midpoints.query_ball_point(centre, reach), dtype=np.int64
        )
        slots = np.flatnonzero(self.node_active | self.lumps)
        couplings = (
            self.coupling_base
            + slots[:, None] * COUPLING_SLOTS
            + np.arange(COUPLING_SLOTS)[None, :]
        ).ravel()
        candidates = np.concatenate([sphere_links, couplings])
        candidates = candidates[
            ~self.link_cut[candidates] & np.isfinite(self.link_arrays[0][candidates])
        ]
        candidates = candidates[near(rest[ends[candidates, 0]], rest[ends[candidates, 1]])]
        if candidates.size:
            cut = candidates[
                self.crosses(rest[ends[candidates, 0]], rest[ends[candidates, 1]], first_triangle)
            ]
            if cut.size:
                self.link_cut[cut] = True
                for array in self.link_arrays:
                    array[cut] = np.inf
                a = model.point_spheres[ends[cut, 0]]
                b = model.point_spheres[ends[cut, 1]]
                # A cut inside a sphere's own points: the blade went through its ball.
                inner = a[(a == b) & (a >= 0)]
                self.crossed[inner] = True
                model.volume_compliances[inner] = np.inf
                model.laplacian_compliances[inner] = np.inf
                self._exclude_from_clusters(self._add_cut_pairs(a, b))
        active = np.flatnonzero(self.node_active)
        if active.size:
            rows = self.neighbors[active]
            owner = np.repeat(self.node_points[active], NEIGHBOR_SLOTS)
            other = rows.ravel()
            valid = other >= 0
            owner, other = owner[valid], other[valid]
            slot_of = np.repeat(active, NEIGHBOR_SLOTS)[valid]
            maybe = near(rest[owner], rest[other])
            if maybe.any():
                hit = np.zeros(len(owner), dtype=bool)
                hit[maybe] = self.crosses(rest[owner[maybe]], rest[other[maybe]], first_triangle)
                if hit.any():
                    lost = np.unique(slot_of[hit])
                    self.lost_neighbors[lost] = True
                    self._rebuild_rows(lost)
                    changed[lost] = True
        return changed

    def _rebuild_shapes(self, changed: np.ndarray, cut: np.ndarray) -> None:
        """MLS shape functions of the changed nodes. A node that lost neighbours to the cut
        and is left with fewer than MIN_NEIGHBORS, or an ill-conditioned moment matrix, is
        merged away, its mass shared among its visible neighbours (which may cascade, for
        MERGE_ROUNDS rounds; the nodes the last round changed are rebuilt all the same).
        So is a weak node that sees no adjacent site still held by a sphere (in a sliver of
        tissue between cuts or at the organ's surface, it can never gain neighbours). Nodes at
        the band's edge that are weak only because their neighbours are still spheres were
        given those sites by :meth:`_close_band`."""
        weak_allowed = cut.copy()
        for merge_round in range(MERGE_ROUNDS + 1):
            update = np.flatnonzero(changed & self.node_active)
            if update.size == 0:
                return
            self.refresh_shapes(update)
            if merge_round == MERGE_ROUNDS:
                # the last round's merges changed these rows: their shapes must be rebuilt
                # (stale ones no longer sum to zero and push the whole body: a soak stroke
                # gained 7e-4 kg m/s of momentum a frame from three such nodes)
                return
            counts = (self.neighbors[update] >= 0).sum(axis=1)
            weak = update[
                (weak_allowed[update] | (self.pending_neighbors[update] == 0))
                & ((counts < MIN_NEIGHBORS) | (self.condition[update] > MAX_CONDITION))
            ]
            if weak.size == 0:
                return
            changed = np.zeros(self.capacity, dtype=bool)
            for slot in weak:
                changed |= self._merge(int(slot))
            weak_allowed |= changed

    def _merge(self, slot: int) -> np.ndarray:
        """Share node ``slot``'s mass among its visible neighbour nodes and drop it (all of it
        to the nearest one piled up to 21 lattice cells' mass on one node of a crack front,
        which kicked its neighbours: bench/cut_soak.py, stroke 23)."""
        model = self.model
        changed = np.zeros(self.capacity, dtype=bool)
        point = self.node_points[slot]
        row = self.neighbors[slot]
        others = row[row >= 0] - self.sphere_point_count
        if others.size:
            model.point_masses[self.node_points[others]] += model.point_masses[point] / others.size
            self.volumes[others] += self.volumes[slot] / others.size
            model.point_masses[point] = 0.0
            self.volumes[slot] = 0.0
        else:
            # An isolated lump keeps its mass as a particle without elasticity (its couplings
            # stay); the stroke's end gives it to the nearest node.
            self.lumps[slot] = True
        self.node_active[slot] = False
        if not self.lumps[slot]:
            for array, base in zip(self.link_arrays, self.base_link_compliances, strict=True):
                # the base too: a sphere giving more material rescales its couplings from it
                base[self._coupling_slots(slot)] = np.inf
                array[self._coupling_slots(slot)] = np.inf
        for other in others:
            orow = self.neighbors[other]
            orow[orow == point] = -1
            changed[other] = True
        row[:] = -1
        self.merged += 1
        return changed


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(sum counts,) int64: ``starts[i] .. starts[i] + counts[i] - 1`` one after another."""
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    first = np.cumsum(counts) - counts
    return np.repeat(np.asarray(starts, dtype=np.int64) - first, counts) + np.arange(total)


def polar_rotations(gradients: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations of the polar decompositions of (N, 3, 3) deformation gradients
    (the identity where one is degenerate or inverted)."""
    u, sigma, vt = np.linalg.svd(gradients)
    rotations = u @ vt
    bad = (np.linalg.det(rotations) <= 0.0) | (sigma[:, -1] <= 1e-6 * sigma[:, 0])
    rotations[bad] = np.eye(3)
    return rotations
