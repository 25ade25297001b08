"""The scalpel's cut, frame by frame: the blade in rest coordinates, the swept surface, the node
region of the current stroke and the reaction on the blade (docs/cutting.md)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from metacut.geometry.surface_query import SurfaceQuery
from metacut.geometry.swept_surface import SweptSurface
from metacut.model.body import BodyModel
from metacut.model.organ import Organ
from metacut.sim.cutting.node_region import NodeRegion, polar_rotations
from metacut.sim.cutting.site_lattice import SiteLattice, build_site_lattice

#: Blade samples (segments of the blade polyline) per frame.
BLADE_SEGMENTS = 8

#: Lightest lattice site, in cells of tissue (rho s^3): a sphere lighter per site owns none.
LIGHT_SITE = 0.1

#: Material points whose local frames place a blade sample in rest coordinates.
MAPPING_POINTS = 4


class Cutter:
    """Everything a scalpel's cut keeps between frames.

    Args:
        organ: the organ at rest (its surface bounds the lattice; its cut triangles are the
            swept surface so far).
        spacing: node lattice spacing s, m.
        band: half width of the node band around the blade, m.
    """

    def __init__(self, organ: Organ, spacing: float, band: float) -> None:
        self.spacing = float(spacing)
        self.band = float(band)
        self.sweep = SweptSurface(cell_size=2.0 * self.spacing)
        if len(organ.cut_triangles):
            self.sweep.append_triangles(organ.cut_triangles, 0)
        surface = organ.surface
        lower = surface.vertices.min(axis=0) - 0.5 * self.spacing
        upper = surface.vertices.max(axis=0) + 0.5 * self.spacing
        self.lattice_shape = tuple(int(n) + 1 for n in np.ceil((upper - lower) / self.spacing))
        self.lattice_lower = lower
        axes = [lower[a] + self.spacing * np.arange(self.lattice_shape[a]) for a in range(3)]
        sites = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        self.lattice_inside = SurfaceQuery(surface.vertices, surface.faces).inside(sites)
        self.stroke = 0
        self.region: NodeRegion | None = None
        self.blade_rest: np.ndarray | None = None

    def crosses(self, starts: np.ndarray, ends: np.ndarray, first: int = 0) -> np.ndarray:
        """(M,) bool rest segments crossing the swept triangles from ``first`` on."""
        if len(starts) == 0 or self.sweep.triangle_count <= first:
            return np.zeros(len(starts), dtype=bool)
        return self.sweep.segments_cross(
            starts, ends, triangle_range=range(first, self.sweep.triangle_count)
        )

    def lattice(self, organ: Organ, model: BodyModel) -> SiteLattice:
        """The site lattice with owners among ``organ``'s spheres (masses from ``model``;
        spheres lighter than ``LIGHT_SITE`` cells per site own none)."""
        masses = model.point_masses[model.sphere_points].sum(axis=1)
        return build_site_lattice(
            self.lattice_inside,
            self.lattice_lower,
            self.spacing,
            self.lattice_shape,
            organ.sphere_centers,
            organ.sphere_radii,
            masses,
            min_site_mass=LIGHT_SITE * model.density * self.spacing**3,
        )

    def blade_to_rest(
        self,
        blade: np.ndarray,
        model: BodyModel,
        positions: np.ndarray,
        rotations: np.ndarray,
        region: NodeRegion | None,
    ) -> np.ndarray:
        """(B, 3) world blade samples mapped to rest coordinates through the local frames of
        the nearest living sphere centres and nodes (inverse-distance blend). A sphere's frame
        is its rotation; a node's is the rotation of its MLS deformation gradient: an organ
        that swings while it is cut turns its nodes too (with the identity, a box sagging 15 cm
        mapped a plane cut to rest x from 2.7 to 7.3 cm and stayed in one piece)."""
        alive = np.ones(model.sphere_count, dtype=bool) if region is None else ~region.dead
        spheres = np.flatnonzero(alive)
        centres = model.sphere_points[spheres, 0]
        points = [positions[centres]]
        rests = [model.point_rest_positions[centres]]
        frames = [rotations[spheres]]
        if region is not None and region.node_count:
            nodes = region.node_points[region.node_active]
            points.append(positions[nodes])
            rests.append(model.point_rest_positions[nodes])
            frames.append(np.repeat(np.eye(3)[None], len(nodes), axis=0))
        x = np.concatenate(points)
        rest = np.concatenate(rests)
        frame = np.concatenate(frames)
        k = min(MAPPING_POINTS, len(x))
        distance, nearest = cKDTree(x).query(blade, k=k)
        distance = np.asarray(distance).reshape(len(blade), k)
        nearest = np.asarray(nearest).reshape(len(blade), k)
        weight = 1.0 / np.maximum(distance, 1e-9) ** 2
        weight /= weight.sum(axis=1, keepdims=True)
        if region is not None and region.node_count:
            first_node = len(spheres)
            used = np.unique(nearest[nearest >= first_node])
            if used.size:
                slots = np.flatnonzero(region.node_active)[used - first_node]
                frame[used] = polar_rotations(region.deformation_gradients(positions, slots))
        local = np.einsum("bkji,bkj->bki", frame[nearest], blade[:, None, :] - x[nearest])
        return np.einsum("bk,bki->bi", weight, rest[nearest] + local)

    def inside_fraction(self, blade_rest: np.ndarray) -> float:
        """Fraction of the rest blade samples that lie in the organ (by the lattice)."""
        keys = np.rint((blade_rest - self.lattice_lower) / self.spacing).astype(np.int64)
        shape = np.array(self.lattice_shape)
        ok = np.all((keys >= 0) & (keys < shape), axis=1)
        flat = np.ravel_multi_index(keys[ok].T, self.lattice_shape) if ok.any() else []
        return float(np.count_nonzero(self.lattice_inside[flat])) / len(blade_rest)
