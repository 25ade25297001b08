"""Viewers of a running simulation: the interface, a null viewer and a polyscope window.

The core never imports this package; polyscope itself loads only when a polyscope viewer starts
(``metacut.viewer.viewer_polyscope``), so importing ``metacut.viewer`` needs no polyscope.
"""

from metacut.viewer.viewer import (
    InstrumentView,
    SceneArrays,
    ViewerBase,
    ViewerError,
    ViewerRequest,
    play,
    scene_of,
)
from metacut.viewer.viewer_null import ViewerNull
from metacut.viewer.viewer_polyscope import ViewerPolyscope, save_screenshot

__all__ = [
    "InstrumentView",
    "SceneArrays",
    "ViewerBase",
    "ViewerError",
    "ViewerNull",
    "ViewerPolyscope",
    "ViewerRequest",
    "play",
    "save_screenshot",
    "scene_of",
]
