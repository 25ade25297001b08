"""Random stroke pairs on the default organ: how often the cut surface comes out as it should.

    python bench/cut_surface_fuzz.py --json            # 50 pairs (100 strokes), seed 0
    python bench/cut_surface_fuzz.py --pairs 20 --seed 3

Each pair: a first stroke along a random arc (heading, turn, tilt, depth, length, speed), then a
second from a point of the first's path at a random angle to it (crossing it, or running along
it at a small angle), no gravity. After each stroke it counts what the issue's checks ask of the
cut surface: strokes whose skin could not be opened (``surface_cut_failures``), pieces without
a surface, pieces whose surface is not closed and consistently oriented, skin vertices bound
to a sphere across a cut, and the worst triangle quality (4 sqrt(3) area / sum of squared
edges). Prints one JSON object with ``--json``; never asserts.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings

import numpy as np


def _arc(start: np.ndarray, heading: float, turn: float, length: float, frames: int):
    """(frames + 1, 3) tip positions along a horizontal arc from ``start`` and the heading
    (rad) at each."""
    s = np.linspace(0.0, length, frames + 1)
    angle = heading + turn * s / length
    if abs(turn) < 1e-9:
        offset = s[:, None] * np.array([np.cos(heading), 0.0, np.sin(heading)])
    else:
        radius = length / turn
        offset = radius * np.stack(
            [np.sin(angle) - np.sin(heading), np.zeros_like(s), np.cos(heading) - np.cos(angle)],
            axis=1,
        )
    return start + offset, angle


def _cut(sim, scalpel, tips: np.ndarray, angles: np.ndarray, tilt: float) -> None:
    for k, (tip, angle) in enumerate(zip(tips, angles, strict=True)):
        forward = np.array([np.cos(angle), 0.0, np.sin(angle)])
        up = np.array([-np.sin(tilt) * forward[2], np.cos(tilt), np.sin(tilt) * forward[0]])
        scalpel.move_to(tip, np.column_stack([np.cross(up, -forward), up, -forward]))
        sim.step()
        if k == 0:
            scalpel.press()
    scalpel.lift()


def _closed(faces: np.ndarray) -> bool:
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    unique, counts = np.unique(directed, axis=0, return_counts=True)
    if counts.max(initial=1) > 1:
        return False
    _, undirected = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    return bool(np.all(undirected == 2)) and len(unique) == len(directed)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--spheres", type=int, default=150)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    import metacut as mc
    from metacut.io.surface_mesh import triangle_quality
    from metacut.sim.cutting.finish import bound_across
    from metacut.sim.cutting.skin_cut import binding_positions

    organ = mc.default_organ(spheres=args.spheres)
    rng = np.random.default_rng(args.seed)
    counts = {"strokes": 0, "skin_not_opened": 0, "pieces_without_surface": 0}
    counts |= {"pieces_not_closed": 0, "strokes_with_vertices_bound_across": 0}
    counts |= {"strokes_with_quality_under_1e-3": 0}
    worst, seconds = 1.0, []
    started = time.perf_counter()
    for _ in range(args.pairs):
        sim = mc.Simulation(organ, gravity=(0.0, 0.0, 0.0))
        scalpel = sim.add_scalpel()
        rest = sim.model.point_rest_positions
        low, high = rest.min(axis=0), rest.max(axis=0)
        tip = low + rng.uniform(0.0, 1.0, 3) * (high - low)
        heading = rng.uniform(0.0, 2.0 * np.pi)
        for _stroke in range(2):
            scalpel.length = rng.uniform(0.01, 0.08)
            length = rng.uniform(0.02, 0.2)
            tips, angles = _arc(tip, heading, rng.uniform(-3.0, 3.0), length, rng.integers(3, 13))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                _cut(sim, scalpel, tips, angles, rng.uniform(-0.6, 0.6))
            counts["strokes"] += 1
            surface = sim.organ.surface
            pieces = sim.pieces()
            counts["pieces_without_surface"] += sum(p.surface is None for p in pieces)
            counts["pieces_not_closed"] += sum(
                p.surface is not None and not _closed(p.surface.faces) for p in pieces
            )
            across = bound_across(sim.organ, binding_positions(surface), sim._cutter.crosses)
            counts["strokes_with_vertices_bound_across"] += bool(across.any())
            quality = float(triangle_quality(surface.vertices, surface.faces).min())
            counts["strokes_with_quality_under_1e-3"] += quality < 1e-3
            worst = min(worst, quality)
            # the second stroke passes a point of the first's path 3 cm after its start, at
            # an angle to it (small ones run along the cut)
            heading = angles[-1] + rng.normal(0.0, 0.8)
            direction = np.array([np.cos(heading), 0.0, np.sin(heading)])
            tip = tips[rng.integers(len(tips))] - 0.03 * direction
        counts["skin_not_opened"] += sim.surface_cut_failures
        seconds.extend(sim.surface_cut_seconds)
    result = {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "pairs": args.pairs,
        "seed": args.seed,
        **counts,
        "worst_triangle_quality": worst,
        "surface_cut_ms_median": 1e3 * float(np.median(seconds)) if seconds else 0.0,
        "surface_cut_ms_max": 1e3 * float(np.max(seconds)) if seconds else 0.0,
        "wall_s": time.perf_counter() - started,
    }
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:36s} {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
