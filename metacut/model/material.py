"""Tissue material: Young's modulus, Poisson ratio, density and damping (SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from metacut.errors import SimulationError

POISSON_MIN = 0.25


@dataclass(frozen=True)
class Material:
    """Homogeneous, isotropic, linear-elastic tissue.

    Attributes:
        youngs_modulus: E, Pa (soft liver parenchyma is about 2e3 to 1e4 Pa).
        poisson_ratio: nu, in [0.25, 0.5). Links alone give nu = 1/4 (a central-force network
            obeys the Cauchy relation lambda = mu); the volume term adds the rest.
        density: rho, kg/m^3, or None to keep the organ's own (the masses it was built with).
        damping: rate, 1/s, at which deformation velocity decays: each substep the velocity
            relative to the body's best rigid motion shrinks by ``exp(-damping h)``. Rigid
            motion is not damped, and momentum is conserved.
        link_damping: beta, s: stiffness-proportional (Rayleigh) damping of the links, for
            tissue viscosity at high frequency (folded into the XPBD link solve).
    """

    youngs_modulus: float = 5e3
    poisson_ratio: float = 0.45
    density: float | None = None
    damping: float = 3.0
    link_damping: float = 1e-3

    def __post_init__(self) -> None:
        _check_positive("youngs_modulus", self.youngs_modulus, "Pa")
        if not (math.isfinite(self.poisson_ratio) and POISSON_MIN <= self.poisson_ratio < 0.5):
            raise SimulationError(
                f"Material poisson_ratio must be in [{POISSON_MIN}, 0.5), got "
                f"{self.poisson_ratio!r}; soft tissue is 0.40 to 0.49"
            )
        if self.density is not None:
            _check_positive("density", self.density, "kg/m^3")
        if not (math.isfinite(self.damping) and self.damping >= 0.0):
            raise SimulationError(
                f"Material damping must be a finite rate >= 0 1/s, got {self.damping!r}"
            )
        if not (math.isfinite(self.link_damping) and self.link_damping >= 0.0):
            raise SimulationError(
                f"Material link_damping must be a finite time >= 0 s, got {self.link_damping!r}"
            )

    @property
    def shear_modulus(self) -> float:
        """mu = E / (2 (1 + nu)), Pa."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def lame_lambda(self) -> float:
        """lambda = E nu / ((1 + nu)(1 - 2 nu)), Pa."""
        nu = self.poisson_ratio
        return self.youngs_modulus * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))

    @property
    def bulk_modulus(self) -> float:
        """K = E / (3 (1 - 2 nu)), Pa."""
        return self.youngs_modulus / (3.0 * (1.0 - 2.0 * self.poisson_ratio))


def _check_positive(name: str, value: float, unit: str) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
        raise SimulationError(f"Material {name} must be a finite value > 0 {unit}, got {value!r}")
