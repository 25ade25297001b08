"""Fixtures shared by the whole test suite."""

from pathlib import Path

import numpy as np
import pytest

SHARED_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
"""The shared real meshes, a sibling of the repository folder (never copied into it)."""

BOX_FACES = np.array(
    [
        [0, 2, 1], [0, 3, 2],  # bottom, z = 0
        [4, 5, 6], [4, 6, 7],  # top, z = 1
        [0, 1, 5], [0, 5, 4],  # front, y = 0
        [1, 2, 6], [1, 6, 5],  # right, x = 1
        [2, 3, 7], [2, 7, 6],  # back, y = 1
        [3, 0, 4], [3, 4, 7],  # left, x = 0
    ],
    dtype=np.int64,
)  # fmt: skip
"""(12, 3) faces of the unit cube, counter-clockwise seen from outside."""


def make_box(offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """The unit cube [0, 1]^3 + offset: (8, 3) float64 vertices and (12, 3) int64 outward faces."""
    corners = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
        dtype=np.float64,
    )
    return corners + np.asarray(offset, dtype=np.float64), BOX_FACES.copy()


def edge_face_counts(faces: np.ndarray) -> np.ndarray:
    """(E,) number of faces on each undirected edge of (F, 3) faces; all 2 when closed."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ../shared/data; skips the test where the shared meshes are absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared meshes not found at {SHARED_DATA}")
    return SHARED_DATA
