"""The null viewer: shows nothing, reads what a real viewer would draw and checks it.

Used by tests, headless runs and ``metacut view --screenshot`` (which steps under it and renders
one frame at the end). Every update reads the same arrays the polyscope viewer draws
(:func:`metacut.viewer.viewer.scene_of`) and refuses non-finite values, so a headless run
exercises the viewer's data path without a display.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from metacut.viewer.viewer import SceneArrays, ViewerBase, ViewerError, scene_of


class ViewerNull(ViewerBase):
    """A viewer without output. ``frames_shown`` counts updates; ``times`` holds ``sim.time``
    at each; ``scene`` is the last frame's drawn arrays (None before the first update)."""

    def __init__(self, *, check: bool = True) -> None:
        """Args:
        check: read the drawn arrays every update and raise ViewerError on a non-finite one.
        """
        self.check = check
        self.began = False
        self.ended = False
        self.frames_shown = 0
        self.times: list[float] = []
        self.scene: SceneArrays | None = None

    def begin(self, sim: Any) -> None:
        self.began = True
        self.ended = False

    def update(self, sim: Any) -> None:
        self.frames_shown += 1
        self.times.append(float(sim.time))
        if self.check:
            self.scene = scene_of(sim)
            for name, values in self.scene.float_arrays().items():
                if not np.all(np.isfinite(values)):
                    raise ViewerError(f"frame {sim.frame}: {name} holds non-finite values")

    def end(self) -> None:
        self.ended = True
