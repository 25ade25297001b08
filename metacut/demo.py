"""``metacut demo``: a scripted dissection of the default organ on a table.

The script, in simulated time after the organ has settled on the table for ``SETTLE_S``:

1. a grasper comes down onto the thin left lobe, closes on it and lifts it ``LIFT_M``;
2. a scalpel, pressed with its tip under the organ, sweeps through the lobe along -z in the
   plane ``x = CUT_X`` and lifts (the stroke's finish makes the cut organ: two pieces);
3. the grasper lets go and the cut-off lobe falls onto the table and comes to rest.

The instruments follow keyframes (:class:`metacut.scenario.InstrumentSpec`) driven as in a
scenario (:class:`metacut.scenario_run.ScenarioDriver`); the grasp point is the settled lobe's
sphere centre nearest ``LOBE_XZ``.

Files written to the output folder:

- ``piece_K.obj`` + ``.mtl`` + ``.png`` (+ ``piece_K_cut.png``): each piece's surface, largest
  first (:func:`metacut.io.export.write_piece_obj`); a piece the simulation gives no surface of
  its own is listed in the metrics without files;
- ``cut.organ``: the cut organ (``metacut.load_organ`` reads it);
- ``frame_1_uncut.png`` ... ``frame_4_fallen.png``: frames rendered offscreen as ``metacut view
  --screenshot`` does, where a renderer can be had;
- ``metrics.json``, written last: per frame its wall time, stage timings and counts; per stroke
  its finish time; mass and volume before and after; each piece; the events.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from metacut.io.export import write_piece_obj
from metacut.io.organ_file import open_atomic
from metacut.io.surface_mesh import CUT_FACE
from metacut.scenario import InstrumentKind, InstrumentSpec, Keyframe, Scenario, TableSpec
from metacut.scenario_run import ScenarioDriver
from metacut.version import __version__

METRICS_FILE = "metrics.json"
CUT_ORGAN_FILE = "cut.organ"

FRAME_DT = 1.0 / 60.0
"""s per frame (the Simulation's default)."""

SETTLE_S = 1.0
"""s the organ rests on the table before the script starts (its free left lobe sags onto it)."""

LOBE_XZ = (-0.068, 0.015)
"""(x, z) m of the grasp on the left lobe of the default organ (docs/conventions.md frame)."""

JAW_RADIUS = 0.02
"""m, the grasper's reach."""

LIFT_M = 0.06
"""m the grasper lifts the lobe."""

CUT_X = -0.04
"""m, the plane ``x = CUT_X`` the blade sweeps in: the lobe's root."""

BLADE_LENGTH = 0.15
"""m, from the tip (under the table) to above the lifted lobe."""

BLADE_BELOW_TABLE = 0.02
"""m the blade's tip runs under the table, so that it cuts the lobe through to its bottom."""

SWEEP_Z = (0.10, -0.09)
"""m, the blade's start and end z: in front of and behind the organ, edge (-z) first."""

APPROACH_M = 0.03
"""m above the grasp point the grasper waits while the organ settles."""

# The script, s after SETTLE_S.
GRASP_S = 0.3  # jaws close (reached the lobe at 0.25 s)
LIFTED_S = 0.8
PRESS_S = 0.9
SWEPT_S = 1.9
LIFT_BLADE_S = 2.0
RELEASE_S = 2.2
END_S = 3.2

SHOTS = (("uncut", 0.0), ("lifted", 0.85), ("cutting", 1.4), ("fallen", END_S))
"""The rendered frames: name and s after SETTLE_S (``frame_K_NAME.png``, K from 1)."""

RENDER_SIZE = (1280, 720)
"""Pixels (width, height) of the rendered frames."""

RENDER_VIEW = (-0.8, 0.6, 0.7)
"""From the organ toward the camera: from the front left and above, facing the cut-off lobe."""


def run_demo(out: Path, *, spheres: int = 500, seed: int = 0, progress: bool = True) -> dict:
    """Run the scripted dissection (module docstring) and write its files to ``out``.

    Args:
        out: output folder (created; files of an earlier run are replaced).
        spheres: target sphere count of the default organ.
        seed: its random seed.
        progress: progress bars (tqdm, on stderr) and a line where no renderer can be had.

    Returns:
        The content of ``metrics.json``.

    Raises:
        BuildError: the organ cannot be built with these settings.
        SimulationError: a step or the cut's finish failed.
        MetacutError: a file cannot be written.
    """
    import metacut
    from metacut.simulation import Simulation

    started = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / METRICS_FILE).unlink(missing_ok=True)  # never leave an earlier run's metrics behind
    renderer = _Renderer(out, progress=progress)
    organ = metacut.default_organ(spheres=spheres, seed=seed, quiet=not progress)
    sim = Simulation(organ, frame_dt=FRAME_DT)
    rest = sim.model.point_rest_positions
    table = float((rest[:, 1] - sim.model.point_radii).min())  # the lowest point touches it
    sim.set_table(table)
    above = (LOBE_XZ[0], float(rest[:, 1].max()) + APPROACH_M, LOBE_XZ[1])
    grasper = sim.add_grasper(jaw_radius=JAW_RADIUS, position=above)
    blade_start = (CUT_X, table - BLADE_BELOW_TABLE, SWEEP_Z[0])
    scalpel = sim.add_scalpel(length=BLADE_LENGTH, position=blade_start)
    before = _totals(sim.pieces())
    settle = round(SETTLE_S / FRAME_DT)
    shots = {settle + round(at / FRAME_DT): (k, name) for k, (name, at) in enumerate(SHOTS, 1)}
    frames: list[dict[str, Any]] = []
    driver: ScenarioDriver | None = None
    release: dict[str, Any] = {}
    for _ in _frame_range(settle + round(END_S / FRAME_DT), progress=progress):
        if sim.frame in shots:
            renderer.shot(sim, *shots[sim.frame])
        if sim.frame == settle:
            driver = ScenarioDriver(_script(sim, table, above, blade_start), [grasper, scalpel])
        frame_started = time.perf_counter()
        held = grasper.grasped_points
        if driver is not None:
            driver(sim)
        if held.size and not grasper.is_closed:  # let go: where each piece was, which was held
            release = _release(sim, held)
        sim.step()
        frames.append(
            _frame_row(sim, grasper, scalpel, 1e3 * (time.perf_counter() - frame_started))
        )
    if sim.frame in shots:
        renderer.shot(sim, *shots[sim.frame])
    pieces = sim.pieces()
    piece_rows = [
        _export_piece(out, k, piece, sim, release, table) for k, piece in enumerate(pieces)
    ]
    sim.organ.save(out / CUT_ORGAN_FILE)
    assert driver is not None  # the script ran
    metrics = {
        "metacut_version": __version__,
        "organ": {
            "name": organ.surface.name,
            "spheres": organ.sphere_count,
            "seed": seed,
            "mass_kg": float(sim.model.point_masses.sum()),
        },
        "table_height_m": table,
        "frame_dt_s": FRAME_DT,
        "frames": frames,
        "strokes": _strokes(sim, driver),
        "events": driver.events,
        "warnings": driver.warnings,
        "before": before,
        "after": _totals(pieces),
        "pieces": piece_rows,
        "cut_off_piece": _cut_off(piece_rows),
        "renderer": renderer.backend,
        "renderer_error": renderer.error,
        "wall_time_s": time.perf_counter() - started,
        "outputs": sorted(
            [
                *(name for row in piece_rows for name in row["files"]),
                CUT_ORGAN_FILE,
                *renderer.files,
                METRICS_FILE,
            ]
        ),
    }
    with open_atomic(out / METRICS_FILE) as stream:
        stream.write((json.dumps(metrics, indent=1, allow_nan=False) + "\n").encode("utf-8"))
    return metrics


