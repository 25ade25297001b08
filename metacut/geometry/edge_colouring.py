"""Greedy edge colouring: links of one colour share no point, so a Gauss-Seidel sweep can run them
side by side (numba; the set-based Python loop it replaces took 70 ms for 20k links)."""

from __future__ import annotations

import numpy as np
from numba import njit


def greedy_edge_colours(links: np.ndarray, point_count: int) -> np.ndarray:
    """(L,) int64 colour of each link of (L, 2) ``links``: in link order, the first colour free at
    both its points. At most ``2 d - 1`` colours for points of degree at most ``d``."""
    links = np.ascontiguousarray(links, dtype=np.int64).reshape(-1, 2)
    if len(links) == 0:
        return np.empty(0, dtype=np.int64)
    degree = np.bincount(links.ravel(), minlength=point_count)
    return _greedy_edge_colours(links, point_count, 2 * int(degree.max()))


@njit(cache=True)
def _greedy_edge_colours(links, point_count, colour_cap):
    used = np.zeros((point_count, colour_cap), dtype=np.bool_)
    colours = np.empty(links.shape[0], dtype=np.int64)
    for e in range(links.shape[0]):
        p = links[e, 0]
        q = links[e, 1]
        c = 0
        while used[p, c] or used[q, c]:
            c += 1
        colours[e] = c
        used[p, c] = True
        used[q, c] = True
    return colours
