"""numba ``parallel=`` options shared by the per-frame kernels."""

from __future__ import annotations


def prange_only() -> dict[str, bool]:
    """Parallelise only the explicit ``prange`` loops (a new dict each call: numba consumes it).

    The kernels split their work by hand (one ``prange`` iteration per body part or vertex
    range); leaving numba's automatic array-expression passes off keeps array statements such
    as ``a[:] = 0`` serial and saves compile time.
    """
    return {
        "comprehension": False,
        "reduction": False,
        "inplace_binop": False,
        "setitem": False,
        "numpy": False,
        "stencil": False,
        "fusion": False,
        "prange": True,
    }
