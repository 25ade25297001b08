"""Does E mean Young's modulus? The sphere model's small-load sag against finite elements.

    python bench/fe_compare.py --json            # SOFA liver, scale 0.03, 500 spheres
    python bench/fe_compare.py --order 1         # P1 instead of P2 (seconds instead of ~35 s)
    python bench/fe_compare.py --free            # also the clamp-free bending check

Both hang the organ from the same clamped material (the balls of the spheres in the top
``--band`` of the centres' height); ``tests/reference/fe_match.py`` says how. Gravity is
1 m/s^2 (small load, linear regime). Reported: relative L2 over the surface vertices for the
model's exact equilibrium (``oracle``) and for the dynamic solver after ``--frames`` frames
(``xpbd``), the magnitude ratio model / FE, and the shape error after the best scalar
rescaling. ``--free`` adds ``free_*``: the free organ bent by a self-equilibrated body force
(``tests/reference/fe_free.py``), which no clamp enters. Uses the test-only references in
``tests/reference`` (TetGen + scikit-fem: ``pip install -e ".[test]"``). Never asserts.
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
    from tests.reference.fe_match import compare_with_fe

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default=str(DEFAULT_MESH))
    parser.add_argument("--scale", type=float, default=0.03)
    parser.add_argument("--spheres", type=int, default=500)
    parser.add_argument("--band", type=float, default=0.3)
    parser.add_argument("--order", type=int, default=2, choices=(1, 2))
    parser.add_argument("--frames", type=int, default=180)
    parser.add_argument("--substeps", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--free", action="store_true", help="also the clamp-free bending check")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    organ = mc.build_organ(args.mesh, scale=args.scale, spheres=args.spheres, seed=1, quiet=True)
    material = mc.Material(youngs_modulus=5e3, poisson_ratio=0.45, density=1060.0, damping=10.0)
    result = {
        "mesh": Path(args.mesh).name,
        "spheres": organ.sphere_count,
        "fe_order": args.order,
        **compare_with_fe(
            organ,
            material,
            band=args.band,
            order=args.order,
            frames=args.frames,
            substeps=args.substeps,
            iterations=args.iterations,
        ),
    }
    if args.free:
        free = compare_free_bending(organ, material, order=args.order)
        result.update({f"free_{key}": value for key, value in free.items()})
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>22}  {value:.4g}" if isinstance(value, float) else f"{key:>22}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
