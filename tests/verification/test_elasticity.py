"""What the material parameters mean: Euler-Bernoulli beam and plate, Poisson ratio, and the
dynamic solver's convergence to the model's equilibrium (docs/deformation.md)."""

from __future__ import annotations

import numpy as np
import pytest

import metacut as mc
from tests.reference.network_static import equilibrium, static_displacement
from tests.verification.conftest import box_organ

STIFF = mc.Material(youngs_modulus=2.94e7, poisson_ratio=0.45, density=1000.0)
LENGTH, THICKNESS, CLAMP = 1.0, 0.1, 0.05


def _cantilever_ratio(width: float, spheres: int) -> float:
    """Tip sag of the box model clamped by a pin box over ``x < CLAMP`` / Euler-Bernoulli
    ``q L^4 / (8 E I)``."""
    organ = box_organ(LENGTH, THICKNESS, width, spheres=spheres)
    sim = mc.Simulation(organ, material=STIFF, laplacian_weight=0.0)
    rest = sim.model.point_rest_positions
    sim.pin(region=mc.Box(rest.min(axis=0) - 1.0, [CLAMP, 1.0, 1.0]))
    u = equilibrium(sim)
    tip = rest[:, 0] > LENGTH - 0.05
    sag = -u[tip, 1].mean()
    # Free length beyond the clamp box; q = rho g A, I = w t^3 / 12.
    free = LENGTH - CLAMP
    q = STIFF.density * 9.81 * THICKNESS * width
    inertia = width * THICKNESS**3 / 12.0
    return sag / (q * free**4 / (8.0 * STIFF.youngs_modulus * inertia))


def test_cantilever_beam_deflects_as_euler_bernoulli_predicts():
    # Square 1 m x 10 cm beam, sag/L = 5 %: measured 0.86 (docs/deformation.md).
    assert _cantilever_ratio(THICKNESS, 200) == pytest.approx(1.0, abs=0.3)


def test_thin_plate_deflects_as_euler_bernoulli_predicts():
    # Width 5 x thickness: the medial spheres form one layer (a centre-only model has no
    # bending stiffness across it). Measured 0.85.
    assert _cantilever_ratio(5.0 * THICKNESS, 300) == pytest.approx(1.0, abs=0.3)


#: Sphere counts of the bar whose Poisson ratio is measured (docs/deformation.md).
BAR_PACKINGS = (150, 200, 250, 300)


def _lateral_contraction(organ: mc.Organ, volume_preservation: bool) -> float:
    """Effective Poisson ratio of a bar pulled along x by end forces (lateral faces free)."""
    model = mc.Simulation(
        organ, material=STIFF, laplacian_weight=0.0, volume_preservation=volume_preservation
    ).model
    rest = model.point_rest_positions
    fixed = rest[:, 0] < 0.02
    forces = np.zeros_like(rest)
    end = rest[:, 0] > 0.38
    forces[end, 0] = 1.0 / end.sum()
    u = static_displacement(model, fixed, gravity=(0.0, 0.0, 0.0), forces=forces)
    middle = (rest[:, 0] > 0.15) & (rest[:, 0] < 0.25)
    fit = np.polyfit(rest[middle, 0], u[middle, 0], 1)[0]
    lateral_y = np.polyfit(rest[middle, 1], u[middle, 1], 1)[0]
    lateral_z = np.polyfit(rest[middle, 2], u[middle, 2], 1)[0]
    return -0.5 * (lateral_y + lateral_z) / fit


@pytest.fixture(scope="module")
def bar_poisson_ratios() -> list[tuple[float, float]]:
    """(with the volume term, links only) for each packing of the 0.4 x 0.1 x 0.1 m bar."""
    ratios = []
    for spheres in BAR_PACKINGS:
        organ = box_organ(0.4, 0.1, 0.1, spheres=spheres)
        ratios.append((_lateral_contraction(organ, True), _lateral_contraction(organ, False)))
    return ratios


def test_the_volume_term_raises_the_poisson_ratio_in_every_packing(bar_poisson_ratios):
    # Measured: +0.06 to +0.10 over links alone (0.32/0.23, 0.31/0.24, 0.27/0.21, 0.27/0.19).
    for with_volume, links_only in bar_poisson_ratios:
        assert with_volume > links_only + 0.025


@pytest.mark.xfail(
    strict=True,
    reason="known gap (issue 3): the bar's effective Poisson ratio is 0.27-0.32 over 150-300 "
    "spheres for the 0.45 asked; the volume term adds only 0.06-0.10; docs/deformation.md",
)
def test_poisson_ratio_is_the_one_asked_in_every_packing(bar_poisson_ratios):
    for with_volume, _ in bar_poisson_ratios:
        assert with_volume == pytest.approx(STIFF.poisson_ratio, abs=0.05)


def test_dynamic_solver_settles_at_the_model_equilibrium(small_organ):
    material = mc.Material(youngs_modulus=5e3, poisson_ratio=0.45, density=1060.0, damping=10.0)
    sim = mc.Simulation(
        small_organ, material=material, gravity=(0.0, -1.0, 0.0), laplacian_weight=0.0
    )
    rest = sim.model.point_rest_positions
    top = rest[:, 1].max() - 0.02
    lower = rest.min(axis=0) - 1.0
    lower[1] = top
    sim.pin(region=mc.Box(lower, rest.max(axis=0) + 1.0))
    sim.step(180)
    expected = equilibrium(sim)
    error = np.linalg.norm(sim.point_positions() - rest - expected) / np.linalg.norm(expected)
    # At tissue stiffness 4 substeps x 2 sweeps are close to converged; the rest is the
    # geometric nonlinearity and XPBD's residual (measured 0.11 on the SOFA liver).
    assert error < 0.2