def _script(
    sim: Any, table: float, above: tuple[float, float, float], blade: tuple[float, float, float]
) -> Scenario:
    """The keyframes from now (``sim.time``): the grasp point is the lobe's settled sphere
    centre nearest ``LOBE_XZ``."""
    t0 = sim.time
    centres = sim.sphere_centers()
    nearest = np.argmin(np.hypot(centres[:, 0] - LOBE_XZ[0], centres[:, 2] - LOBE_XZ[1]))
    grasp = tuple(float(c) for c in centres[nearest])
    lifted = (grasp[0], grasp[1] + LIFT_M, grasp[2])
    swept = (blade[0], blade[1], SWEEP_Z[1])
    grasper = InstrumentSpec(
        name="grasper",
        kind=InstrumentKind.GRASPER,
        jaw_radius=JAW_RADIUS,
        keyframes=(
            Keyframe(t0, above),
            Keyframe(t0 + GRASP_S - 0.05, grasp),
            Keyframe(t0 + GRASP_S, grasp, closed=True),
            Keyframe(t0 + LIFTED_S, lifted),
            Keyframe(t0 + RELEASE_S, lifted, closed=False),
        ),
    )
    scalpel = InstrumentSpec(
        name="scalpel",
        kind=InstrumentKind.SCALPEL,
        length=BLADE_LENGTH,
        keyframes=(
            Keyframe(t0 + PRESS_S, blade, closed=True),
            Keyframe(t0 + SWEPT_S, swept),
            Keyframe(t0 + LIFT_BLADE_S, swept, closed=False),
        ),
    )
    return Scenario(
        source="metacut demo",
        organ_path=None,
        frames=round((t0 + END_S) / FRAME_DT),
        name="demo",
        table=TableSpec(table),
        instruments=(grasper, scalpel),
    )


