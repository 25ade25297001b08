"""Building an organ model from a closed surface: the metaball construction pipeline.

Stages (Pan et al. 2015 Sect. 4, reimplemented; algorithms.md Sect. 1): surface sampling, medial
spheres from the Voronoi diagram, greedy cover selection, radius fit, vacancy filling, merging,
electrostatic attraction, links, masses and skinning weights. Every random choice comes from
``numpy.random.default_rng(seed)``, so a seed gives one organ file byte for byte.

Rules stated (docs/method.md):
- equivalent radius ``r_eq = (3 V / (4 pi S))^(1/3)`` for S target spheres in volume V;
- minimum radius ``r_min = min(0.25 r_eq, 0.5 d_med)``, ``d_med`` the median depth of interior
  points below the surface (binds only for thin walls): no candidate, filler or moved sphere is
  smaller;
- protrusion allowance: a sphere's radius is its inscribed radius r plus ``min(delta, 0.05 r)``,
  ``delta = min(0.25 mm, 1e-3 × bbox diagonal)``, both scaled down at the end if more than 0.6 %
  of the union would lie outside the organ (thin tubes); so no sphere sticks out by more than
  0.25 mm, and small spheres by at most a twentieth of their radius.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from metacut.errors import BuildError
from metacut.geometry import sphere_packing
from metacut.geometry.ball_kernels import PointGrid
from metacut.geometry.medial_axis import medial_candidates
from metacut.geometry.sampling import jittered_grid, sample_surface
from metacut.geometry.skin_binding import bind_skin
from metacut.geometry.sphere_graph import adjacency_csr, build_links, laplacian_rest
from metacut.geometry.sphere_mass import sphere_masses
from metacut.geometry.surface_query import SurfaceQuery
from metacut.io.surface_mesh import SurfaceMesh
from metacut.io.validate import shell_ids
from metacut.model.organ import Organ
from metacut.model.quality import packing_quality

BOUNDARY_SHARE = 4
"""One random boundary point (a surface sample 0.5 r_min inside) per this many interior points."""

STAGES = (
    "sampling",
    "medial spheres",
    "selection",
    "radius fit",
    "filling",
    "merging",
    "attraction",
    "links",
    "masses",
    "skinning weights",
    "quality",
)


@dataclass(frozen=True)
class BuildParameters:
    """What a build is asked for; stored in the organ file's header.

    Attributes:
        spheres: target sphere count (the result has exactly this many unless the organ is
            covered with fewer, e.g. a ball needs one).
        seed: random seed.
        density: tissue density, kg/m^3 (liver ≈ 1060).
        min_radius_factor: ``r_min / r_eq``.
        protrusion_m: radius allowance beyond the inscribed radius, m; None = the default rule.
        max_links: links per sphere cap.
        skin_spheres: spheres per surface vertex.
    """

    spheres: int = 500
    seed: int = 0
    density: float = 1060.0
    min_radius_factor: float = 0.25
    protrusion_m: float | None = None
    max_links: int = 8
    skin_spheres: int = 4

    def validated(self) -> BuildParameters:
        if not isinstance(self.spheres, int | np.integer) or not 1 <= self.spheres <= 100_000:
            raise BuildError(f"spheres must be an integer in [1, 100000], got {self.spheres!r}.")
        if not isinstance(self.seed, int | np.integer) or self.seed < 0:
            raise BuildError(f"seed must be a non-negative integer, got {self.seed!r}.")
        if not (np.isfinite(self.density) and self.density > 0):
            raise BuildError(f"density must be a positive number of kg/m^3, got {self.density!r}.")
        if not 0.0 < self.min_radius_factor < 1.0:
            raise BuildError(
                f"min_radius_factor must be in (0, 1), got {self.min_radius_factor!r}."
            )
        if self.protrusion_m is not None and not (0.0 <= self.protrusion_m < 0.01):
            raise BuildError(f"protrusion_m must be in [0, 0.01) m, got {self.protrusion_m!r}.")
        if not 1 <= self.max_links <= 64:
            raise BuildError(f"max_links must be in [1, 64], got {self.max_links!r}.")
        if not 1 <= self.skin_spheres <= 16:
            raise BuildError(f"skin_spheres must be in [1, 16], got {self.skin_spheres!r}.")
        return self


@dataclass(frozen=True)
class _Allowance:
    """Radius allowance beyond the inscribed radius r: ``min(delta, fraction × r)``, m."""

    delta: float
    fraction: float = 0.05

    def add(self, inscribed: np.ndarray) -> np.ndarray:
        return inscribed + np.minimum(self.delta, self.fraction * inscribed)

    def remove(self, radii: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`add`."""
        if self.delta == 0.0:
            return radii
        large = radii - self.delta >= self.delta / self.fraction
        return np.where(large, radii - self.delta, radii / (1.0 + self.fraction))


