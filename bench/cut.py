"""Frame times of a scalpel cut on an organ hanging from its top.

    python bench/cut.py --json                 # SOFA liver, scale 0.03, 500 spheres, s = 5 mm
    python bench/cut.py --mesh PATH --spacing 0.004

The organ hangs from its top 2 cm (the hard Box pin of bench/deform.py). A blade 2 cm deep
cuts a 10 cm straight stroke along x over 1 s (60 frames) and lifts; then a curved stroke (a
quarter circle in the x-z plane) crosses the first and lifts. Reports the frame time while the
blade cuts (instruments + cutting + solver + skinning), the stroke finish (back to spheres,
re-binding), the uncut and after-cut frame times, node counts and memory.

The lift hands the finish to the coming frames (``lift(wait=False)``, as a real-time loop
does): ``stroke_finish_ms`` is the most finishing work in one frame (the lift call or a
stage), ``finish_frame_ms_max`` the longest whole frame meanwhile, ``stroke_finish_total_ms``
and ``stroke_finish_frames`` each finish's sum and frame count. ``--wait`` finishes at the
lift instead (one entry per stroke). The garbage collector is frozen once the simulation is
set up (``gc.freeze()``, docs/cutting.md); ``--no-gc-freeze`` leaves it.

Prints one JSON object with ``--json``; never asserts.
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import time
from pathlib import Path

import numpy as np

DEFAULT_MESH = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "sofa"
DEFAULT_MESH = DEFAULT_MESH / "liver-smoothUV.obj"


def _frames(sim, count: int) -> list[float]:
    times = []
    for _ in range(count):
        sim.step()
        times.append(sum(sim.timers.values()))
    return times


def _stroke(
    sim, scalpel, path: np.ndarray, rotation: np.ndarray, wait: bool
) -> tuple[list[float], list[float], list[float]]:
    """Cut along ``path`` ((F + 1, 3) blade tip per frame) and lift. Returns the cutting
    frames' ms; the finish's ms in each frame it takes (the lift call first; one entry when
    ``wait``); and the whole frames' ms while it runs."""
    scalpel.move_to(path[0], rotation)
    sim.step()
    scalpel.press()
    times = []
    for tip in path[1:]:
        scalpel.move_to(tip, rotation)
        sim.step()
        times.append(sum(sim.timers.values()))
    start = time.perf_counter()
    scalpel.lift(wait=wait)
    finish = [1e3 * (time.perf_counter() - start)]
    frames = []
    while sim.finishing:
        sim.step()
        finish.append(sim.timers["finishing"])
        frames.append(sum(sim.timers.values()))
    return times, finish, frames


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default=str(DEFAULT_MESH))
    parser.add_argument("--scale", type=float, default=0.03)
    parser.add_argument("--spheres", type=int, default=500)
    parser.add_argument("--spacing", type=float, default=0.005)
    parser.add_argument("--depth", type=float, default=0.02)
    parser.add_argument(
        "--wait", action="store_true", help="finish each stroke at the lift (lift(wait=True))"
    )
    parser.add_argument(
        "--no-gc-freeze", action="store_true", help="leave the garbage collector as it is"
    )
    parser.add_argument(
        "--dense-faces",
        type=int,
        default=100_000,
        help="also run on the surface subdivided to about this many triangles (_100k keys; 0: not)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    import metacut as mc

    organ = mc.build_organ(args.mesh, scale=args.scale, spheres=args.spheres, seed=1, quiet=True)
    result = {"mesh": Path(args.mesh).name, "spheres": organ.sphere_count}
    result.update(_run(organ, args))
    if args.dense_faces:
        from deform import dense_organ  # the same ~100k surface as bench/deform.py

        dense = _run(dense_organ(organ, args.dense_faces), args)
        result.update({f"{key}_100k": value for key, value in dense.items()})
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:32s} {value}")
    return 0


