"""What the user and the instruments push in: pins, tool poses, grasped points, the table."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class ToolKind(IntEnum):
    """Instrument types."""

    GRASPER = 0
    PROBE = 1
    SCALPEL = 2


def _empty(shape: tuple[int, ...], dtype: type = np.float64) -> np.ndarray:
    return np.zeros(shape, dtype=dtype)


@dataclass(eq=False)
class Control:
    """Inputs of one step. Tool poses are the targets at the end of the step; the solver moves
    the tools there linearly over the substeps.

    Attributes:
        gravity: (3,) m/s^2.
        point_forces: (P, 3) N: dead loads on the material points, or (0, 3) for none.
        pin_points: (K,) int64 pinned material points.
        pin_targets: (K, 3) m, where each pinned point is held.
        pin_compliances: (K,) m/N; 0 is a hard pin.
        tool_kinds: (T,) int64 ToolKind.
        tool_positions: (T, 3) m, tool tip.
        tool_rotations: (T, 3, 3) tool frame (columns are its axes in world coordinates).
        tool_radii: (T,) m: probe shaft radius, grasper jaw radius.
        tool_lengths: (T,) m: probe shaft length from the tip along the tool's +y axis.
        tool_friction: (T,) friction coefficient of each tool's contact.
        grasp_points: (G,) int64 material points held by a grasper.
        grasp_tools: (G,) int64 tool holding each.
        grasp_offsets: (G, 3) m: the held point in its tool's frame.
        table_height: m, y of a horizontal table plane, or None for no table.
        table_friction: friction coefficient of the table.
    """

    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, -9.81, 0.0]))
    point_forces: np.ndarray = field(default_factory=lambda: _empty((0, 3)))
    pin_points: np.ndarray = field(default_factory=lambda: _empty((0,), np.int64))
    pin_targets: np.ndarray = field(default_factory=lambda: _empty((0, 3)))
    pin_compliances: np.ndarray = field(default_factory=lambda: _empty((0,)))
    tool_kinds: np.ndarray = field(default_factory=lambda: _empty((0,), np.int64))
    tool_positions: np.ndarray = field(default_factory=lambda: _empty((0, 3)))
    tool_rotations: np.ndarray = field(default_factory=lambda: _empty((0, 3, 3)))
    tool_radii: np.ndarray = field(default_factory=lambda: _empty((0,)))
    tool_lengths: np.ndarray = field(default_factory=lambda: _empty((0,)))
    tool_friction: np.ndarray = field(default_factory=lambda: _empty((0,)))
    grasp_points: np.ndarray = field(default_factory=lambda: _empty((0,), np.int64))
    grasp_tools: np.ndarray = field(default_factory=lambda: _empty((0,), np.int64))
    grasp_offsets: np.ndarray = field(default_factory=lambda: _empty((0, 3)))
    table_height: float | None = None
    table_friction: float = 0.5

    @property
    def tool_count(self) -> int:
        return int(self.tool_kinds.shape[0])