def _frame_range(frames: int, *, progress: bool) -> Any:
    from tqdm import tqdm

    return tqdm(range(frames), desc="demo", unit="frame", disable=not progress, leave=False)


def _frame_row(sim: Any, grasper: Any, scalpel: Any, frame_ms: float) -> dict[str, Any]:
    """One frame's metrics: its wall time and each stage's (ms), and what there is."""
    materials = sim.surface_face_materials()
    return {
        "frame": sim.frame,
        "time_s": sim.time,
        "frame_ms": frame_ms,
        "stage_ms": dict(sim.timers),
        "spheres": int(sim.model.sphere_centre_points.shape[0]),
        "points": int(sim.model.point_count),
        "surface_vertices": int(sim.surface_vertices().shape[0]),
        "surface_faces": int(materials.shape[0]),
        "cut_faces": int(np.count_nonzero(materials == CUT_FACE)),
        "grasped_points": int(grasper.grasped_points.shape[0]),
        "blade_pressed": bool(scalpel.is_pressed),
        "strokes_finished": len(sim.stroke_seconds) - int(sim.finishing),
    }


def _release(sim: Any, held: np.ndarray) -> dict[str, Any]:
    """Each piece's centre of mass (m) when the grasper opened, and how many of its points
    the jaws held (after the cut they hold what lies between them, of either piece)."""
    pieces = sim.pieces()
    return {
        "centres": [_centre_of_mass(sim, piece) for piece in pieces],
        "held": [int(np.isin(piece.points, held).sum()) for piece in pieces],
    }


def _centre_of_mass(sim: Any, piece: Any) -> list[float]:
    masses = sim.model.point_masses[piece.points]
    positions = sim.state.point_positions[piece.points]
    return (masses @ positions / masses.sum()).tolist()