def _run(organ, args: argparse.Namespace) -> dict[str, object]:
    """The two strokes on ``organ``: the figures of the module docstring."""
    import metacut as mc
    from metacut.io.surface_mesh import CUT_FACE, triangle_quality

    sim = mc.Simulation(organ, node_spacing=args.spacing)
    rest = sim.model.point_rest_positions
    lower = rest.min(axis=0) - 1.0
    lower[1] = rest[:, 1].max() - 0.02
    sim.pin(region=mc.Box(lower, rest.max(axis=0) + 1.0))
    scalpel = sim.add_scalpel(length=0.03)
    if not args.no_gc_freeze:
        # What a real-time loop does once it is set up: the ~170 000 objects numba, scipy and
        # the model hold leave the collector's scans, and a full collection (~75 ms over
        # them) no longer lands in a frame now and then.
        gc.freeze()
    sim.step(30)
    uncut = _frames(sim, 60)
    surface = sim.surface_vertices()
    centre = 0.5 * (surface.min(axis=0) + surface.max(axis=0))
    # Blade pointing down (tool +y = world -y) with its tip ``depth`` above the organ's
    # underside, so it cuts the lowest ``depth`` of tissue; its edge (tool -z) faces +x.
    edge = np.array([-1.0, 0.0, 0.0])
    down = np.array([0.0, -1.0, 0.0])
    rotation = np.column_stack([np.cross(down, edge), down, edge])

    def path(xz: np.ndarray) -> np.ndarray:
        near = np.linalg.norm(surface[None, :, [0, 2]] - xz[:, None, :], axis=2) < 0.01
        bottom = np.array([surface[row, 1].min() if row.any() else centre[1] for row in near])
        return np.column_stack([xz[:, 0], bottom + args.depth, xz[:, 1]])

    t = np.linspace(0.0, 1.0, 61)
    straight = path(np.column_stack([centre[0] - 0.05 + 0.1 * t, np.full_like(t, centre[2])]))
    cut_first, finish_first, during_first = _stroke(sim, scalpel, straight, rotation, args.wait)
    peak = sim.stroke_peak_nodes[-1] if sim.stroke_peak_nodes else 0
    angle = 0.5 * np.pi * t
    radius = 0.05
    curved = path(
        np.column_stack(
            [
                centre[0] - 0.03 + radius * np.sin(angle),
                centre[2] - 0.03 + radius * (1.0 - np.cos(angle)),
            ]
        )
    )
    cut_second, finish_second, during_second = _stroke(sim, scalpel, curved, rotation, args.wait)
    peak = max(peak, sim.stroke_peak_nodes[-1] if sim.stroke_peak_nodes else 0)
    sim.step(30)
    after = _frames(sim, 60)
    gc.unfreeze()  # so that the interpreter's exit frees everything (nanobind checks)
    cutting = np.array(cut_first + cut_second)
    surface_after = sim.organ.surface
    quality = triangle_quality(surface_after.vertices, surface_after.faces)
    return {
        "surface_faces": organ.surface.face_count,
        "node_spacing_m": args.spacing,
        "cut_frame_ms_median": float(np.median(cutting)),
        "cut_frame_ms_max": float(cutting.max()),
        "stroke_finish_ms": float(max(finish_first + finish_second)),
        "stroke_finish_total_ms": [sum(finish_first), sum(finish_second)],
        "stroke_finish_frames": [len(finish_first), len(finish_second)],
        "finish_frame_ms_max": float(max(during_first + during_second, default=0.0)),
        "peak_nodes": peak,
        "uncut_frame_ms_median": float(np.median(uncut)),
        "after_cut_frame_ms_median": float(np.median(after)),
        "spheres_after": sim.model.sphere_count,
        "pieces_after": len(sim.pieces()),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "surface_cut_ms_median": 1e3 * float(np.median(sim.surface_cut_seconds)),
        "surface_cut_ms": [1e3 * seconds for seconds in sim.surface_cut_seconds],
        "surface_cut_failures": sim.surface_cut_failures,
        "cut_face_triangles": int(np.count_nonzero(surface_after.materials() == CUT_FACE)),
        "worst_triangle_quality": float(quality.min()),
        "surface_faces_after": surface_after.face_count,
    }


if __name__ == "__main__":
    raise SystemExit(main())
