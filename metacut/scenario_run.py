"""Run a scenario headless: drive the instruments from their keyframes, step, record metrics.

:func:`scenario_simulation` sets a scenario's Simulation up and :func:`scenario_driver` moves
its instruments before each step (a viewer uses the two); :func:`run_scenario` runs it to the
end and writes the files below.

Files written to the output folder:

- ``metrics.csv``: one row per frame (:data:`METRIC_COLUMNS`, then per instrument its force on
  the tool in N and, for graspers, whether the jaws are closed, then the frame's wall time and
  each stage's from ``Simulation.timers``, ms);
- ``summary.json``: the scenario echo, frame counts, frame-time median and p99, final volume
  change, final maximum displacement, wall time, status and error (written last);
- ``surface.obj`` + ``surface.mtl`` + ``surface.png``: the final skinned surface with the
  organ's UVs and texture.

Every file appears whole: metrics stream into a hidden part file renamed at the end, the rest
are written atomically. If a step raises :class:`~metacut.errors.SimulationError`, the frames
before it, the last good surface and a summary with the error are still written, then the error
is raised again with the output folder in its message.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from metacut.errors import ScenarioError, SimulationError
from metacut.io.export import write_surface_obj
from metacut.io.organ_file import open_atomic
from metacut.scenario import InstrumentKind, InstrumentSpec, Scenario
from metacut.version import __version__

METRICS_FILE = "metrics.csv"
SUMMARY_FILE = "summary.json"
SURFACE_FILE = "surface.obj"

METRIC_COLUMNS = (
    "frame",
    "time_s",
    "kinetic_energy_J",
    "surface_volume_m3",
    "volume_change_rel",
    "max_displacement_m",
    "load_work_J",
)
"""The first columns of ``metrics.csv``: frame number (from 1), simulated time at the end of
the frame, kinetic energy, enclosed volume of the skinned surface, its change relative to rest,
the largest distance of a surface vertex from its rest position, the work the loads have done
so far."""


@dataclasses.dataclass(frozen=True)
class RunResult:
    """What :func:`run_scenario` wrote.

    Attributes:
        out_dir: the output folder.
        frames: frames completed.
        metrics_path: ``metrics.csv``.
        summary_path: ``summary.json``.
        surface_paths: the OBJ, MTL and (textured organs) PNG of the final surface.
        summary: the content of ``summary.json``.
    """

    out_dir: Path
    frames: int
    metrics_path: Path
    summary_path: Path
    surface_paths: tuple[Path, ...]
    summary: dict[str, Any]


def run_scenario(scenario: Scenario, out_dir: str | Path, *, progress: bool = True) -> RunResult:
    """Simulate ``scenario`` for ``scenario.frames`` frames and write the outputs.

    Each frame at time ``t = k * frame_dt`` (k from 0): every grasper whose keyframe action
    time has passed closes or opens, every instrument is sent to its keyframe pose at
    ``t + frame_dt`` (the pose it reaches at the end of the step), and the simulation steps.

    Args:
        scenario: a loaded scenario (:func:`metacut.scenario.load_scenario`).
        out_dir: folder for the outputs (created; files of an earlier run are replaced).
        progress: show a progress bar (tqdm, on stderr) for runs longer than a second.

    Returns:
        The files written and the summary.

    Raises:
        OrganFileError: the scenario's organ file cannot be read.
        ScenarioError: a pin or load region holds no material of the organ.
        SimulationError: the simulation refused the set-up, or a step failed; for a failed
            step the outputs up to it are written first.
    """
    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / SUMMARY_FILE).unlink(missing_ok=True)  # never leave an earlier run's summary behind
    sim = scenario_simulation(scenario, progress=progress)
    driver = scenario_driver(scenario, sim)
    rest_vertices = np.array(sim.surface_vertices(), dtype=np.float64)
    rest_volume = float(sim.surface_volume())
    recorder = _Recorder(out / METRICS_FILE, scenario.instruments, scenario.loads)
    error: BaseException | None = None
    try:
        for _ in _frame_range(scenario, progress=progress):
            frame_started = time.perf_counter()
            driver(sim)
            sim.step()
            frame_ms = 1e3 * (time.perf_counter() - frame_started)
            recorder.add(sim, driver, rest_vertices, rest_volume, frame_ms)
    except (SimulationError, KeyboardInterrupt) as exc:
        error = exc
    finally:
        recorder.close()
    surface_paths = _write_surface(out / SURFACE_FILE, sim)
    summary = _summary(
        scenario,
        sim.organ,
        recorder,
        driver,
        rest_volume=rest_volume,
        wall_s=time.perf_counter() - started,
        error=error,
        outputs=[recorder.path, out / SUMMARY_FILE, *surface_paths],
    )
    summary_path = out / SUMMARY_FILE
    with open_atomic(summary_path) as stream:
        stream.write((json.dumps(summary, indent=2, allow_nan=False) + "\n").encode("utf-8"))
    if isinstance(error, SimulationError):
        raise SimulationError(
            f"{error} (the {recorder.frames} frames before it are in {recorder.path}, the error "
            f"in {summary_path})"
        ) from error
    if error is not None:
        raise error
    return RunResult(
        out_dir=out,
        frames=recorder.frames,
        metrics_path=recorder.path,
        summary_path=summary_path,
        surface_paths=tuple(surface_paths),
        summary=summary,
    )


def scenario_simulation(scenario: Scenario, *, progress: bool = False) -> Any:
    """The scenario's Simulation: organ, material, solver, gravity, pins, loads (as
    ``sim.loads[0:m]`` in file order, at their force at time 0), table, and its instruments as
    ``sim.tools[0:n]`` in file order, each at its first keyframe, jaws open.

    Args:
        scenario: a loaded scenario.
        progress: show the default organ's build progress.

    Raises:
        OrganFileError: the organ file cannot be read.
        ScenarioError: a pin or load region holds no material of the organ.
        SimulationError: the simulation refuses a setting.
    """
    sim = _simulation(scenario, _organ(scenario, progress=progress))
    for index, pin in enumerate(scenario.pins):
        try:
            sim.pin(region=pin.region.region(), compliance=pin.compliance)
        except SimulationError as error:
            raise ScenarioError(
                f"{scenario.where(('pins', index))}: {error}; move or enlarge the region"
            ) from None
    for index, load in enumerate(scenario.loads):
        try:
            sim.add_load(region=load.region.region(), force=load.force_at(0.0))
        except SimulationError as error:
            raise ScenarioError(
                f"{scenario.where(('loads', index))}: {error}; move or enlarge the region"
            ) from None
    if scenario.table is not None:
        sim.set_table(scenario.table.height, friction=scenario.table.friction)
    for spec in scenario.instruments:
        start = spec.position_at(0.0)
        if spec.kind is InstrumentKind.GRASPER:
            tool = sim.add_grasper(jaw_radius=spec.jaw_radius, position=start)
        elif spec.kind is InstrumentKind.SCALPEL:
            tool = sim.add_scalpel(length=spec.length, position=start)
        else:
            tool = sim.add_probe(
                radius=spec.radius, length=spec.length, friction=spec.friction, position=start
            )
        _move(tool, spec, 0.0)
    return sim


def scenario_driver(scenario: Scenario, sim: Any) -> ScenarioDriver:
    """The keyframe driver of ``sim`` (made by :func:`scenario_simulation`): call it with the
    simulation just before each ``sim.step()``."""
    return ScenarioDriver(
        scenario, sim.tools[: len(scenario.instruments)], sim.loads[: len(scenario.loads)]
    )


class ScenarioDriver:
    """Sets the instruments and loads for the coming frame from their keyframes.

    Called with the simulation before each step, at frame ``k = sim.frame`` (so a
    ``sim.reset()`` replays the scenario from its start): every grasper takes the jaw state of
    its keyframes at ``t = k * frame_dt`` (closing or opening if it differs), then every tool
    is sent to its pose at ``t + frame_dt``, the pose the solver moves it to during the step,
    and every load takes its force at the frame's middle, ``t + frame_dt / 2`` (held over the
    frame: the impulse of a force ramp is then exact).

    Attributes:
        scenario: the scenario.
        tools: the simulation's tools, one per instrument in scenario order.
        loads: the simulation's loads, one per scenario load in order.
        events: one dict per jaw action: ``instrument``, ``time_s``, ``action`` and, for a
            close, ``points`` (material points captured).
        warnings: sentences about actions that did nothing (a grasper closing on no material).
    """

    def __init__(self, scenario: Scenario, tools: Sequence[Any], loads: Sequence[Any] = ()) -> None:
        if len(tools) != len(scenario.instruments) or len(loads) != len(scenario.loads):
            raise SimulationError(
                f"the scenario has {len(scenario.instruments)} instruments and "
                f"{len(scenario.loads)} loads but the simulation {len(tools)} tools and "
                f"{len(loads)} loads; build it with scenario_simulation"
            )
        self.scenario = scenario
        self.tools = list(tools)
        self.loads = list(loads)
        self.events: list[dict[str, Any]] = []
        self.warnings: list[str] = []

    @property
    def closed(self) -> list[bool]:
        """Each instrument's jaw state (False for probes)."""
        return [bool(getattr(tool, "is_closed", False)) for tool in self.tools]

    def __call__(self, sim: Any) -> None:
        dt = self.scenario.solver.frame_dt
        now, after = sim.frame * dt, (sim.frame + 1) * dt
        for spec, tool in zip(self.scenario.instruments, self.tools, strict=True):
            if spec.kind is InstrumentKind.GRASPER and spec.closed_at(now) != tool.is_closed:
                self._act(spec, tool, now=now)
            _move(tool, spec, after)
            if spec.kind is InstrumentKind.SCALPEL and spec.closed_at(now) != tool.is_pressed:
                self._cut(spec, tool, now=now)
        for spec, load in zip(self.scenario.loads, self.loads, strict=True):
            force = spec.force_at(0.5 * (now + after))
            if not np.array_equal(force, load.force):
                load.force = force

    def _cut(self, spec: InstrumentSpec, tool: Any, *, now: float) -> None:
        """Press or lift a scalpel (a lift finishes the stroke: the cut organ)."""
        event: dict[str, Any] = {"instrument": spec.name, "time_s": now}
        if tool.is_pressed:
            tool.lift()
            self.events.append({**event, "action": "lift"})
        else:
            tool.press()
            self.events.append({**event, "action": "press"})

    def _act(self, spec: InstrumentSpec, tool: Any, *, now: float) -> None:
        event: dict[str, Any] = {"instrument": spec.name, "time_s": now}
        if tool.is_closed:
            tool.open()
            self.events.append({**event, "action": "open"})
            return
        captured = tool.close()
        self.events.append({**event, "action": "close", "points": captured})
        if captured == 0:
            self.warnings.append(
                f"grasper {spec.name!r} closed at t = {now:.4g} s at "
                f"{np.round(spec.position_at(now), 4).tolist()} m with no material between its "
                "jaws; move that keyframe onto the organ or enlarge jaw_radius"
            )


