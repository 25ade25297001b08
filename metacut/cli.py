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

    demo = sub.add_parser("demo", help="the main job: build the default organ and write its files")
    demo.add_argument("--out", default="out", help="output folder (default ./out)")
    demo.add_argument("--spheres", type=int, default=500)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--quiet", action="store_true")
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
    from metacut.model.builder import build_organ

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    organ = build_organ(None, spheres=args.spheres, seed=args.seed, quiet=args.quiet)
    _write_outputs(
        organ,
        str(out / "default.organ"),
        report=str(out / "report.json"),
        sph=str(out / "default.sph"),
        obj=str(out / "default.obj"),
        quiet=args.quiet,
    )


COMMANDS = {"build": _cmd_build, "inspect": _cmd_inspect, "export": _cmd_export, "demo": _cmd_demo}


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
