"""A node-only MLS cantilever under gravity against Euler-Bernoulli (+ Timoshenko shear), at its
static equilibrium and as the XPBD sweep settles (algorithms.md 7, test 5; metacut.sim.mls)."""

from __future__ import annotations

import numpy as np
import pytest

from metacut.sim.mls import kernels
from tests.reference import mls_nodes as ref

GRAVITY = 9.81  # m/s^2, along -y
DENSITY = 1000.0  # kg/m^3
SIDE = 0.02  # m, square cross-section a
SPACING = SIDE / 4.0  # m, lattice spacing s = a/4 (4 x 4 nodes across)
WALLS = 3  # layers of fixed nodes at x < 0 (the clamp)


def lame(youngs_modulus: float, poisson_ratio: float) -> tuple[float, float]:
    mu = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    lam = youngs_modulus * poisson_ratio / ((1.0 + poisson_ratio) * (1.0 - 2.0 * poisson_ratio))
    return mu, lam


def cantilever(length: float) -> tuple[ref.Nodes, np.ndarray, np.ndarray, int]:
    """Nodes (every point a node, h = 2 s, 26 neighbours inside), inverse masses, gravity
    loads and the count of free nodes. The clamp: WALLS layers of fixed nodes at x < 0 whose
    energy counts (the beam continuing into a rigid wall). With only the free nodes carrying
    energy, a node's F never sees its own position in a symmetric neighbourhood, and the odd
    layers hang from the clamp by a hinge (sag ratio 3.2 measured, against 1.5 with walls)."""
    X, free = ref.cantilever(length, SIDE, SPACING, walls=WALLS)
    nodes = ref.build_nodes(X, np.arange(X.shape[0], dtype=np.int64), 2.0 * SPACING, 32, SPACING**3)
    mass = DENSITY * SPACING**3
    w = np.zeros(X.shape[0])
    w[:free] = 1.0 / mass
    loads = np.zeros_like(X)
    loads[:free, 1] = -mass * GRAVITY
    return nodes, w, loads, free


def analytic_sag(length: float, youngs_modulus: float, poisson_ratio: float, x: float) -> float:
    """Euler-Bernoulli ``q x^2 (6 L^2 - 4 L x + x^2) / (24 E I)`` (= q L^4 / (8 E I) at the
    tip) plus the Timoshenko shear term ``q (L x - x^2 / 2) / (kappa G A)``, kappa = 5/6, for
    ``q = rho g A``, ``A = a^2``, ``I = a^4 / 12``."""
    q = DENSITY * GRAVITY * SIDE**2
    inertia = SIDE**4 / 12.0
    shear = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    bending = (
        q * x**2 * (6.0 * length**2 - 4.0 * length * x + x**2) / (24.0 * youngs_modulus * inertia)
    )
    return bending + q * (length * x - x**2 / 2.0) / (5.0 / 6.0 * shear * SIDE**2)


def tip_sag(nodes: ref.Nodes, x: np.ndarray, free: int) -> tuple[float, float]:
    """Mean downward displacement (m) of the last node layer, and that layer's x (m)."""
    rest = nodes.X[:free]
    tip = rest[:, 0] > rest[:, 0].max() - 1e-9
    return float(-(x[:free][tip, 1] - rest[tip, 1]).mean()), float(rest[tip, 0].mean())


@pytest.mark.parametrize("poisson_ratio", [0.3, 0.45])
def test_cantilever_equilibrium_matches_euler_bernoulli(poisson_ratio):
    # L = 0.2 m, a = 0.02 m (L/a = 10), s = a/4, E = 10 MPa: q L^4 / (8 E I) = 5.9 mm, sag/L
    # = 3 %; shear adds 1 %. Newton solve of node_forces + m g = 0. Measured (ks = 4 mu):
    # 1.074 at nu = 0.3, 1.036 at nu = 0.45; without the stabilisation 1.447 / 1.389, and
    # 1.199 / 1.117 at s = a/6 / a/8 (nodal integration converges, slowly, from the soft
    # side: boundary nodes see the strain of their neighbourhood's centroid). Geometric
    # nonlinearity at 3 % sag is below 0.1 %.
    length, youngs_modulus = 0.2, 1.0e7
    mu, lam = lame(youngs_modulus, poisson_ratio)
    nodes, w, loads, free = cantilever(length)
    x = ref.static_equilibrium(nodes.X, w, (*nodes.geometry(), mu, lam, 0.0, 4.0 * mu), loads)
    sag, where = tip_sag(nodes, x, free)
    assert sag / length < 0.05
    ratio = sag / analytic_sag(length, youngs_modulus, poisson_ratio, where)
    assert ratio == pytest.approx(1.0, abs=0.15)


def settle(nodes, w, free, law, *, substeps, frames=20, drag=60.0, dt=1.0 / 60.0):
    """Tip sag (m) after ``frames`` frames of predict / one solve_nodes sweep / update per
    substep from rest under gravity; velocities decay by ``exp(-drag h)`` per substep."""
    h = dt / substeps
    x = nodes.X.copy()
    v = np.zeros_like(x)
    gravity = np.array([0.0, -GRAVITY, 0.0])
    multipliers = np.zeros((x.shape[0], kernels.MULTIPLIER_COLUMNS))
    residual_multipliers = np.zeros((*nodes.neighbors.shape, 3))
    for _ in range(frames * substeps):
        x_start = x.copy()
        v[:free] += h * gravity
        x += h * v
        multipliers[:] = 0.0
        residual_multipliers[:] = 0.0
        kernels.solve_nodes(
            x,
            x_start,
            w,
            *nodes.geometry(),
            *law,
            0.0,
            1.0 / h**2,
            multipliers,
            residual_multipliers,
        )
        v = (x - x_start) / (h * np.exp(drag * h))
    return tip_sag(nodes, x, free)[0]


def test_cantilever_xpbd_settles_to_the_equilibrium():
    # A smaller, softer beam (L = 0.06 m, E = 0.5 MPa, sag/L = 2 %, 240 points) so that the
    # substep can resolve the stiffest node mode: XPBD's steady state is too soft by a factor
    # that falls roughly as h^2.3 (1.61, 1.117, 1.025 at 40, 80, 160 substeps of a 60 Hz
    # frame, measured), i.e. once omega_max h ~ 1 (omega_max ~ 2 c_p / s ~ 1e4 rad/s here).
    # The volume constraint takes half the bulk stiffness (lam = lam_material - kv).
    length, youngs_modulus = 0.06, 5.0e5
    mu, lam_material = lame(youngs_modulus, 0.3)
    kv = 0.5 * lam_material
    law = (mu, lam_material - kv, kv, 4.0 * mu)
    nodes, w, loads, free = cantilever(length)
    equilibrium = tip_sag(
        nodes, ref.static_equilibrium(nodes.X, w, (*nodes.geometry(), *law), loads), free
    )[0]
    assert equilibrium / length == pytest.approx(0.02, abs=0.005)
    coarse = settle(nodes, w, free, law, substeps=80) / equilibrium
    fine = settle(nodes, w, free, law, substeps=160) / equilibrium
    assert fine == pytest.approx(1.0, abs=0.05)
    assert coarse - 1.0 > 2.0 * (fine - 1.0) > 0.0  # converging as the substep shrinks
