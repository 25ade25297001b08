"""The global lattice the meshfree nodes of a cut are taken from (docs/cutting.md).

One lattice of spacing ``s`` per organ, fixed to the organ's rest bounding box, so a site never
appears twice however many spheres overlap it. Each site inside the organ belongs to the sphere
of least power distance (the partition that gave the spheres their masses), and carries that
sphere's mass divided by its site count: turning every site of a sphere into nodes moves exactly
its mass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metacut.geometry.sphere_mass import power_cell_owner

#: Offsets (in sites) of the lattice neighbours within the MLS support ``h = 2 s``: the 26 of
#: the 3x3x3 block (a corner at sqrt(3) s < h still has weight).
NEIGHBOR_OFFSETS = np.array(
    [
        (i, j, k)
        for i in (-1, 0, 1)
        for j in (-1, 0, 1)
        for k in (-1, 0, 1)
        if (i, j, k) != (0, 0, 0)
    ],
    dtype=np.int64,
)


@dataclass(eq=False)
class SiteLattice:
    """Lattice sites inside one organ at rest.

    Attributes:
        spacing: s, m.
        origin: (3,) float64 rest position of key (0, 0, 0), m.
        keys: (M, 3) int64 integer coordinates of each site.
        positions: (M, 3) float64 rest positions, m.
        grid: (nx, ny, nz) int64 site index at each key, -1 outside the organ.
        owners: (M,) int64 sphere whose power cell holds each site.
        site_masses: (M,) float64, kg: the owner's mass over its site count.
        owner_counts: (S,) int64 sites per sphere.
    """

    spacing: float
    origin: np.ndarray
    keys: np.ndarray
    positions: np.ndarray
    grid: np.ndarray
    owners: np.ndarray
    site_masses: np.ndarray
    owner_counts: np.ndarray

    @property
    def site_count(self) -> int:
        return int(self.positions.shape[0])

    def sites_near(self, points: np.ndarray, radius: float) -> np.ndarray:
        """(Q,) int64 sorted sites within ``radius`` (m) of any of the (B, 3) ``points`` or of
        the segments between consecutive points (a blade polyline in rest coordinates)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        lower = np.floor((points.min(axis=0) - radius - self.origin) / self.spacing).astype(int)
        upper = np.ceil((points.max(axis=0) + radius - self.origin) / self.spacing).astype(int)
        lower = np.clip(lower, 0, np.array(self.grid.shape) - 1)
        upper = np.clip(upper, 0, np.array(self.grid.shape) - 1)
        block = self.grid[lower[0] : upper[0] + 1, lower[1] : upper[1] + 1, lower[2] : upper[2] + 1]
        sites = block[block >= 0].ravel()
        if sites.size == 0:
            return sites.astype(np.int64)
        distance = polyline_distance(self.positions[sites], points)
        return np.sort(sites[distance <= radius]).astype(np.int64)

    def neighbor_sites(self, site: int) -> np.ndarray:
        """(<=26,) int64 sites adjacent to ``site`` (inside the organ)."""
        keys = self.keys[site] + NEIGHBOR_OFFSETS
        shape = np.array(self.grid.shape)
        keep = np.all((keys >= 0) & (keys < shape), axis=1)
        keys = keys[keep]
        found = self.grid[keys[:, 0], keys[:, 1], keys[:, 2]]
        return found[found >= 0]


def polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """(Q,) distance (m) of (Q, 3) points to a (B, 3) polyline (a point when B = 1)."""
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1)
    a = polyline[:-1]
    b = polyline[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    t = np.clip(np.einsum("qij,ij->qi", points[:, None, :] - a[None], ab) / length2, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=2).min(axis=1)


def build_site_lattice(
    inside: np.ndarray,
    lower: np.ndarray,
    spacing: float,
    shape: tuple[int, int, int],
    sphere_centers: np.ndarray,
    sphere_radii: np.ndarray,
    sphere_masses: np.ndarray,
    min_site_mass: float = 0.0,
) -> SiteLattice:
    """The lattice of the sites flagged ``inside`` (a (nx*ny*nz,) bool over the keys in C
    order), with their owners and masses for the given rest spheres.

    A sphere whose sites would each carry less than ``min_site_mass`` (kg) owns none: its
    sites go to the next sphere of least power distance, and it stays a sphere when the blade
    comes (a site of a 1 mm sphere is a node some 500 times lighter than its neighbours, which
    the solve cannot hold; ``bench/cut_soak.py``'s first fault)."""
    keys = np.argwhere(inside.reshape(shape)).astype(np.int64)
    positions = np.ascontiguousarray(lower + keys * spacing)
    grid = np.full(shape, -1, dtype=np.int64)
    grid[keys[:, 0], keys[:, 1], keys[:, 2]] = np.arange(len(keys))
    centres = np.ascontiguousarray(sphere_centers)
    owners = power_cell_owner(positions, centres, sphere_radii)
    counts = np.bincount(owners, minlength=len(sphere_radii)).astype(np.int64)
    light = (counts > 0) & (sphere_masses < min_site_mass * counts)
    heavy = np.flatnonzero(~light)
    if light.any() and heavy.size:
        moved = np.flatnonzero(light[owners])
        owners[moved] = heavy[
            power_cell_owner(positions[moved], centres[heavy], sphere_radii[heavy])
        ]
        counts = np.bincount(owners, minlength=len(sphere_radii)).astype(np.int64)
    site_masses = sphere_masses[owners] / np.maximum(counts[owners], 1)
    return SiteLattice(
        spacing=float(spacing),
        origin=np.asarray(lower, dtype=np.float64),
        keys=keys,
        positions=positions,
        grid=grid,
        owners=owners.astype(np.int64),
        site_masses=site_masses,
        owner_counts=counts,
    )
