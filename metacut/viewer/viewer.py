"""The viewer interface: something that shows a running Simulation and writes only its Control.

A viewer is told when a run begins (:meth:`ViewerBase.begin`), shown the simulation after every
frame (:meth:`ViewerBase.update`) and told when the run ends (:meth:`ViewerBase.end`). Between
frames :func:`play` asks it what the user wants (:meth:`ViewerBase.requests`: step, reset) and
whether to go on (:meth:`ViewerBase.is_running`). A viewer never advances the simulation
itself; the one thing it may change is the instruments' control (poses, grips), as a user's hand
would. The core (``metacut``, ``metacut.simulation``, ``metacut.model``, ``metacut.sim``) never
imports a viewer, and no viewer imports polyscope at module level
(``tests/viewer/test_viewer.py`` checks both).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntFlag
from typing import Any

import numpy as np

from metacut.errors import MetacutError, SimulationError
from metacut.model.control import ToolKind

#: Something that sets the instruments' control for the coming frame (a scenario's keyframe
#: driver): called with the simulation just before each ``sim.step()``.
Driver = Callable[[Any], None]


class ViewerError(MetacutError, RuntimeError):
    """A viewer cannot run here (no polyscope, no display, no offscreen backend); says what to do."""


class ViewerRequest(IntFlag):
    """What the user asks of the run before the next frame (several may be set)."""

    NONE = 0
    STEP = 1  #: advance the simulation one frame (set every frame while playing)
    RESET = 2  #: put the simulation back to rest first (``sim.reset()``), then the driver


@dataclass(frozen=True)
class InstrumentView:
    """One instrument as drawn.

    Attributes:
        kind: grasper (a ball of the jaw radius), probe (a capsule) or scalpel (its blade).
        position: (3,) float64, m: the tool tip.
        rotation: (3, 3) float64, tool frame to world (columns are the tool's axes).
        radius: m: the jaw radius or the probe's shaft radius (0 for a scalpel).
        length: m: the probe's shaft length or the scalpel's blade length (0 for a grasper).
        closed: a grasper's jaws are closed.
        pressed: a scalpel is pressed (cutting).
        blade: (B, 3) float64, m: a scalpel's blade samples from its tip (``Scalpel.blade()``),
            None for the other instruments.
    """

    kind: ToolKind
    position: np.ndarray
    rotation: np.ndarray
    radius: float
    length: float = 0.0
    closed: bool = False
    pressed: bool = False
    blade: np.ndarray | None = None

    def shaft_end(self) -> np.ndarray:
        """(3,) m: the far end of a probe's shaft (the tip for a grasper)."""
        return self.position + self.length * self.rotation[:, 1]


@dataclass(frozen=True)
class SceneArrays:
    """What a viewer draws of one frame (views of the simulation's arrays, not copies).

    Attributes:
        surface_vertices: (V, 3) float64, m, the skinned surface.
        surface_faces: (F, 3) int64.
        sphere_centers: (S, 3) float64, m.
        sphere_radii: (S,) float64, m.
        point_positions: (P, 3) float64, m, material points (the links' ends).
        link_pairs: (L, 2) int64 point index pairs.
        instruments: the tools.
        table_height: m, y of the table plane, or None.
    """

    surface_vertices: np.ndarray
    surface_faces: np.ndarray
    sphere_centers: np.ndarray
    sphere_radii: np.ndarray
    point_positions: np.ndarray
    link_pairs: np.ndarray
    instruments: tuple[InstrumentView, ...] = field(default=())
    table_height: float | None = None

    def float_arrays(self) -> dict[str, np.ndarray]:
        """The arrays of real numbers, by name (for finiteness checks)."""
        arrays = {
            "surface_vertices": self.surface_vertices,
            "sphere_centers": self.sphere_centers,
            "sphere_radii": self.sphere_radii,
            "point_positions": self.point_positions,
        }
        for index, tool in enumerate(self.instruments):
            arrays[f"instrument {index} position"] = tool.position
            if tool.blade is not None:
                arrays[f"instrument {index} blade"] = tool.blade
        return arrays


def scene_of(sim: Any) -> SceneArrays:
    """The arrays a viewer draws of ``sim``'s current frame (see :class:`SceneArrays`)."""
    return SceneArrays(
        surface_vertices=sim.surface_vertices(),
        surface_faces=sim.surface_faces(),
        sphere_centers=sim.sphere_centers(),
        sphere_radii=sim.sphere_radii(),
        point_positions=sim.point_positions(),
        link_pairs=sim.link_pairs(),
        instruments=tuple(instrument_view(tool) for tool in sim.tools),
        table_height=sim.control.table_height,
    )


def instrument_view(tool: Any) -> InstrumentView:
    """How ``tool`` (a ``metacut.simulation.Grasper``, ``Probe`` or ``Scalpel``) is drawn."""
    kind = ToolKind(int(tool.kind))
    scalpel = kind == ToolKind.SCALPEL
    return InstrumentView(
        kind=kind,
        position=np.asarray(tool.position, dtype=np.float64),
        rotation=np.asarray(tool.rotation, dtype=np.float64),
        radius=float(tool.radius),
        length=float(tool.length) if kind != ToolKind.GRASPER else 0.0,
        closed=bool(getattr(tool, "is_closed", False)),
        pressed=scalpel and bool(tool.is_pressed),
        blade=np.asarray(tool.blade(), dtype=np.float64) if scalpel else None,
    )


class ViewerBase(ABC):
    """Shows a simulation frame by frame; see the module docstring for the protocol."""

    @abstractmethod
    def begin(self, sim: Any) -> None:
        """A run of ``sim`` starts: set up whatever shows it (window, structures)."""

    @abstractmethod
    def update(self, sim: Any) -> None:
        """Show ``sim``'s current state (called once before the first step and after each)."""

    @abstractmethod
    def end(self) -> None:
        """The run is over: release what :meth:`begin` set up. Safe to call more than once."""

    def is_running(self) -> bool:
        """False once the user closed the viewer; :func:`play` then stops."""
        return True

    def requests(self) -> ViewerRequest:
        """What to do before the next frame; the default plays on without pause."""
        return ViewerRequest.STEP

    def reset_done(self, sim: Any) -> None:  # noqa: B027 (optional hook, empty by design)
        """Told after :func:`play` reset ``sim`` (a viewer drops any grip it held)."""

    def step_failed(self, sim: Any, error: SimulationError) -> bool:
        """A step raised ``error`` (``sim`` kept its last good state); True: the viewer has
        shown it and the run goes on (paused), False: :func:`play` re-raises it."""
        return False


def play(
    sim: Any,
    viewer: ViewerBase,
    *,
    frames: int | None = None,
    driver: Driver | None = None,
) -> int:
    """Run ``sim`` under ``viewer`` until the viewer closes or ``frames`` steps were taken.

    Each frame: ask the viewer for its requests; on RESET call ``sim.reset()``; on STEP let
    ``driver`` (if any) set the instruments for the coming frame and call ``sim.step()``; then
    show the result with ``viewer.update(sim)``. ``viewer.end()`` runs however the loop ends.

    Args:
        sim: a ``metacut.Simulation`` (anything with ``step()``, ``reset()`` and what the
            viewer reads).
        viewer: the viewer to show it in.
        frames: stop after this many steps (None: run until the viewer closes).
        driver: sets the instruments' control before each step (a scenario's keyframes).

    Returns:
        The number of steps taken.
    """
    if frames is not None and frames < 0:
        raise ValueError(f"frames must be >= 0 or None, got {frames}")
    steps = 0
    viewer.begin(sim)
    try:
        viewer.update(sim)
        while (frames is None or steps < frames) and viewer.is_running():
            request = viewer.requests()
            if request & ViewerRequest.RESET:
                sim.reset()
                viewer.reset_done(sim)
            if request & ViewerRequest.STEP:
                if driver is not None:
                    driver(sim)
                try:
                    sim.step()
                except SimulationError as error:
                    if not viewer.step_failed(sim, error):
                        raise
                else:
                    steps += 1
            viewer.update(sim)
    finally:
        viewer.end()
    return steps