OUTSIDE_BUDGET = 0.006
"""Largest fraction of the spheres' union that the allowance may put outside the organ."""


def _fit_allowance(
    allowance: _Allowance,
    centers: np.ndarray,
    inscribed: np.ndarray,
    box_points: np.ndarray,
    box_inside: np.ndarray,
) -> _Allowance:
    """Shrink the allowance until the union sticks out of the organ by at most OUTSIDE_BUDGET.

    Thin tubes touch their spheres along whole rings, so the allowance that puts 0.2 % of a
    liver's union outside puts over 1 % of a vessel tree's there. Measured on the build's own
    samples (``box_points`` uniform over the bounding box, ``box_inside`` their inside flags);
    each step scales the allowance by the square root of budget / measured.
    """
    grid = PointGrid(box_points[~box_inside], float(np.median(inscribed)))
    inside_grid = PointGrid(box_points[box_inside], float(np.median(inscribed)))
    for _ in range(4):
        radii = allowance.add(inscribed)
        beyond = len(np.unique(grid.cover(centers, radii)[1]))
        within = len(np.unique(inside_grid.cover(centers, radii)[1]))
        fraction = beyond / max(beyond + within, 1)
        if fraction <= OUTSIDE_BUDGET:
            break
        scale = float(np.sqrt(OUTSIDE_BUDGET / fraction))
        allowance = _Allowance(allowance.delta * scale, allowance.fraction * scale)
    return allowance


class _Progress:
    """One tqdm bar over the build stages (silent when quiet)."""

    def __init__(self, quiet: bool, name: str) -> None:
        self.bar = tqdm(
            total=len(STAGES), desc=f"build {name}", unit="stage", disable=quiet, leave=True
        )

    @contextmanager
    def stage(self, label: str) -> Iterator[None]:
        self.bar.set_postfix_str(label)
        yield
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def build_organ_from_surface(
    surface: SurfaceMesh, parameters: BuildParameters | None = None, *, quiet: bool = False
) -> Organ:
    """Build the metaball organ model of a closed, outward-oriented surface (metres).

    Args:
        surface: the loaded surface (see :func:`metacut.io.surface_mesh.load_surface_mesh`).
        parameters: build parameters (defaults: 500 spheres, seed 0, density 1060 kg/m^3).
        quiet: no progress bar.

    Returns:
        the Organ, its ``quality`` measured on independent samples.
    """
    p = (parameters or BuildParameters()).validated()
    start = time.perf_counter()
    progress = _Progress(quiet, surface.name)
    try:
        organ = _build(surface, p, progress)
    finally:
        progress.close()
    return _with_seconds(organ, time.perf_counter() - start)


