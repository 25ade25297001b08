"""Pure constraint math for the XPBD sphere solver: small, stateless, degeneracy-guarded.

Every function takes scalars or small arrays and returns values; nothing here loops over the
model. XPBD (Macklin et al. 2016): for a constraint C with compliance alpha and multiplier lambda,
``alpha~ = alpha / h^2``, ``dlambda = (-C - alpha~ lambda) / (sum_i w_i |grad_i C|^2 + alpha~)``,
``dx_i = w_i grad_i C dlambda``.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def xpbd_delta_lambda(c: float, lam: float, gradient_norm: float, alpha_tilde: float) -> float:
    """Multiplier increment of one XPBD constraint; 0 when nothing can move."""
    denominator = gradient_norm + alpha_tilde
    if denominator <= 0.0 or not np.isfinite(denominator):
        return 0.0
    return (-c - alpha_tilde * lam) / denominator


@njit(cache=True)
def determinant9(f00, f01, f02, f10, f11, f12, f20, f21, f22):
    """det of the 3x3 matrix given row by row."""
    return (
        f00 * (f11 * f22 - f12 * f21)
        - f01 * (f10 * f22 - f12 * f20)
        + f02 * (f10 * f21 - f11 * f20)
    )


#: Relative diagonal shift of a Laplacian group's inertia before it is inverted
#: (:func:`inverse_inertia`).
INERTIA_REGULARISATION = 1e-9


@njit(cache=True)
def inverse_inertia(i00, i01, i02, i11, i12, i22):
    """The six entries ``(00, 01, 02, 11, 12, 22)`` of ``(I + eps tr(I) 1)^-1`` for an inertia
    tensor ``I``, ``eps = INERTIA_REGULARISATION``.

    The shift bounds the inverse of a collinear group's inertia (a sphere with one neighbour:
    singular but for rounding), which came out near 1e19 / tr(I) and once spun a sphere's
    Laplacian group to 1.7e14 m/s (bench/cut_soak.py --seed 2, stroke 201); it changes the
    inverse of any other inertia by about eps."""
    shift = INERTIA_REGULARISATION * (i00 + i11 + i22)
    return inverse_symmetric3(i00 + shift, i01, i02, i11 + shift, i12, i22 + shift)


@njit(cache=True)
def inverse_symmetric3(i00, i01, i02, i11, i12, i22):
    """The six entries ``(00, 01, 02, 11, 12, 22)`` of ``I^-1`` for a symmetric 3x3 ``I`` (an
    inertia tensor); zeros when ``I`` is singular."""
    c00 = i11 * i22 - i12 * i12
    c01 = i02 * i12 - i01 * i22
    c02 = i01 * i12 - i02 * i11
    c11 = i00 * i22 - i02 * i02
    c12 = i01 * i02 - i00 * i12
    c22 = i00 * i11 - i01 * i01
    det = i00 * c00 + i01 * c01 + i02 * c02
    if not det > 1e-300:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / det
    return c00 * inv, c01 * inv, c02 * inv, c11 * inv, c12 * inv, c22 * inv


@njit(cache=True)
def solve_symmetric3(i00, i01, i02, i11, i12, i22, bx, by, bz):
    """``I^-1 b`` for a symmetric 3x3 ``I`` (an inertia tensor); zeros when ``I`` is singular."""
    a00, a01, a02, a11, a12, a22 = inverse_symmetric3(i00, i01, i02, i11, i12, i22)
    return (
        a00 * bx + a01 * by + a02 * bz,
        a01 * bx + a11 * by + a12 * bz,
        a02 * bx + a12 * by + a22 * bz,
    )


@njit(cache=True)
def quaternion_to_matrix(q: np.ndarray, out: np.ndarray) -> None:
    """Rotation matrix of the unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - w * z)
    out[0, 2] = 2.0 * (x * z + w * y)
    out[1, 0] = 2.0 * (x * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - w * x)
    out[2, 0] = 2.0 * (x * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * x)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True)
def _row_dot(a: np.ndarray, r: np.ndarray, i: int, j: int) -> float:
    """``(a R^T)_ij``: row i of a dotted with row j of R."""
    return a[i, 0] * r[j, 0] + a[i, 1] * r[j, 1] + a[i, 2] * r[j, 2]


