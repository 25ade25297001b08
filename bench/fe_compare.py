"""Does E mean Young's modulus, and a clamp a clamp? The sphere model against finite elements.

    python bench/fe_compare.py --json            # SOFA liver, scale 0.03, 500 spheres
    python bench/fe_compare.py --spheres 1000    # the same at another sphere count
    python bench/fe_compare.py --mesh ../shared/data/sofa/tongue.obj --clamp-fraction 0.15 \\
        --clamp-axis 2 --clamp-end high --no-traction      # the tongue, clamped at its root
    python bench/fe_compare.py --order 1         # P1 instead of P2 (seconds instead of ~40 s)
    python bench/fe_compare.py --free            # also the clamp-free bending check

Both models are clamped by the same ``metacut.Box`` over ``--clamp-fraction`` of the organ's
length along ``--clamp-axis`` at one end (reaching 1 cm past it in every other direction):
every finite-element node inside it is fixed, and the model is pinned by it
(``tests/reference/fe_match.py``). Load cases: ``gravity`` (g/100) and, unless
``--no-traction``, ``traction`` (0.01 N along +y on the surface within ``--traction-radius``
of the vertex farthest along the clamp axis from the clamp). Reported per case: relative L2
over the surface vertices and the magnitude ratio model / FE, for the model's exact
equilibrium (``oracle``) and for the dynamic solver after ``--frames`` frames (``xpbd``).
``--free`` adds ``free_*``: the free organ bent by a self-equilibrated body force
(``tests/reference/fe_free.py``). Uses the test-only references in ``tests/reference``
(TetGen + scikit-fem: ``pip install -e ".[test]"``). Never asserts.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DEFAULT_MESH = REPO / ".." / "shared" / "data" / "sofa" / "liver-smoothUV.obj"


def main(argv: list[str] | None = None) -> int:
    import metacut as mc
    from tests.reference.fe_free import compare_free_bending
    from tests.reference.fe_match import SMALL_GRAVITY, compare_with_fe, end_clamp, tip_spot

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default=str(DEFAULT_MESH))
    parser.add_argument("--scale", type=float, default=0.03)
    parser.add_argument("--spheres", type=int, default=500)
    parser.add_argument("--clamp-fraction", type=float, default=0.1)
    parser.add_argument("--clamp-axis", type=int, default=0, choices=(0, 1, 2))
    parser.add_argument("--clamp-end", default="low", choices=("low", "high"))
    parser.add_argument("--traction-radius", type=float, default=0.015)
    parser.add_argument("--no-traction", action="store_true")
    parser.add_argument("--order", type=int, default=2, choices=(1, 2))
    parser.add_argument("--frames", type=int, default=180)
    parser.add_argument("--substeps", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--free", action="store_true", help="also the clamp-free bending check")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    organ = mc.build_organ(args.mesh, scale=args.scale, spheres=args.spheres, seed=1, quiet=True)
    material = mc.Material(youngs_modulus=5e3, poisson_ratio=0.45, density=1060.0, damping=10.0)
    vertices = organ.surface.vertices
    high_end = args.clamp_end == "high"
    clamp = end_clamp(vertices, args.clamp_fraction, axis=args.clamp_axis, high_end=high_end)
    cases = {"gravity": (SMALL_GRAVITY, None)}
    if not args.no_traction:
        spot = tip_spot(
            vertices, axis=args.clamp_axis, radius=args.traction_radius, high_end=not high_end
        )
        cases["traction"] = ((0.0, 0.0, 0.0), (spot, (0.0, 0.01, 0.0)))
    results = compare_with_fe(
        organ,
        material,
        clamp,
        cases,
        order=args.order,
        frames=args.frames,
        substeps=args.substeps,
        iterations=args.iterations,
    )
    result: dict[str, object] = {
        "mesh": Path(args.mesh).name,
        "spheres": organ.sphere_count,
        "fe_order": args.order,
        "clamp": str(clamp),
    }
    for case, figures in results.items():
        result.update({f"{case}_{key}": value for key, value in figures.items()})
    if args.free:
        free = compare_free_bending(organ, material, order=args.order)
        result.update({f"free_{key}": value for key, value in free.items()})
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>34}  {value:.4g}" if isinstance(value, float) else f"{key:>34}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