def _build(surface: SurfaceMesh, p: BuildParameters, progress: _Progress) -> Organ:
    rng = np.random.default_rng(p.seed)
    query = SurfaceQuery(surface.vertices, surface.faces)
    volume = surface.volume()
    if not volume > 0.0:
        raise BuildError(
            f"{surface.name}: enclosed volume is {volume} m^3; need a closed, outward surface."
        )
    diagonal = surface.bbox_diagonal()
    r_eq = (3.0 * volume / (4.0 * np.pi * p.spheres)) ** (1.0 / 3.0)
    delta = min(2.5e-4, 1e-3 * diagonal) if p.protrusion_m is None else p.protrusion_m
    allowance = _Allowance(delta)
    face_shell = shell_ids(surface.faces)

    with progress.stage("sampling"):
        lower, upper = surface.vertices.min(axis=0), surface.vertices.max(axis=0)
        box_fraction = volume / float(np.prod(upper - lower))
        interior_target = int(np.clip(120 * p.spheres, 30_000, 150_000))
        grid_points = jittered_grid(lower, upper, int(interior_target / box_fraction), rng)
        grid_inside = query.contains(grid_points)
        interior = grid_points[grid_inside]
        if len(interior) < 100:
            raise BuildError(
                f"{surface.name}: only {len(interior)} of {len(grid_points)} sample points fall inside "
                "the surface; is it closed and oriented outward?"
            )
        probe = interior[rng.choice(len(interior), size=min(len(interior), 4000), replace=False)]
        depth = float(np.median(query.distance(probe)))
        r_min = min(p.min_radius_factor * r_eq, 0.5 * depth)
        boundary = _boundary_points(
            surface, query, len(interior) // BOUNDARY_SHARE, 0.5 * r_min, rng
        )
        grid = PointGrid(np.vstack([interior, boundary]), 0.5 * r_eq)
    with progress.stage("medial spheres"):
        cand_c, cand_r = medial_candidates(
            query,
            sample_count=int(np.clip(16 * p.spheres, 4000, 20000)),
            min_radius=r_min,
            rng=rng,
            refine_tolerance=2e-3 * diagonal,
        )
        if len(cand_r) == 0:
            raise _too_thin(surface, query, probe, r_min, p.spheres)
        cand_r = allowance.add(cand_r)
    with progress.stage("selection"):
        offsets, indices = grid.cover(cand_c, cand_r)
        chosen = sphere_packing.select_cover(
            offsets, indices, np.zeros(len(grid.points), bool), p.spheres
        )
        centers, radii = cand_c[chosen], cand_r[chosen]
    with progress.stage("radius fit"):
        radii = np.minimum(radii, allowance.add(sphere_packing.fit_radii(centers, query)))
    with progress.stage("filling"):
        fill_c, fill_r = sphere_packing.fill_vacancies(
            centers, allowance.remove(radii), query, min_radius=r_min
        )
        centers = np.vstack([centers, fill_c])
        radii = np.concatenate([radii, allowance.add(fill_r)])
    with progress.stage("merging"):
        centers, radii = sphere_packing.merge_close(centers, allowance.remove(radii), query)
        radii = allowance.add(radii)
        centers, radii = sphere_packing.trim_to_count(centers, radii, grid, p.spheres)
        centers, radii = sphere_packing.top_up(centers, radii, cand_c, cand_r, grid, p.spheres)
    with progress.stage("attraction"):
        centers, radii = sphere_packing.attract(
            centers,
            allowance.remove(radii),
            query,
            grid,
            step=0.5 * r_min,
            reach=r_eq,
            min_radius=r_min,
        )
        allowance = _fit_allowance(allowance, centers, radii, grid_points, grid_inside)
        radii = allowance.add(radii)
        centers, radii = _canonical_order(centers, radii)
    shells = face_shell[query.closest(centers)[1]].astype(np.int64)
    with progress.stage("links"):
        links = build_links(centers, radii, shells, max_links=p.max_links)
        offsets_csr, neighbors = adjacency_csr(links, len(radii))
        rest_lengths = np.linalg.norm(centers[links[:, 0]] - centers[links[:, 1]], axis=1)
        laplacian = laplacian_rest(centers, offsets_csr, neighbors)
    with progress.stage("masses"):
        masses = sphere_masses(centers, radii, interior, p.density * volume)
    with progress.stage("skinning weights"):
        skin_idx, skin_w = bind_skin(
            surface.vertices, centers, radii, query, max_spheres=min(p.skin_spheres, len(radii))
        )
    with progress.stage("quality"):
        quality = packing_quality(query, centers, radii)
    build: dict[str, Any] = asdict(p)
    build.update(
        {
            "min_radius_m": r_min,
            "protrusion_allowance_m": allowance.delta,
            "equivalent_radius_m": r_eq,
            "median_depth_m": depth,
            "warnings": _warnings(quality, shells, face_shell, volume, depth, p.spheres),
        }
    )
    return Organ(
        surface=surface,
        sphere_centers=centers,
        sphere_radii=radii,
        sphere_masses=masses,
        sphere_shells=shells,
        link_pairs=links,
        link_rest_lengths=rest_lengths,
        sphere_neighbor_offsets=offsets_csr,
        sphere_neighbor_indices=neighbors,
        sphere_laplacian_rest=laplacian,
        skin_sphere_indices=skin_idx,
        skin_weights=skin_w,
        density=float(p.density),
        seed=int(p.seed),
        build=build,
        quality=quality,
    )


COVERAGE_WARNING = 0.9
"""Below this coverage the build warns that the organ needs more spheres."""


def _warnings(
    quality: dict[str, float],
    sphere_shells: np.ndarray,
    face_shell: np.ndarray,
    volume: float,
    depth: float,
    spheres: int,
) -> list[str]:
    """What the user should know about a finished build, one sentence each."""
    warnings = []
    if quality["coverage"] < COVERAGE_WARNING:
        half_thickness = 2.0 * depth
        needed = int(np.ceil(volume / (2.0 * half_thickness**3)))
        warnings.append(
            f"coverage is only {quality['coverage']:.3f}: the organ is thin (typical thickness "
            f"{2e3 * half_thickness:.3g} mm) for {spheres} spheres; about {max(needed, spheres + 1)} "
            "spheres would fill it (--spheres)."
        )
    empty = sorted(set(np.unique(face_shell).tolist()) - set(np.unique(sphere_shells).tolist()))
    if empty:
        warnings.append(
            f"shell(s) {empty} hold no sphere (smaller than the minimum radius): they are shown but "
            "follow the nearest spheres instead of being simulated."
        )
    return warnings