def _export_piece(
    out: Path, index: int, piece: Any, sim: Any, release: dict[str, Any], table: float
) -> dict[str, Any]:
    """Write piece ``index``'s surface (where it has one) and return its metrics."""
    points = piece.points
    lowest = sim.state.point_positions[points, 1] - sim.model.point_radii[points]
    surface = piece.surface
    files = [] if surface is None else write_piece_obj(surface, out / f"piece_{index}.obj")
    released = index < len(release.get("held", ()))
    return {
        "mass_kg": piece.mass,
        "rest_volume_m3": piece.rest_volume,
        "surface_volume_m3": None if surface is None else surface.volume(),
        "spheres": int(piece.spheres.shape[0]),
        "surface_vertices": 0 if surface is None else int(surface.vertices.shape[0]),
        "surface_faces": 0 if surface is None else int(surface.faces.shape[0]),
        "cut_faces": 0
        if surface is None
        else int(np.count_nonzero(surface.face_materials == CUT_FACE)),
        "centre_of_mass_m": _centre_of_mass(sim, piece),
        "centre_of_mass_at_release_m": release["centres"][index] if released else None,
        "grasped_points_at_release": release["held"][index] if released else 0,
        "lowest_point_m": float(lowest.min()),
        "lowest_vertex_m": None if surface is None else float(surface.vertices[:, 1].min()),
        "on_table": bool(lowest.min() - table < 1e-3),
        "files": [path.name for path in files],
    }


def _cut_off(pieces: list[dict[str, Any]]) -> int | None:
    """The piece the grasper held most of when it let go (None: it held nothing)."""
    held = [piece["grasped_points_at_release"] for piece in pieces]
    return int(np.argmax(held)) if any(held) else None


def _totals(pieces: list[Any]) -> dict[str, Any]:
    """Mass (kg, the pieces'), volume (m^3, their surfaces') and rest volume (m^3)."""
    surfaces = [piece.surface for piece in pieces if piece.surface is not None]
    return {
        "pieces": len(pieces),
        "mass_kg": float(sum(piece.mass for piece in pieces)),
        "volume_m3": float(sum(surface.volume() for surface in surfaces)),
        "rest_volume_m3": float(sum(piece.rest_volume for piece in pieces)),
        "pieces_without_surface": len(pieces) - len(surfaces),
    }


def _strokes(sim: Any, driver: ScenarioDriver) -> list[dict[str, Any]]:
    """Per stroke: when it was pressed and lifted (s), its finish's wall time (s), its nodes."""
    press = [e["time_s"] for e in driver.events if e["action"] == "press"]
    lift = [e["time_s"] for e in driver.events if e["action"] == "lift"]
    return [
        {"pressed_s": p, "lifted_s": q, "finish_s": seconds, "peak_nodes": nodes}
        for p, q, seconds, nodes in zip(
            press, lift, sim.stroke_seconds, sim.stroke_peak_nodes, strict=False
        )
    ]


class _Renderer:
    """Offscreen frames through the polyscope viewer; where none can be had, says so once and
    renders nothing."""

    def __init__(self, out: Path, *, progress: bool) -> None:
        from metacut.viewer.viewer import ViewerError

        self.out = out
        self.progress = progress
        self.files: list[str] = []
        self.error: str | None = None
        self.backend: str | None = None
        try:
            from metacut.viewer.viewer_polyscope import init_backend

            self.backend = init_backend(offscreen=True, window_size=RENDER_SIZE)
        except ViewerError as error:
            self._fail(error)

    def shot(self, sim: Any, index: int, name: str) -> None:
        if self.backend is None:
            return
        from metacut.viewer.viewer import ViewerError
        from metacut.viewer.viewer_polyscope import save_screenshot

        path = self.out / f"frame_{index}_{name}.png"
        try:
            save_screenshot(sim, path, window_size=RENDER_SIZE, view_direction=RENDER_VIEW)
        except ViewerError as error:
            self._fail(error)
            return
        self.files.append(path.name)

    def _fail(self, error: Exception) -> None:
        self.backend, self.error = None, str(error)
        if self.progress:
            print(f"metacut demo: no renderer, the frames are not drawn ({error})")