def _organ(scenario: Scenario, *, progress: bool) -> Any:
    import metacut

    if scenario.organ_path is None:
        return metacut.default_organ(quiet=not progress)
    return metacut.load_organ(scenario.organ_path)


def _simulation(scenario: Scenario, organ: Any) -> Any:
    """The Simulation with the scenario's material, solver settings and gravity."""
    from metacut.simulation import Simulation

    solver = scenario.solver
    return Simulation(
        organ,
        material=scenario.material,
        gravity=scenario.gravity,
        frame_dt=solver.frame_dt,
        substeps=solver.substeps,
        iterations=solver.iterations,
        volume_preservation=solver.volume_preservation,
    )


def _move(tool: Any, spec: InstrumentSpec, at: float) -> None:
    rotation = spec.rotation_at(at)
    if rotation is None:
        tool.move_to(spec.position_at(at))
    else:
        tool.move_to(spec.position_at(at), rotation=rotation)


def _frame_range(scenario: Scenario, *, progress: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        range(scenario.frames),
        desc=scenario.name or Path(scenario.source).stem,
        unit="frame",
        disable=not progress,
        delay=1.0,  # only runs longer than a second show a bar
        leave=False,
    )


class _Recorder:
    """Streams metrics rows into a hidden part file; ``close`` renames it to ``path``."""

    def __init__(
        self, path: Path, instruments: Sequence[InstrumentSpec], loads: Sequence[Any]
    ) -> None:
        self.path = path
        self.load_names = [spec.name for spec in loads]
        self.part = path.with_name(f".{path.name}.part")
        self.instruments = instruments
        self.stream: IO[str] = open(self.part, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self.writer: Any = None  # a csv writer once the header is known
        self.stages: list[str] = []
        self.frames = 0
        self.frame_ms: list[float] = []
        self.stage_ms: dict[str, list[float]] = {}
        self.last: dict[str, float] = {}
        self.peak_force: dict[str, float] = {spec.name: 0.0 for spec in instruments}

    def columns(self) -> list[str]:
        names = list(METRIC_COLUMNS)
        for spec in self.instruments:
            names += [f"{spec.name}_force_{axis}_N" for axis in "xyz"] + [f"{spec.name}_force_N"]
            if spec.kind is InstrumentKind.GRASPER:
                names.append(f"{spec.name}_closed")
        for name in self.load_names:
            names += [f"{name}_force_{axis}_N" for axis in "xyz"]
        return [*names, "frame_ms", *(f"{stage}_ms" for stage in self.stages)]

    def add(
        self,
        sim: Any,
        driver: ScenarioDriver,
        rest_vertices: np.ndarray,
        rest_volume: float,
        frame_ms: float,
    ) -> None:
        timers = dict(sim.timers)
        if self.writer is None:
            self.stages = list(timers)
            self.writer = csv.writer(self.stream)
            self.writer.writerow(self.columns())
        vertices = np.asarray(sim.surface_vertices(), dtype=np.float64)
        volume = float(sim.surface_volume())
        row: dict[str, float] = {
            "frame": self.frames + 1,
            "time_s": float(sim.time),
            "kinetic_energy_J": float(sim.kinetic_energy()),
            "surface_volume_m3": volume,
            "volume_change_rel": volume / rest_volume - 1.0,
            "max_displacement_m": float(np.linalg.norm(vertices - rest_vertices, axis=1).max()),
            "load_work_J": float(sim.load_work),
        }
        for spec, tool, jaws_closed in zip(
            self.instruments, driver.tools, driver.closed, strict=True
        ):
            force = np.asarray(tool.force, dtype=np.float64)
            magnitude = float(np.linalg.norm(force))
            for axis, component in zip("xyz", force, strict=True):
                row[f"{spec.name}_force_{axis}_N"] = float(component)
            row[f"{spec.name}_force_N"] = magnitude
            self.peak_force[spec.name] = max(self.peak_force[spec.name], magnitude)
            if spec.kind is InstrumentKind.GRASPER:
                row[f"{spec.name}_closed"] = int(jaws_closed)
        for name, load in zip(self.load_names, driver.loads, strict=True):
            for axis, component in zip("xyz", load.force, strict=True):
                row[f"{name}_force_{axis}_N"] = float(component)
        row["frame_ms"] = frame_ms
        for stage in self.stages:
            row[f"{stage}_ms"] = float(timers.get(stage, math.nan))
            self.stage_ms.setdefault(stage, []).append(row[f"{stage}_ms"])
        self.writer.writerow([_csv_number(row[name]) for name in self.columns()])
        self.stream.flush()
        self.frames += 1
        self.frame_ms.append(frame_ms)
        self.last = row

    def close(self) -> None:
        if self.writer is None:  # not one frame: the header alone
            csv.writer(self.stream).writerow(self.columns())
        self.stream.close()
        os.replace(self.part, self.path)


def _csv_number(value: float) -> str:
    return str(value) if isinstance(value, int) else repr(float(value))


def _write_surface(path: Path, sim: Any) -> list[Path]:
    """The organ's surface (faces, UVs, texture) at the simulation's current vertices."""
    vertices = np.ascontiguousarray(sim.surface_vertices(), dtype=np.float64)
    return write_surface_obj(path, dataclasses.replace(sim.organ.surface, vertices=vertices))


def _summary(
    scenario: Scenario,
    organ: Any,
    recorder: _Recorder,
    driver: ScenarioDriver,
    *,
    rest_volume: float,
    wall_s: float,
    error: BaseException | None,
    outputs: Sequence[Path],
) -> dict[str, Any]:
    last = recorder.last
    if error is None:
        status = "completed"
    elif isinstance(error, KeyboardInterrupt):
        status = "interrupted"
    else:
        status = "failed"
    summary = {
        "status": status,
        "error": None if error is None else (str(error) or type(error).__name__),
        "scenario": scenario.to_dict(),
        "organ": {
            "name": organ.surface.name,
            "spheres": organ.sphere_count,
            "surface_vertices": organ.surface.vertex_count,
            "bbox_diagonal_m": organ.surface.bbox_diagonal(),
        },
        "frames_requested": scenario.frames,
        "frames": recorder.frames,
        "simulated_time_s": last.get("time_s", 0.0),
        "frame_ms_median": _percentile(recorder.frame_ms, 50),
        "frame_ms_p99": _percentile(recorder.frame_ms, 99),
        "stage_ms_median": {
            stage: _percentile(values, 50) for stage, values in recorder.stage_ms.items()
        },
        "rest_volume_m3": rest_volume,
        "final_volume_m3": last.get("surface_volume_m3"),
        "final_volume_change_rel": last.get("volume_change_rel"),
        "final_max_displacement_m": last.get("max_displacement_m"),
        "final_kinetic_energy_J": last.get("kinetic_energy_J"),
        "final_load_work_J": last.get("load_work_J"),
        "final_instrument_forces_N": {
            spec.name: [last[f"{spec.name}_force_{a}_N"] for a in "xyz"] if last else None
            for spec in scenario.instruments
        },
        "peak_instrument_force_N": recorder.peak_force,
        "events": driver.events,
        "warnings": driver.warnings,
        "wall_time_s": wall_s,
        "outputs": [path.name for path in outputs],
        "metacut_version": __version__,
    }
    return _finite_or_none(summary)


def _percentile(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def _finite_or_none(value: Any) -> Any:
    """JSON has no NaN or infinity: such numbers become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite_or_none(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(item) for item in value]
    return value