def _too_thin(
    surface: SurfaceMesh, query: SurfaceQuery, interior: np.ndarray, r_min: float, spheres: int
) -> BuildError:
    """The error for an organ with no medial ball as large as the minimum radius."""
    half_thickness = float(query.distance(interior).max())
    needed = int(np.ceil(spheres * (r_min / max(half_thickness, 1e-12)) ** 3))
    return BuildError(
        f"{surface.name}: the organ is at most {2e3 * half_thickness:.3g} mm thick, too thin for "
        f"{spheres} spheres (minimum radius {1e3 * r_min:.3g} mm = 0.25 × the radius of a ball of "
        f"volume V/{spheres}); a thin shell or membrane needs about {needed} spheres "
        f"(--spheres {needed}), or check the units (--scale / --units)."
    )


def _boundary_points(
    surface: SurfaceMesh, query: SurfaceQuery, count: int, depth: float, rng: np.random.Generator
) -> np.ndarray:
    """Surface points moved ``depth`` inward (those still inside): ``count`` area-uniform samples
    along their face normal, and every mesh vertex along its area-weighted normal.

    Added to the interior points that the cover counts, they make the selection fit the boundary:
    a thin rim, an edge or a corner is only covered by a sphere that reaches within ``depth`` of
    the surface there. The vertices bring the corners and ridges, which random samples miss.
    """
    points, face = sample_surface(surface.vertices, surface.faces, count, rng)
    face_normals = np.cross(
        surface.vertices[surface.faces[:, 1]] - surface.vertices[surface.faces[:, 0]],
        surface.vertices[surface.faces[:, 2]] - surface.vertices[surface.faces[:, 0]],
    )
    vertex_normals = np.zeros_like(surface.vertices)
    for k in range(3):
        np.add.at(vertex_normals, surface.faces[:, k], face_normals)
    unit_faces = face_normals / np.linalg.norm(face_normals, axis=1, keepdims=True)
    unit_vertices = vertex_normals / np.maximum(
        np.linalg.norm(vertex_normals, axis=1, keepdims=True), 1e-300
    )
    points = np.vstack(
        [points - depth * unit_faces[face], surface.vertices - depth * unit_vertices]
    )
    return points[query.contains(points)]


def _canonical_order(centers: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spheres sorted by position (x, then y, then z) so indices do not depend on build history."""
    order = np.lexsort((radii, centers[:, 2], centers[:, 1], centers[:, 0]))
    return np.ascontiguousarray(centers[order]), np.ascontiguousarray(radii[order])


def _with_seconds(organ: Organ, seconds: float) -> Organ:
    return replace(organ, build_seconds=seconds)


def build_organ(
    mesh: str | os.PathLike | SurfaceMesh | None = None,
    *,
    texture: str | os.PathLike | None = None,
    scale: float | None = None,
    units: str | None = None,
    repair: bool = False,
    spheres: int = 500,
    seed: int = 0,
    density: float = 1060.0,
    quiet: bool = True,
    **options: Any,
) -> Organ:
    """Load a mesh (or take a SurfaceMesh; None = the built-in default organ) and build its model.

    Args:
        mesh: OBJ/PLY/STL/OFF path, a SurfaceMesh, or None for the default organ.
        texture: image overriding the mesh's own texture.
        scale, units: file units to metres (``units`` in m, cm, mm).
        repair: fill small holes and drop degenerate faces (reported in ``surface.notes``).
        spheres, seed, density: see :class:`BuildParameters`; ``options`` are its other fields.
        quiet: no progress bar.
    """
    from metacut.io.surface_mesh import load_surface_mesh

    if mesh is None:
        from metacut.model.default_organ import default_surface

        surface = default_surface(seed=seed)
    elif isinstance(mesh, SurfaceMesh):
        surface = mesh
    else:
        surface = load_surface_mesh(mesh, scale=scale, units=units, texture=texture, repair=repair)
    try:
        parameters = BuildParameters(spheres=spheres, seed=seed, density=density, **options)
    except TypeError as error:
        raise BuildError(f"unknown build option: {error}") from None
    return build_organ_from_surface(surface, parameters, quiet=quiet)
