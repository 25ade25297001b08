"""The sphere model's small-load response against finite elements with the user's clamp
(test oracle).

Both models are clamped by the same region (a ``metacut.Box``, or ``Balls``), the way a
finite-element user clamps a part: every finite-element node inside it is fixed (TetGen + scikit-fem,
:mod:`tests.reference.fe_sag`; with P2 the edge-midpoint nodes too), and the sphere model is
pinned by ``Simulation.pin(region=clamp)``, which holds all the material in it
(``metacut.model.pin_hold``). Nothing of the clamp is fitted to the model. Loads are small
(gravity g/100, a traction of 0.01 N), so both stay linear. A traction is a ``SurfaceSpot``
load in the model and a uniform traction of the same total force on the finite-element surface
triangles inside the spot. Compared over the surface vertices: the model's exact linearised
equilibrium (``oracle``, :func:`tests.reference.network_static.equilibrium`, no Laplacian term)
and the dynamic XPBD solver after ``frames`` frames (``xpbd``).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np

import metacut as mc
from tests.reference.fe_sag import relative_l2, static_responses, tetrahedralize
from tests.reference.network_static import equilibrium

#: g / 100, m/s^2: the organ hangs well within the linear regime (a few mm on the SOFA liver).
SMALL_GRAVITY = (0.0, -0.0981, 0.0)


def end_clamp(vertices: np.ndarray, fraction: float, *, axis: int, high_end: bool) -> mc.Box:
    """The Box over the last ``fraction`` of the organ's length along ``axis`` at one end,
    reaching 1 cm past the organ in every other direction."""
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    lower, upper = low - 0.01, high + 0.01
    if high_end:
        lower[axis] = high[axis] - fraction * (high[axis] - low[axis])
    else:
        upper[axis] = low[axis] + fraction * (high[axis] - low[axis])
    return mc.Box(lower, upper)


def tip_spot(
    vertices: np.ndarray, *, axis: int, radius: float, high_end: bool = True
) -> mc.SurfaceSpot:
    """The surface within ``radius`` (m) of the vertex farthest along ``+axis`` (``-axis``
    when not ``high_end``)."""
    along = vertices[:, axis] if high_end else -vertices[:, axis]
    return mc.SurfaceSpot(vertices[np.argmax(along)], radius)


LoadCase = tuple[
    tuple[float, float, float], tuple[mc.SurfaceSpot, tuple[float, float, float]] | None
]
"""``(gravity (3,) m/s^2, (spot, force (3,) N) or None)``."""


def compare_with_fe(
    organ: mc.Organ,
    material: mc.Material,
    clamp: mc.Box | mc.Balls,
    cases: Mapping[str, LoadCase],
    *,
    order: int = 2,
    target_edge: float = 0.012,
    frames: int = 180,
    substeps: int = 4,
    iterations: int = 2,
) -> dict[str, dict[str, float]]:
    """Per load case: relative L2 (``*_rel_l2``) and magnitude ratio model / FE (``*_ratio``)
    of ``oracle`` and ``xpbd`` over the surface vertices; the largest FE displacement (m) and
    the largest skinned-surface move inside the clamp (m, 0 when the clamp holds)."""
    surface = organ.surface
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        points, tets, ids = tetrahedralize(surface.vertices, surface.faces, target_edge=target_edge)
    fe_cases = [
        (gravity, None if traction is None else (traction[0].contains, np.asarray(traction[1])))
        for gravity, traction in cases.values()
    ]
    references = static_responses(
        points,
        tets,
        youngs_modulus=material.youngs_modulus,
        poisson_ratio=material.poisson_ratio,
        density=float(material.density),
        fixed=clamp.contains,
        order=order,
        cases=fe_cases,
    )
    clamped = clamp.contains(surface.vertices)

    def compare(displacement: np.ndarray, reference: np.ndarray) -> dict[str, float]:
        return {
            "rel_l2": relative_l2(displacement, reference),
            "ratio": float(np.linalg.norm(displacement) / np.linalg.norm(reference)),
        }

    def simulation(gravity, traction, **kwargs) -> mc.Simulation:
        sim = mc.Simulation(organ, material=material, gravity=gravity, **kwargs)
        sim.pin(region=clamp)
        if traction is not None:
            sim.add_load(region=traction[0], force=traction[1])
        return sim

    results = {}
    for (name, (gravity, traction)), full in zip(cases.items(), references, strict=True):
        reference = full[ids]
        sim = simulation(gravity, traction, laplacian_weight=0.0)
        sim.set_point_positions(sim.model.point_rest_positions + equilibrium(sim))
        oracle = compare(sim.surface_vertices() - surface.vertices, reference)
        sim = simulation(gravity, traction, substeps=substeps, iterations=iterations)
        sim.step(frames)
        moved = sim.surface_vertices() - surface.vertices
        xpbd = compare(moved, reference)
        results[name] = {
            "fe_nodes": len(points),
            "fe_max_displacement_m": float(np.linalg.norm(reference, axis=1).max()),
            "clamped_vertex_max_move_m": float(np.abs(moved[clamped]).max(initial=0.0)),
            **{f"oracle_{key}": value for key, value in oracle.items()},
            **{f"xpbd_{key}": value for key, value in xpbd.items()},
        }
    return results
