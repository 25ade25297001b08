"""One XPBD sweep over a single hard link, against the answer a distance projection must give."""

from __future__ import annotations

import numpy as np
import pytest

from metacut.sim.xpbd import kernels

REST = 1e-4
"""m: the length of a small sphere's own links."""


def _sweep(start: np.ndarray, now: np.ndarray, masses: np.ndarray) -> np.ndarray:
    """Positions (2, 3) m after the first sweep of a substep over one hard, undamped link of
    rest length ``REST`` between two points that were at ``start`` and are now at ``now``."""
    w = 1.0 / masses
    links = np.array([[0, 1]], dtype=np.int64)
    work = np.zeros((1, 8))
    kernels.link_frame_start(w, links, np.array([REST]), np.array([0.0]), 1.0, 0.0, work)
    x = now.copy()
    kernels.solve_links(x, start, w, links, work, 0.0, True, 0, 1)
    return x


@pytest.mark.parametrize("turn_degrees", [0.0, 45.0, 100.0, 180.0])
def test_a_turned_stretched_link_is_corrected_toward_its_rest_length(turn_degrees):
    """Stretched to twice its length and turned by an angle within the substep. Up to 60
    degrees the projection runs along the start direction (exact angular momentum) and leaves
    ``sqrt(5 - 4 cos angle)`` rest lengths; past it, along the current direction, it restores the
    rest length exactly. Along the start direction a link turned by 180 degrees would have been
    stretched to 3 rest lengths instead, and the next sweeps would have blown it up."""
    start = np.array([[0.0, 0.0, 0.0], [REST, 0.0, 0.0]])
    angle = np.radians(turn_degrees)
    now = np.array([[0.0, 0.0, 0.0], [2.0 * REST * np.cos(angle), 2.0 * REST * np.sin(angle), 0.0]])
    masses = np.array([1e-6, 3e-6])
    x = _sweep(start, now, masses)
    length = float(np.linalg.norm(x[1] - x[0]))
    expected = REST * np.sqrt(5.0 - 4.0 * np.cos(angle)) if turn_degrees <= 60.0 else REST
    assert length == pytest.approx(expected, rel=1e-12)
    assert abs(length - REST) < REST
    np.testing.assert_allclose(masses @ x, masses @ now, rtol=0.0, atol=1e-22)
