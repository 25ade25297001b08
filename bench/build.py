"""Benchmark of the metaball construction: quality figures, build time and memory.

    python bench/build.py --json                      # SOFA liver, scale 0.03, 500 spheres
    python bench/build.py --mesh M.stl --units mm     # another mesh
    python bench/build.py --counts 100,300,1000       # coverage/gap against sphere count
    python bench/build.py --cold                      # also time a first build on an empty numba cache

Prints one JSON object with ``--json`` (the report fields of the last build, ``build_seconds`` as the
median over ``--repeat`` warm builds, ``peak_rss_mb``, the machine), else a table. Never asserts.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_MESH = REPO / ".." / "shared" / "data" / "sofa" / "liver-smoothUV.obj"


def _build(args: argparse.Namespace, spheres: int):
    import metacut as mc

    return mc.build_organ(
        args.mesh, scale=args.scale, units=args.units, spheres=spheres, seed=args.seed, quiet=True
    )


def _cold_seconds(args: argparse.Namespace) -> float:
    """Wall time of import + build in a fresh process with an empty numba cache."""
    code = (
        "import metacut as mc; "
        f"mc.build_organ({str(args.mesh)!r}, scale={args.scale!r}, units={args.units!r}, "
        f"spheres={args.spheres}, seed={args.seed}, quiet=True)"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], env=env, check=True)
        return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--mesh", type=Path, default=DEFAULT_MESH)
    parser.add_argument("--scale", type=float, default=None)
    parser.add_argument("--units", choices=["m", "cm", "mm"], default=None)
    parser.add_argument("--spheres", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=3, help="warm builds timed (median)")
    parser.add_argument("--counts", default="", help="comma-separated sphere counts to sweep")
    parser.add_argument("--cold", action="store_true", help="time a build on an empty numba cache")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    if args.mesh == DEFAULT_MESH and args.scale is None and args.units is None:
        args.scale = 0.03

    _build(args, args.spheres)  # warm-up: loads or compiles the numba kernels
    seconds = []
    for _ in range(max(args.repeat, 1)):
        organ = _build(args, args.spheres)
        seconds.append(organ.build_seconds)
    result = organ.report()
    result["build_seconds"] = statistics.median(seconds)
    result["build_seconds_all"] = seconds
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    result["mesh"] = str(args.mesh)
    result["machine"] = (
        f"{platform.machine()} {os.cpu_count()} cores, {platform.python_implementation()} {platform.python_version()}"
    )
    if args.counts:
        sweep = {}
        for count in (int(c) for c in args.counts.split(",")):
            report = _build(args, count).report()
            sweep[str(count)] = {
                k: report[k]
                for k in (
                    "spheres",
                    "coverage",
                    "outside_fraction",
                    "surface_gap_mean_rel",
                    "surface_gap_max_rel",
                    "radius_min_m",
                    "links_per_sphere_max",
                    "build_seconds",
                )
            }
        result["sweep"] = sweep
    if args.cold:
        result["first_build_seconds_cold_cache"] = _cold_seconds(args)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:32s} {value}")


if __name__ == "__main__":
    main()