@njit(cache=True)
def extract_rotation(a: np.ndarray, q: np.ndarray, r: np.ndarray, iterations: int) -> None:
    """Rotation part of ``a`` (3x3), refined in place from the warm start ``q`` (w, x, y, z).

    Müller et al. 2016, "A robust method to extract the rotational part of deformations": turn
    q by the axis-angle ``omega`` that makes ``a R^T`` symmetric, until it stops. The paper's
    step is ``omega = g / |tr S|`` with ``g = sum_k r_k x a_k`` (the columns of R and a) and
    ``S = sym(a R^T)``; it shrinks the error angle only about threefold per iteration (20
    iterations left a 1e-2 rad warm start 1e-11 off). Linearising ``skew(a R^T) = 0`` gives the
    Newton step ``omega = (tr S I - S)^-1 g``, whose matrix tends to the paper's ``tr S I`` for
    small strain: it converges quadratically (2 to 4 iterations). It is taken, at most 1 rad
    long, while that matrix is positive definite (the sum of any two principal stretches is
    positive); otherwise, for singular or inverted ``a``, the paper's robust step is. Writes the
    matrix to ``r``.
    """
    for _ in range(iterations):
        quaternion_to_matrix(q, r)
        ox = 0.0
        oy = 0.0
        oz = 0.0
        for k in range(3):
            rx, ry, rz = r[0, k], r[1, k], r[2, k]
            ax, ay, az = a[0, k], a[1, k], a[2, k]
            ox += ry * az - rz * ay
            oy += rz * ax - rx * az
            oz += rx * ay - ry * ax
        s00 = _row_dot(a, r, 0, 0)
        s11 = _row_dot(a, r, 1, 1)
        s22 = _row_dot(a, r, 2, 2)
        s01 = 0.5 * (_row_dot(a, r, 0, 1) + _row_dot(a, r, 1, 0))
        s02 = 0.5 * (_row_dot(a, r, 0, 2) + _row_dot(a, r, 2, 0))
        s12 = 0.5 * (_row_dot(a, r, 1, 2) + _row_dot(a, r, 2, 1))
        trace = s00 + s11 + s22
        h00, h11, h22 = trace - s00, trace - s11, trace - s22
        tiny = 1e-6 * trace * trace
        minor = h00 * h11 - s01 * s01
        det = (
            h00 * (h11 * h22 - s12 * s12)
            + s01 * (-s01 * h22 - s12 * s02)
            - s02 * (s01 * s12 + h11 * s02)
        )
        if trace > 0.0 and h00 > 0.0 and minor > tiny and det > tiny * trace:
            ox, oy, oz = solve_symmetric3(h00, -s01, -s02, h11, -s12, h22, ox, oy, oz)
            length = np.sqrt(ox * ox + oy * oy + oz * oz)
            if length > 1.0:
                ox, oy, oz = ox / length, oy / length, oz / length
        else:
            scale = 1.0 / (abs(trace) + 1e-9)
            ox *= scale
            oy *= scale
            oz *= scale
        angle = np.sqrt(ox * ox + oy * oy + oz * oz)
        if angle < 1e-12:
            break
        s = np.sin(0.5 * angle) / angle
        dw, dx, dy, dz = np.cos(0.5 * angle), ox * s, oy * s, oz * s
        w, x, y, z = q[0], q[1], q[2], q[3]
        q[0] = dw * w - dx * x - dy * y - dz * z
        q[1] = dw * x + dx * w + dy * z - dz * y
        q[2] = dw * y - dx * z + dy * w + dz * x
        q[3] = dw * z + dx * y - dy * x + dz * w
        norm = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        for k in range(4):
            q[k] /= norm
    quaternion_to_matrix(q, r)


@njit(cache=True)
def closest_on_segment(
    px: float, py: float, pz: float, a: np.ndarray, axis: np.ndarray, length: float
) -> tuple[float, float, float]:
    """Closest point to p on the segment ``a + t axis``, ``t in [0, length]`` (axis unit)."""
    t = (px - a[0]) * axis[0] + (py - a[1]) * axis[1] + (pz - a[2]) * axis[2]
    t = min(max(t, 0.0), length)
    return a[0] + t * axis[0], a[1] + t * axis[1], a[2] + t * axis[2]
