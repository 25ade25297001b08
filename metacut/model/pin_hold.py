"""What a pin holds: the material points it attaches, how stiffly, and how much mass each stands
for (docs/deformation.md, "Pins hold material").

A region (``Box``, ``Balls``, ``SurfaceSpot``) holds every point whose rest position lies in it,
exactly. A sphere whose material (its power cell within its ball, the partition that gives the
masses) reaches into the region has held material that its free points do not represent: it is
lumped at its centroid as a held material point, linked to each of the sphere's free points by
the network's own link rule (``k = c 15 mu V_e / l^2``, ``metacut.model.body``) with ``V_e`` that
held volume's share, rigid over the part of the link inside the region. The attachment is
zero-length, per axis (as the solver's pins are): one link along its direction would hold the
point in one direction only, where a held neighbour's links hold it in all three.

A link from a point held exactly to a free one stands for material partly inside the region,
which does not strain: its compliance is scaled by the fraction of its length outside the region
(never below ``HELD_LINK_FLOOR``), so that the crossing material is stiff over its held part.
Without it a pulled organ could snap a big sphere's extent point linked into the clamp into a
second equilibrium (a 3 cm pull on the default organ with 150 spheres: 1 cm left after release).

A soft pin's compliance is for the whole pin: it is spread over the attachments in inverse
proportion to the mass each stands for, in series with each attachment's own hold, so that the
pin as a whole pulled by F moves by about F times the compliance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metacut.geometry.regions import SEGMENT_SAMPLES, Region, held_fractions, held_material
from metacut.model.body import LINK_STIFFNESS_CALIBRATION, BodyModel

#: Shortest free part of an attachment's link, as a fraction of its length (the segment
#: quadrature resolves no less): its stiffness is at most SEGMENT_SAMPLES times the free link's.
FREE_PART_FLOOR = 1.0 / SEGMENT_SAMPLES

#: Shortest free part of a network link crossing into a hard pin's region (compliance scale).
HELD_LINK_FLOOR = 0.5


@dataclass(frozen=True, eq=False)
class Hold:
    """Attachments of material points to where a pin holds them.

    Attributes:
        points: (K,) int64 material points, each once.
        stiffness: (K,) float64, N/m per axis; inf where the point is held exactly.
        masses: (K,) float64, kg: the held material each attachment stands for (the point's
            own mass where it lies in the region).
        link_scales: (L,) float64 factor on each network link's compliance while the pin holds
            (1 for links that do not cross into the region), or None for none.
    """

    points: np.ndarray
    stiffness: np.ndarray
    masses: np.ndarray
    link_scales: np.ndarray | None = None

    @property
    def count(self) -> int:
        return int(self.points.shape[0])


def points_hold(model: BodyModel, points: np.ndarray) -> Hold:
    """The given material points (K,) int64, held exactly."""
    points = np.asarray(points, dtype=np.int64)
    return Hold(
        points=points,
        stiffness=np.full(points.shape[0], np.inf),
        masses=model.point_masses[points].copy(),
    )


def region_hold(model: BodyModel, region: Region, cache: dict | None = None) -> Hold:
    """What a hard pin on ``region`` holds: the points in it exactly, and the free points of
    every sphere whose material reaches into it through that held material.

    A sphere with held material of volume ``H`` (centroid ``X_H``) and ``n`` free points
    attaches each free point ``p`` to its rest position with ``k_p = c 15 mu V_e / l^2 /
    (1 - f)``: ``V_e = H / (2 n)`` (half of a link's volume comes from each end, as in the
    network), ``l = |X_p - X_H|``, ``f`` the fraction of that segment inside the region. Each
    stands for the mass ``rho H / n``. ``cache`` keeps the held material between calls
    (``metacut.geometry.regions.held_material``).
    """
    rest = model.point_rest_positions
    inside = region.contains(rest)
    sphere_points = model.sphere_points
    volumes, centroids = held_material(
        region, rest[model.sphere_centre_points], model.sphere_rest_radii, cache
    )
    held_points = inside[sphere_points]
    free_counts = (~held_points).sum(axis=1)
    reaching = np.flatnonzero((volumes > 0.0) & (free_counts > 0))

    owner = np.repeat(reaching, free_counts[reaching])
    free = sphere_points[reaching][~held_points[reaching]]
    volume = volumes[owner] / free_counts[owner]
    span = rest[free] - centroids[owner]
    length = np.maximum(np.sqrt(np.einsum("ij,ij->i", span, span)), 1e-12)
    free_part = np.maximum(
        1.0 - held_fractions(region, rest[free], centroids[owner]), FREE_PART_FLOOR
    )
    stiffness = (
        LINK_STIFFNESS_CALIBRATION
        * 15.0
        * model.material.shear_modulus
        * (0.5 * volume)
        / length**2
        / free_part
    )
    exact = np.flatnonzero(inside)
    links = model.link_points
    crossing = np.flatnonzero(inside[links[:, 0]] != inside[links[:, 1]])
    link_scales = np.ones(model.link_count)
    link_scales[crossing] = np.maximum(
        1.0 - held_fractions(region, rest[links[crossing, 0]], rest[links[crossing, 1]]),
        HELD_LINK_FLOOR,
    )
    return Hold(
        points=np.concatenate([exact, free]).astype(np.int64),
        stiffness=np.concatenate([np.full(exact.size, np.inf), stiffness]),
        masses=np.concatenate([model.point_masses[exact], model.density * volume]),
        link_scales=link_scales,
    )


def attachment_compliances(hold: Hold, compliance: float) -> np.ndarray:
    """(K,) m/N per attachment of a pin of ``compliance`` (m/N) for the whole pin.

    0 makes the pin hard: each attachment keeps its own hold (``1 / stiffness``, 0 where exact).
    Otherwise attachment i adds ``compliance M / m_i`` in series (``M`` the held mass in all):
    for a uniform pull the springs act in parallel, their stiffnesses ``m_i / (compliance M)``
    summing to ``1 / compliance``. An attachment that stands for no mass is dropped (inf).
    """
    own = np.divide(
        1.0, hold.stiffness, out=np.zeros_like(hold.stiffness), where=np.isfinite(hold.stiffness)
    )
    if compliance == 0.0:
        return own
    total = float(hold.masses.sum())
    spread = np.divide(
        compliance * total,
        hold.masses,
        out=np.full_like(hold.masses, np.inf),
        where=hold.masses > 0.0,
    )
    return spread + own
