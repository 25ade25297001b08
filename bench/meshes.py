"""Build every closed organ mesh in ../shared/data and print its quality figures.

    python bench/meshes.py [--spheres 500] [--json]

The list (path, units) follows each folder's SOURCE.md; SOFA meshes have no units and get the
scale that makes them organ-sized. Never asserts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"

CLOSED_MESHES = (
    ("sofa/liver-smoothUV.obj", {"scale": 0.03}),
    ("sofa/liver-smooth.obj", {"scale": 0.03}),
    ("sofa/liver.obj", {"scale": 0.03}),
    ("sofa/liver2.obj", {"scale": 0.08}),
    ("sofa/tongue.obj", {"scale": 0.02}),
    ("sofa/aneurysm3D_1.off", {"units": "mm"}),
    ("hubmap_ccf/VH_M_liver_capsule.obj", {"units": "m"}),
    ("hubmap_ccf/VH_F_kidney_capsule_R.obj", {"units": "m"}),
    ("hubmap_ccf/VH_M_gallbladder.obj", {"units": "m"}),
    ("hubmap_ccf/VH_F_gallbladder.obj", {"units": "m"}),
    ("sofa_env/tissue_retraction/tissue_surface.obj", {"units": "m"}),
    ("sofa_env/grasp_lift_touch/gallbladder_visual.stl", {"units": "mm"}),
    ("sofa_env/grasp_lift_touch/gallbladder_collision.stl", {"units": "mm"}),
    *(
        (f"sofa_env/OpenHELP/{name}.stl", {"units": "mm"})
        for name in (
            "Bladder_half",
            "Duodenum",
            "Heart",
            "Kidney_left",
            "Kidney_right",
            "Liver",
            "Pancreas",
            "Rectum_Lumen",
            "Spleen",
            "Stomach",
        )
    ),
)

KEYS = (
    "spheres",
    "coverage",
    "outside_fraction",
    "protrusion_max_m",
    "surface_gap_mean_rel",
    "surface_gap_max_rel",
    "radius_min_m",
    "links_per_sphere_max",
    "components",
    "build_seconds",
)


def main() -> None:
    import metacut as mc

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--spheres", type=int, default=500)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results = {}
    for relative, units in CLOSED_MESHES:
        try:
            report = mc.build_organ(DATA / relative, spheres=args.spheres, seed=1, **units).report()
            results[relative] = {key: report[key] for key in KEYS}
        except mc.MetacutError as error:
            results[relative] = {"error": str(error)}
        if not args.json:
            row = results[relative]
            text = row.get("error") or "  ".join(
                f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()
            )
            print(f"{relative:52s} {text}", flush=True)
    if args.json:
        print(json.dumps(results))


if __name__ == "__main__":
    main()
