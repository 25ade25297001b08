"""Many random scalpel strokes on the default organ: faults, mass drift, node counts, frame times.

    python bench/cut_soak.py --strokes 1000 --json

Each stroke starts at a random point of the organ's bounding box, heads in a random horizontal
direction with a random tilt, depth (blade length), travel and frame count, cutting whatever the
earlier strokes left. A fault is an exception, a non-finite state or a point faster than the
simulation's speed limit; after a fault the stroke is dropped and the soak goes on from a fresh
simulation of the cut organ so far.

Prints one JSON object with ``--json``; never asserts.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import traceback
from collections import Counter

import numpy as np


def _stroke(sim, rng: np.random.Generator) -> tuple[list[float], int]:
    rest = sim.model.point_rest_positions
    low, high = rest.min(axis=0), rest.max(axis=0)
    centre, half = 0.5 * (low + high), 0.5 * (high - low)
    tip = centre + rng.uniform(-1.0, 1.0, 3) * half
    heading = rng.uniform(0.0, 2.0 * math.pi)
    tilt = rng.uniform(-0.6, 0.6)
    direction = np.array([math.cos(heading), 0.0, math.sin(heading)])
    axis = np.array([math.sin(tilt) * -direction[2], math.cos(tilt), math.sin(tilt) * direction[0]])
    rotation = np.column_stack([np.cross(axis, -direction), axis, -direction])
    frames = int(rng.integers(4, 16))
    travel = rng.uniform(0.02, 0.2)
    scalpel = sim.tools[0]
    scalpel.length = rng.uniform(0.01, 0.08)
    scalpel.move_to(tip, rotation)
    sim.step()
    scalpel.press()
    times, peak = [], 0
    for frame in range(frames):
        scalpel.move_to(tip + direction * travel * (frame + 1) / frames, rotation)
        sim.step()
        times.append(sum(sim.timers.values()))
        peak = max(peak, sim._stroke.region.node_count)
    scalpel.lift()
    return times, peak


def _densest(sim) -> float:
    """The largest sphere mass over its ball's (rho 4/3 pi r^3): tiny spheres that took much
    mass ring at the substep."""
    model = sim.model
    masses = model.point_masses[model.sphere_points].sum(axis=1)
    balls = model.density * 4.0 / 3.0 * math.pi * model.sphere_rest_radii**3
    return float((masses / balls).max(initial=0.0))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--strokes", type=int, default=100)
    parser.add_argument("--spheres", type=int, default=150)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    import metacut as mc

    organ = mc.default_organ(spheres=args.spheres)
    mass = float(organ.sphere_masses.sum())
    rng = np.random.default_rng(args.seed)
    sim = mc.Simulation(organ, gravity=(0.0, 0.0, 0.0))
    sim.add_scalpel()
    faults, drift, peak, densest, times = 0, 0.0, 0, 0.0, []
    kinds: Counter[str] = Counter()
    for number in range(args.strokes):
        try:
            stroke_times, stroke_peak = _stroke(sim, rng)
        except Exception as error:  # every kind counts as a fault, and the soak goes on
            faults += 1
            kinds[f"{type(error).__name__}: {str(error)[:80]}"] += 1
            where = traceback.extract_tb(error.__traceback__)[-1]
            print(
                f"stroke {number + 1}: fault {type(error).__name__} at {where.filename}:"
                f"{where.lineno}: {str(error)[:300]}",
                file=sys.stderr,
                flush=True,
            )
            sim = mc.Simulation(sim.organ, gravity=(0.0, 0.0, 0.0))
            sim.add_scalpel()
            continue
        finally:
            if (number + 1) % 10 == 0:
                print(
                    f"stroke {number + 1}/{args.strokes}: {faults} faults, "
                    f"{sim.model.sphere_count} spheres, mass drift "
                    f"{abs(float(sim.model.point_masses.sum()) - mass) / mass:.1e}",
                    file=sys.stderr,
                    flush=True,
                )
        if not np.isfinite(sim.state.point_positions).all():
            faults += 1
            kinds["non-finite state"] += 1
        times += stroke_times
        peak = max(peak, stroke_peak)
        drift = max(drift, abs(float(sim.model.point_masses.sum()) - mass) / mass)
        densest = max(densest, _densest(sim))
    result = {
        "strokes": args.strokes,
        "faults": faults,
        "fault_kinds": dict(kinds),
        "mass_drift_rel": drift,
        "peak_nodes": peak,
        "densest_sphere_ratio": densest,
        "spheres_after": sim.model.sphere_count,
        "pieces_after": len(sim.pieces()),
        "frame_ms_median": float(np.median(times)) if times else None,
        "frame_ms_max": float(np.max(times)) if times else None,
    }
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:16s} {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
