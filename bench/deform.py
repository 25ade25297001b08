"""Benchmark of real-time deformation: solver and skinning time per frame with a grasp in progress.

    python bench/deform.py --json                 # SOFA liver, scale 0.03, 500 spheres
    python bench/deform.py --mesh M.obj --scale 1 # another mesh
    python bench/deform.py --no-cold              # skip the empty-cache compile measurement

The organ hangs from its top 2 cm (a hard Box pin, which holds all the material in it); a
constant 0.05 N load pushes on the surface within 1.5 cm of its max-x vertex; a grasper closes
on its lowest points and pulls them 3 cm down and sideways while frames are timed (1/60 s of
simulated time each, default 4 substeps x 2 iterations). The same run is repeated with the
surface subdivided to about 100 000 triangles (keys with a ``_100k`` suffix).
``jit_compile_s_cold`` is the first frame in a new process with an empty numba cache;
``first_frame_s_warm`` is import to first finished frame in a new process with a warm cache.
Prints one JSON object with ``--json``; never asserts.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_MESH = REPO / ".." / "shared" / "data" / "sofa" / "liver-smoothUV.obj"


def _organ(args: argparse.Namespace):
    import metacut as mc

    return mc.build_organ(args.mesh, scale=args.scale, spheres=args.spheres, seed=1, quiet=True)


def dense_organ(organ, faces_wanted: int):
    """The organ with its surface split to about ``faces_wanted`` triangles and re-bound."""
    import trimesh

    from metacut.geometry.skin_binding import bind_skin
    from metacut.geometry.surface_query import SurfaceQuery

    surface = organ.surface
    low, high = 1e-4, surface.bbox_diagonal()
    for _ in range(30):
        edge = np.sqrt(low * high)
        vertices, faces = trimesh.remesh.subdivide_to_size(surface.vertices, surface.faces, edge)
        if len(faces) > faces_wanted:
            low = edge
        else:
            high = edge
        if abs(len(faces) - faces_wanted) < 0.03 * faces_wanted:
            break
    dense = dataclasses.replace(
        surface,
        vertices=np.asarray(vertices),
        faces=np.asarray(faces, dtype=np.int64),
        corner_uvs=None,
        texture=None,
    )
    query = SurfaceQuery(surface.vertices, surface.faces)
    indices, weights = bind_skin(dense.vertices, organ.sphere_centers, organ.sphere_radii, query)
    return dataclasses.replace(
        organ, surface=dense, skin_sphere_indices=indices, skin_weights=weights
    )


def _grasp_run(organ, args: argparse.Namespace) -> dict[str, float]:
    """Median / p99 per-stage milliseconds over the timed frames of a grasp-and-pull."""
    import metacut as mc

    sim = mc.Simulation(organ, substeps=args.substeps, iterations=args.iterations)
    rest = sim.model.point_rest_positions
    lower = rest.min(axis=0) - 1.0
    lower[1] = rest[:, 1].max() - 0.02
    sim.pin(region=mc.Box(lower, rest.max(axis=0) + 1.0))
    vertices = organ.surface.vertices
    side = mc.SurfaceSpot(vertices[np.argmax(vertices[:, 0])], 0.015)
    sim.add_load(region=side, force=(0.0, 0.05, 0.0))
    bottom = rest[np.argmin(rest[:, 1])]
    grasper = sim.add_grasper(jaw_radius=0.015, position=bottom)
    grasper.close()
    solver, skin, frame = [], [], []
    for k in range(args.warmup + args.frames):
        pull = min(1.0, k / (args.warmup + args.frames))
        grasper.move_to(bottom + np.array([0.02 * pull, -0.03 * pull, 0.0]))
        sim.step()
        if k >= args.warmup:
            t = sim.timers
            solver.append(t["solver"])
            skin.append(t["skinning"])
            frame.append(t["solver"] + t["skinning"] + t["instruments"])
    return {
        "frame_ms_median": statistics.median(frame),
        "frame_ms_p99": float(np.percentile(frame, 99)),
        "solver_ms_median": statistics.median(solver),
        "skin_ms_median": statistics.median(skin),
        "grasped_points": int(grasper.grasped_points.size),
        "surface_faces": int(organ.surface.face_count),
        "material_points": sim.model.point_count,
        "links": sim.model.link_count,
        "pin_attachments": int(sim.control.pin_points.size),
    }


def _subprocess_seconds(args: argparse.Namespace, organ_path: str, cache: str | None) -> float:
    """Import-to-first-frame seconds in a fresh process (``cache``: numba cache directory)."""
    code = (
        "import time; t = time.perf_counter(); import metacut as mc; "
        f"sim = mc.Simulation(mc.load_organ({organ_path!r}), substeps={args.substeps}, "
        f"iterations={args.iterations}); sim.add_grasper(); sim.step(); "
        "print(time.perf_counter() - t)"
    )
    env = dict(os.environ)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = cache
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True
    )
    return float(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default=str(DEFAULT_MESH))
    parser.add_argument("--scale", type=float, default=0.03)
    parser.add_argument("--spheres", type=int, default=500)
    parser.add_argument("--substeps", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=30)
    parser.add_argument("--dense-faces", type=int, default=100_000)
    parser.add_argument("--no-cold", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    organ = _organ(args)
    result: dict[str, object] = {
        "mesh": str(Path(args.mesh).name),
        "scale": args.scale,
        "spheres": organ.sphere_count,
        "substeps": args.substeps,
        "iterations": args.iterations,
        "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores",
    }
    result.update(_grasp_run(organ, args))
    dense = dense_organ(organ, args.dense_faces)
    result.update({f"{k}_100k": v for k, v in _grasp_run(dense, args).items()})
    with tempfile.TemporaryDirectory() as folder:
        path = str(Path(folder) / "organ.organ")
        organ.save(path)
        if not args.no_cold:
            with tempfile.TemporaryDirectory() as cache:
                start = time.perf_counter()
                result["jit_compile_s_cold"] = _subprocess_seconds(args, path, cache)
                result["cold_process_s"] = time.perf_counter() - start
        _subprocess_seconds(args, path, None)
        result["first_frame_s_warm"] = _subprocess_seconds(args, path, None)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>26}  {value:.4g}" if isinstance(value, float) else f"{key:>26}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
