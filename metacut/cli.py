"""The ``metacut`` command: build, inspect and export organ models; ``demo`` runs the main job."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from metacut.errors import MetacutError

REPORT_UNITS = {
    "protrusion_max_m": "m",
    "radius_min_m": "m",
    "radius_max_m": "m",
    "mesh_volume_m3": "m^3",
    "mass_kg": "kg",
    "bbox_diagonal_m": "m",
    "build_seconds": "s",
}


def format_report(report: dict[str, Any]) -> str:
    """The quality table printed by ``build`` and ``inspect``."""
    width = max(len(key) for key in report)
    lines = []
    for key, value in report.items():
        if value is None:
            text = "—"
        elif isinstance(value, float):
            text = f"{value:.6g}"
        else:
            text = str(value)
        unit = REPORT_UNITS.get(key, "") if value is not None else ""
        lines.append(f"  {key:<{width}}  {text} {unit}".rstrip())
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="metacut", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    build = sub.add_parser(
        "build", help="build an organ model (metaballs) from a closed surface mesh"
    )
    build.add_argument(
        "mesh", nargs="?", help="OBJ, PLY, STL or OFF file (omitted: the built-in organ)"
    )
    build.add_argument(
        "--default", action="store_true", help="build the built-in procedural organ (the default)"
    )
    build.add_argument("--texture", help="texture image (overrides the mesh's material)")
    group = build.add_mutually_exclusive_group()
    group.add_argument(
        "--scale", type=float, help="multiply file coordinates by this to get metres"
    )
    group.add_argument("--units", choices=["m", "cm", "mm"], help="units of the file's coordinates")
    build.add_argument(
        "--repair", action="store_true", help="fill small holes, drop degenerate faces"
    )
    build.add_argument("--spheres", type=int, default=500, help="target sphere count (default 500)")
    build.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    build.add_argument("--density", type=float, default=1060.0, help="kg/m^3 (default 1060)")
    build.add_argument("-o", "--output", required=True, help="organ file to write")
    build.add_argument("--report", help="also write the quality report as JSON here")
    build.add_argument("--sph", help="also export the spheres as a SOFA .sph file")
    build.add_argument("--obj", help="also export the surface as OBJ (+ MTL, PNG texture)")
    build.add_argument("--quiet", action="store_true", help="no progress bar and no table")

    inspect = sub.add_parser("inspect", help="print the quality table of a saved organ")
    inspect.add_argument("organ", help="organ file")
    inspect.add_argument("--json", action="store_true", help="print the report as JSON")

    export = sub.add_parser("export", help="export a saved organ for other tools")
    export.add_argument("organ", help="organ file")
    export.add_argument("--sph", help="SOFA .sph sphere file to write")
    export.add_argument("--obj", help="OBJ surface (+ MTL, PNG texture) to write")

    demo = sub.add_parser(
        "demo",
        help="the main job: a scripted dissection of the default organ on a table (pieces, cut "
        "organ, metrics.json, rendered frames)",
    )
    demo.add_argument("--out", default="out", help="output folder (default ./out)")
    demo.add_argument(
        "--spheres", type=int, default=500, help="target sphere count of the organ (default 500)"
    )
    demo.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    demo.add_argument("--quiet", action="store_true", help="no progress bars and no summary")

    run = sub.add_parser(
        "run", help="run a scenario file headless: metrics.csv, summary.json, final surface OBJ"
    )
    run.add_argument("scenario", help="scenario .toml file (docs/scenario.md)")
    run.add_argument("--out", required=True, help="output folder (created)")
    run.add_argument(
        "--frames", type=int, help="run this many frames instead of the scenario's duration"
    )
    run.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    view = sub.add_parser(
        "view",
        help="watch the simulation live in a polyscope window, or render one frame (--screenshot)",
    )
    view.add_argument(
        "organ", nargs="?", help=".organ file (omitted: the scenario's organ, or the built-in one)"
    )
    view.add_argument(
        "--scenario", help="scenario .toml: its set-up, and its keyframes drive the instruments"
    )
    view.add_argument(
        "--screenshot",
        metavar="PNG",
        help="simulate --frames frames headless, render one frame offscreen to this PNG, exit",
    )
    view.add_argument(
        "--frames",
        type=int,
        help="frames to simulate before the screenshot (default 30); live: close after this many",
    )
    view.add_argument(
        "--size", default="1280x720", help="window / image size WIDTHxHEIGHT (default 1280x720)"
    )
    view.add_argument("--spheres", action="store_true", help="show the spheres at their radii")
    view.add_argument("--links", action="store_true", help="show the links between the points")
    view.add_argument(
        "--sweeps", action="store_true", help="show the surfaces the scalpel has swept (W live)"
    )
    view.add_argument(
        "--no-surface", action="store_true", help="hide the surface (to see the spheres, links)"
    )
    view.add_argument(
        "--opacity", type=float, default=1.0, help="surface opacity, 0.1..1 (default 1)"
    )
    view.add_argument("--paused", action="store_true", help="live: start paused")
    return parser


def _cmd_build(args: argparse.Namespace) -> None:
    from metacut.model.builder import build_organ

    if args.default and args.mesh is not None:
        raise MetacutError(f"give either a mesh file or --default, not both (got {args.mesh}).")
    organ = build_organ(
        args.mesh,
        texture=args.texture,
        scale=args.scale,
        units=args.units,
        repair=args.repair,
        spheres=args.spheres,
        seed=args.seed,
        density=args.density,
        quiet=args.quiet,
    )
    _write_outputs(
        organ, args.output, report=args.report, sph=args.sph, obj=args.obj, quiet=args.quiet
    )


def _write_outputs(
    organ: Any, output: str, *, report: str | None, sph: str | None, obj: str | None, quiet: bool
) -> None:
    organ.save(output)
    written = [output]
    if report:
        Path(report).write_text(json.dumps(organ.report(), indent=2) + "\n")
        written.append(report)
    if sph:
        organ.export_sph(sph)
        written.append(sph)
    if obj:
        written.extend(str(p) for p in organ.export_obj(obj))
    if not quiet:
        for note in organ.surface.notes:
            print(f"note: {note}")
        for warning in organ.build.get("warnings", []):
            print(f"warning: {warning}")
        print(f"organ '{organ.surface.name}':")
        print(format_report(organ.report()))
        print("wrote " + ", ".join(written))


def _cmd_inspect(args: argparse.Namespace) -> None:
    from metacut.model.organ import load_organ

    report = load_organ(args.organ).report()
    print(json.dumps(report, indent=2) if args.json else format_report(report))


def _cmd_export(args: argparse.Namespace) -> None:
    from metacut.model.organ import load_organ

    if not (args.sph or args.obj):
        raise MetacutError("nothing to export: give --sph FILE and/or --obj FILE.")
    organ = load_organ(args.organ)
    if args.sph:
        organ.export_sph(args.sph)
        print(f"wrote {args.sph}")
    if args.obj:
        for path in organ.export_obj(args.obj):
            print(f"wrote {path}")


def _cmd_demo(args: argparse.Namespace) -> None:
    from metacut.demo import run_demo

    out = Path(args.out)
    metrics = run_demo(out, spheres=args.spheres, seed=args.seed, progress=not args.quiet)
    if args.quiet:
        return
    frames = metrics["frames"]
    before, after = metrics["before"], metrics["after"]
    finishes = ", ".join(f"{stroke['finish_s']:.3g} s" for stroke in metrics["strokes"])
    print(
        f"demo: {len(frames)} frames ({frames[-1]['time_s']:.3g} s simulated) in "
        f"{metrics['wall_time_s']:.3g} s; stroke finish {finishes or '-'}"
    )
    for index, piece in enumerate(metrics["pieces"]):
        role = "cut off" if index == metrics["cut_off_piece"] else "rest"
        place = "on the table" if piece["on_table"] else "off the table"
        print(f"  piece {index} ({role}): {piece['mass_kg']:.4g} kg, {place}")
    print(
        f"  mass {before['mass_kg']:.6g} -> {after['mass_kg']:.6g} kg, surface volume "
        f"{before['volume_m3']:.4g} -> {after['volume_m3']:.4g} m^3"
    )
    print(f"wrote {len(metrics['outputs'])} files to {out}: " + ", ".join(metrics["outputs"]))


def _cmd_run(args: argparse.Namespace) -> None:
    from metacut.scenario import load_scenario
    from metacut.scenario_run import run_scenario

    scenario = load_scenario(args.scenario)
    if args.frames is not None:
        if args.frames < 1:
            raise MetacutError(f"--frames must be a whole number >= 1, got {args.frames}.")
        scenario = scenario.with_frames(args.frames)
    result = run_scenario(scenario, args.out, progress=not args.quiet)
    if not args.quiet:
        summary = result.summary
        print(
            f"scenario {args.scenario}: {result.frames} frames, {summary['simulated_time_s']:.4g} s "
            f"simulated in {summary['wall_time_s']:.3g} s (median {summary['frame_ms_median']:.3g} "
            f"ms, p99 {summary['frame_ms_p99']:.3g} ms per frame)"
        )
        print(
            f"  final volume change {summary['final_volume_change_rel']:+.3%}, max displacement "
            f"{summary['final_max_displacement_m']:.4g} m"
        )
        written = [result.metrics_path, result.summary_path, *result.surface_paths]
        print("wrote " + ", ".join(str(path) for path in written))


VIEW_SCREENSHOT_FRAMES = 30
"""Frames ``metacut view --screenshot`` simulates before rendering, unless --frames says."""


def _cmd_view(args: argparse.Namespace) -> None:
    from metacut.viewer.viewer import play
    from metacut.viewer.viewer_null import ViewerNull
    from metacut.viewer.viewer_polyscope import (
        ViewerPolyscope,
        import_polyscope,
        init_backend,
        save_screenshot,
    )

    size = _window_size(args.size)
    if args.frames is not None and args.frames < 0:
        raise MetacutError(f"--frames must be a whole number >= 0, got {args.frames}.")
    if args.organ is not None and args.scenario is not None:
        raise MetacutError(
            f"give the organ either as ORGAN ({args.organ}) or in the scenario's organ key "
            f"({args.scenario}), not both."
        )
    if not 0.1 <= args.opacity <= 1.0:
        raise MetacutError(f"--opacity must be in 0.1..1, got {args.opacity}.")
    if args.screenshot is not None and Path(args.screenshot).suffix.lower() != ".png":
        raise MetacutError(f"--screenshot writes a PNG: name it NAME.png (got {args.screenshot}).")
    # Refuse early, before the organ is built, where no window or offscreen backend can be had.
    import_polyscope()
    init_backend(offscreen=args.screenshot is not None, window_size=size)
    sim, driver, grasper, scalpel = _view_simulation(args)
    if args.screenshot is not None:
        frames = VIEW_SCREENSHOT_FRAMES if args.frames is None else args.frames
        play(sim, ViewerNull(check=False), frames=frames, driver=driver)
        path = save_screenshot(
            sim,
            args.screenshot,
            window_size=size,
            show_surface=not args.no_surface,
            show_spheres=args.spheres,
            show_links=args.links,
            show_sweeps=args.sweeps,
            surface_opacity=args.opacity,
        )
        print(f"wrote {path} ({size[0]}x{size[1]} px, frame {sim.frame}, t = {sim.time:.3f} s)")
        return
    viewer = ViewerPolyscope(
        window_size=size,
        show_surface=not args.no_surface,
        show_spheres=args.spheres,
        show_links=args.links,
        show_sweeps=args.sweeps,
        surface_opacity=args.opacity,
        paused=args.paused,
        grasper=grasper,
        scalpel=scalpel,
    )
    play(sim, viewer, frames=args.frames, driver=driver)


def _window_size(text: str) -> tuple[int, int]:
    width, _, height = text.lower().partition("x")
    if not (width.isdigit() and height.isdigit()) or not (
        16 <= int(width) <= 16384 and 16 <= int(height) <= 16384
    ):
        raise MetacutError(
            f"--size must be WIDTHxHEIGHT in pixels, each 16..16384 (like 1280x720), got {text!r}."
        )
    return int(width), int(height)


def _view_simulation(args: argparse.Namespace) -> tuple[Any, Any, Any, Any]:
    """The simulation to view, the driver of its instruments (None: the mouse) and the grasper
    and scalpel the mouse drives (None: a scenario drives the instruments).

    Without a scenario the organ hangs from its highest tenth (as a liver from its ligaments)
    over a table at its lowest point, with a grasper 2 cm above it and a scalpel 3 cm to its
    right for the mouse.
    """
    from metacut.model.organ import load_organ
    from metacut.simulation import Simulation

    if args.scenario is not None:
        from metacut.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        sim, driver = _scenario_simulation(scenario)
        if sim.tools:
            return sim, driver, None, None
        return sim, driver, sim.add_grasper(jaw_radius=0.01), sim.add_scalpel()
    if args.organ is None:
        import metacut

        organ = metacut.default_organ(quiet=True)
    else:
        organ = load_organ(args.organ)
    sim = Simulation(organ)
    _hang_from_top(sim)
    rest = sim.model.point_rest_positions
    low, high = rest.min(axis=0), rest.max(axis=0)
    sim.set_table(float(low[1]) - 0.001)
    above = [0.5 * (low[0] + high[0]), high[1] + 0.02, 0.5 * (low[2] + high[2])]
    grasper = sim.add_grasper(jaw_radius=0.01, position=above)
    beside = [high[0] + 0.03, 0.5 * (low[1] + high[1]), 0.5 * (low[2] + high[2])]
    return sim, None, grasper, sim.add_scalpel(position=beside)


def _hang_from_top(sim: Any) -> None:
    """Pin the material in the middle half (x, z) of the organ's highest tenth."""
    from metacut.geometry.regions import Box

    rest = sim.model.point_rest_positions
    low, high = rest.min(axis=0), rest.max(axis=0)
    centre, half = 0.5 * (low + high), 0.25 * (high - low)
    lower = [centre[0] - half[0], high[1] - 0.1 * (high[1] - low[1]), centre[2] - half[2]]
    upper = [centre[0] + half[0], high[1], centre[2] + half[2]]
    try:
        sim.pin(region=Box(lower, upper))
    except MetacutError:  # nothing in the middle: the whole top tenth
        sim.pin(region=Box([low[0], lower[1], low[2]], high))


def _scenario_simulation(scenario: Any) -> tuple[Any, Any]:
    """The scenario's simulation with its instruments, and the driver that sets them from the
    keyframes before each step (at ``sim.frame``, so a reset replays the scenario)."""
    from metacut.scenario_run import scenario_driver, scenario_simulation

    sim = scenario_simulation(scenario)
    return sim, scenario_driver(scenario, sim)


COMMANDS = {
    "build": _cmd_build,
    "inspect": _cmd_inspect,
    "export": _cmd_export,
    "demo": _cmd_demo,
    "run": _cmd_run,
    "view": _cmd_view,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 for a user error with its message)."""
    args = _parser().parse_args(argv)
    try:
        COMMANDS[args.command](args)
    except MetacutError as error:
        print(f"metacut: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"metacut: error: {error.filename or ''}: {error.strerror or error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
