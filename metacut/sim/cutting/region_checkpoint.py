"""The last good state of a stroke's node region, so that a per-frame edit, or a finish, that
fails leaves the body as it was before it (docs/cutting.md, "Two tiers").

A checkpoint copies what one frame's edits can change: the live prefix of the node slots, of
the node points and of the link slots (slots fill in order, so nothing after the prefix is in
use), and the per-sphere, per-site and per-link arrays whole. The MLS shape functions are not
copied: they follow from the rest positions and neighbour rows, and are rebuilt on restore
(a restore is rare; a copy would cost every frame). About 1 MB for a thousand nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metacut.sim.cutting.node_region import COUPLING_SLOTS, NodeRegion

#: Region arrays indexed by node slot: copied up to the slots in use.
_SLOT_ARRAYS = (
    "node_active",
    "node_sites",
    "node_owner",
    "neighbors",
    "supports",
    "volumes",
    "lost_neighbors",
    "pending_neighbors",
    "lumps",
)

#: Region arrays copied whole (per sphere, per lattice site, per link, per cluster entry).
_WHOLE_ARRAYS = (
    "site_nodes",
    "taken",
    "dead",
    "crossed",
    "link_cut",
    "cluster_excluded",
    "radius_scales",
)

#: Model arrays indexed by point: copied up to the points in use.
_POINT_ARRAYS = ("point_masses", "point_rest_positions", "point_radii")

#: Model arrays indexed by link: copied up to the links in use.
_LINK_ARRAYS = ("link_points", "link_rest_lengths")

#: Model arrays copied whole.
_MODEL_ARRAYS = (
    "volume_compliances",
    "laplacian_compliances",
    "cluster_volumes",
    "cluster_shape",
)

#: Region arrays that edits replace (never write into): kept by reference.
_REPLACED = ("follower_points", "follower_nodes", "_cut_pair_keys")


@dataclass(frozen=True)
class RegionCheckpoint:
    """Copies of a node region's mutable arrays at one moment (see the module's docstring)."""

    used: int
    merged: int
    slot_arrays: dict[str, np.ndarray]  # prefix of the slots in use
    whole_arrays: dict[str, np.ndarray]
    replaced: dict[str, np.ndarray]  # by reference
    model: dict[str, np.ndarray]
    links: tuple[np.ndarray, ...]  # the link compliances (model's, the held copy's), prefix
    base_links: tuple[np.ndarray, ...]  # their bases, prefix


def checkpoint(region: NodeRegion) -> RegionCheckpoint:
    """Copy what the next edits of ``region`` may change."""
    points, links, slots = region.live_counts()
    model = region.model
    model_copies = {name: getattr(model, name)[:points].copy() for name in _POINT_ARRAYS}
    model_copies |= {name: getattr(model, name)[:links].copy() for name in _LINK_ARRAYS}
    model_copies |= {name: getattr(model, name).copy() for name in _MODEL_ARRAYS}
    return RegionCheckpoint(
        used=region.used,
        merged=region.merged,
        slot_arrays={name: getattr(region, name)[:slots].copy() for name in _SLOT_ARRAYS},
        whole_arrays={name: getattr(region, name).copy() for name in _WHOLE_ARRAYS},
        replaced={name: getattr(region, name) for name in _REPLACED},
        model=model_copies,
        links=tuple(array[:links].copy() for array in region.link_arrays),
        base_links=tuple(array[:links].copy() for array in region.base_link_compliances),
    )


def restore(region: NodeRegion, saved: RegionCheckpoint) -> None:
    """Put ``region`` and its model back to ``saved``: the slots taken since are unused again
    (no mass, no neighbours, no couplings), and the MLS shape functions of the active nodes
    are rebuilt from the restored rest positions and neighbour rows."""
    model = region.model
    points, links, slots = region.live_counts()
    region.used, region.merged = saved.used, saved.merged
    kept_points, kept_links, kept_slots = region.live_counts()
    for name, value in saved.slot_arrays.items():
        getattr(region, name)[:kept_slots] = value
    for name, value in saved.whole_arrays.items():
        getattr(region, name)[:] = value
    for name, value in saved.replaced.items():
        setattr(region, name, value)
    for name, value in saved.model.items():
        target = getattr(model, name)
        target[: len(value)] = value
    compliances = (
        (region.link_arrays, saved.links),
        (region.base_link_compliances, saved.base_links),
    )
    for arrays, values in compliances:
        for array, value in zip(arrays, values, strict=True):
            array[:kept_links] = value
            array[kept_links:links] = np.inf
    # Slots fill in order, so the ones taken since were unused before: back to unused.
    freed = slice(kept_slots, slots)
    for name, value in (
        ("node_active", False),
        ("node_sites", -1),
        ("node_owner", -1),
        ("neighbors", -1),
        ("volumes", 0.0),
        ("lost_neighbors", False),
        ("pending_neighbors", 0),
        ("lumps", False),
        ("shape", 0.0),
        ("self_shape", 0.0),
        ("rest_gradient", 0.0),
        ("residual_weight", 0.0),
        ("condition", 1.0),
    ):
        getattr(region, name)[freed] = value
    model.point_masses[kept_points:points] = 0.0
    model.point_rest_positions[kept_points:points] = 0.0
    model.link_rest_lengths[kept_links:links] = 0.0
    model.link_points[kept_links:links] = np.repeat(region.node_points[freed], COUPLING_SLOTS)[
        :, None
    ]
    region.refresh_shapes(np.flatnonzero(region.node_active))
