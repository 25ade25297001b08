"""Does E mean Young's modulus? The sphere model's small-load sag against finite elements.

    python bench/fe_compare.py --json            # SOFA liver, scale 0.03, 500 spheres
    python bench/fe_compare.py --order 1         # P1 instead of P2 (seconds instead of ~35 s)

Both hang the organ from the same clamped material: the balls of the spheres whose centres lie
in the top ``--band`` fraction of the centres' height. The finite-element nodes inside those
balls are fixed, and so are the sphere model's material points inside them (the held spheres'
own points and the points of overlapping neighbours that lie in the clamped region; holding only
the held spheres' points leaves clamped material free and reads 2.7x too soft). Gravity is
1 m/s^2 (small load, linear regime). Reported: relative L2 over the surface vertices for the
model's exact equilibrium (``oracle``) and for the dynamic solver after ``--frames`` frames
(``xpbd``), the magnitude ratio model / FE, and the shape error after the best scalar
rescaling. Uses the test-only references in
``tests/reference`` (TetGen + scikit-fem: ``pip install -e ".[test]"``). Never asserts.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DEFAULT_MESH = REPO / ".." / "shared" / "data" / "sofa" / "liver-smoothUV.obj"


def main(argv: list[str] | None = None) -> int:
    import metacut as mc
    from tests.reference.fe_sag import relative_l2, static_sag, tetrahedralize
    from tests.reference.network_static import static_displacement

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default=str(DEFAULT_MESH))
    parser.add_argument("--scale", type=float, default=0.03)
    parser.add_argument("--spheres", type=int, default=500)
    parser.add_argument("--band", type=float, default=0.3)
    parser.add_argument("--order", type=int, default=2, choices=(1, 2))
    parser.add_argument("--frames", type=int, default=180)
    parser.add_argument("--substeps", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    organ = mc.build_organ(args.mesh, scale=args.scale, spheres=args.spheres, seed=1, quiet=True)
    surface = organ.surface
    material = mc.Material(youngs_modulus=5e3, poisson_ratio=0.45, density=1060.0, damping=10.0)
    gravity = (0.0, -1.0, 0.0)
    centres, radii = organ.sphere_centers, organ.sphere_radii
    low, high = centres[:, 1].min(), centres[:, 1].max()
    held = np.flatnonzero(centres[:, 1] >= high - args.band * (high - low))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        points, tets, ids = tetrahedralize(surface.vertices, surface.faces, target_edge=0.012)
    inside = np.zeros(len(points), dtype=bool)
    for sphere in held:
        inside |= np.linalg.norm(points - centres[sphere], axis=1) <= radii[sphere]
    reference = static_sag(
        points,
        tets,
        youngs_modulus=5e3,
        poisson_ratio=0.45,
        density=1060.0,
        gravity=gravity,
        fixed=inside,
        order=args.order,
    )[ids]

    def compare(displacement: np.ndarray) -> dict[str, float]:
        scale = float(
            displacement.ravel() @ reference.ravel() / (displacement.ravel() @ displacement.ravel())
        )
        return {
            "rel_l2": relative_l2(displacement, reference),
            "ratio": float(np.linalg.norm(displacement) / np.linalg.norm(reference)),
            "shape_rel_l2": relative_l2(scale * displacement, reference),
        }

    sim = mc.Simulation(organ, material=material, gravity=gravity, laplacian_weight=0.0)
    rest = sim.model.point_rest_positions
    fixed = np.zeros(len(rest), dtype=bool)
    for sphere in held:
        fixed |= np.linalg.norm(rest - centres[sphere], axis=1) <= radii[sphere]
    sim.set_point_positions(rest + static_displacement(sim.model, fixed, gravity=gravity))
    oracle = compare(sim.surface_vertices() - surface.vertices)

    sim = mc.Simulation(
        organ,
        material=material,
        gravity=gravity,
        substeps=args.substeps,
        iterations=args.iterations,
    )
    sim.pin(points=np.flatnonzero(fixed))
    sim.step(args.frames)
    xpbd = compare(sim.surface_vertices() - surface.vertices)

    result = {
        "mesh": Path(args.mesh).name,
        "spheres": organ.sphere_count,
        "held_spheres": int(held.size),
        "held_points": int(fixed.sum()),
        "fe_nodes": len(points),
        "fe_order": args.order,
        "fe_max_sag_m": float(np.abs(reference).max()),
        **{f"oracle_{k}": v for k, v in oracle.items()},
        **{f"xpbd_{k}": v for k, v in xpbd.items()},
    }
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>22}  {value:.4g}" if isinstance(value, float) else f"{key:>22}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
