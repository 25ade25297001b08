"""The sphere model's small-load sag against finite elements on the same organ (test oracle).

Both models hang the organ from the same clamped material: the balls of the spheres whose
centres lie in the top ``band`` fraction of the centres' height. The finite-element nodes
inside those balls are fixed (TetGen + scikit-fem, :mod:`tests.reference.fe_sag`), and the
sphere model is pinned by the same region (``metacut.Balls``): every material point inside it,
of the held spheres and of their overlapping neighbours, with the links that cross its boundary
rigid over their held part. (Holding only the held spheres' points leaves clamped material
free: on the SOFA liver that read 2.7x too soft.) Gravity is small
(1 m/s^2 by default), so both stay linear. Compared over the surface vertices: the model's
exact linearised equilibrium (``oracle``, :mod:`tests.reference.network_static`, no Laplacian
term) and the dynamic XPBD solver after ``frames`` frames (``xpbd``).
"""

from __future__ import annotations

import warnings

import numpy as np

import metacut as mc
from tests.reference.fe_sag import relative_l2, static_sag, tetrahedralize
from tests.reference.network_static import static_displacement


def compare_with_fe(
    organ: mc.Organ,
    material: mc.Material,
    *,
    band: float = 0.3,
    gravity: float = 1.0,
    order: int = 2,
    target_edge: float = 0.012,
    frames: int = 180,
    substeps: int = 4,
    iterations: int = 2,
) -> dict[str, float]:
    """Relative L2 (``*_rel_l2``), magnitude ratio model / FE (``*_ratio``) and the shape error
    after the best scalar rescaling (``*_shape_rel_l2``) for ``oracle`` and ``xpbd``; plus the
    FE size and largest sag (m)."""
    surface = organ.surface
    load = (0.0, -float(gravity), 0.0)
    centres, radii = organ.sphere_centers, organ.sphere_radii
    low, high = centres[:, 1].min(), centres[:, 1].max()
    held = np.flatnonzero(centres[:, 1] >= high - band * (high - low))
    clamp = mc.Balls(centres[held], radii[held])

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        points, tets, ids = tetrahedralize(surface.vertices, surface.faces, target_edge=target_edge)
    reference = static_sag(
        points,
        tets,
        youngs_modulus=material.youngs_modulus,
        poisson_ratio=material.poisson_ratio,
        density=float(material.density),
        gravity=load,
        fixed=clamp.contains(points),
        order=order,
    )[ids]

    def compare(displacement: np.ndarray) -> dict[str, float]:
        flat, target = displacement.ravel(), reference.ravel()
        scale = float(flat @ target / (flat @ flat))
        return {
            "rel_l2": relative_l2(displacement, reference),
            "ratio": float(np.linalg.norm(displacement) / np.linalg.norm(reference)),
            "shape_rel_l2": relative_l2(scale * displacement, reference),
        }

    sim = mc.Simulation(organ, material=material, gravity=load, laplacian_weight=0.0)
    rest = sim.model.point_rest_positions
    fixed = np.zeros(sim.model.point_count, dtype=bool)
    fixed[sim.pin(region=clamp).points] = True
    sim.set_point_positions(rest + static_displacement(sim.model, fixed, gravity=load))
    oracle = compare(sim.surface_vertices() - surface.vertices)

    sim = mc.Simulation(
        organ, material=material, gravity=load, substeps=substeps, iterations=iterations
    )
    sim.pin(region=clamp)
    sim.step(frames)
    xpbd = compare(sim.surface_vertices() - surface.vertices)
    return {
        "held_spheres": int(held.size),
        "held_points": int(fixed.sum()),
        "fe_nodes": len(points),
        "fe_max_sag_m": float(np.abs(reference).max()),
        **{f"oracle_{key}": value for key, value in oracle.items()},
        **{f"xpbd_{key}": value for key, value in xpbd.items()},
    }
