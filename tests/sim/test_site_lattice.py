"""The node lattice of a cut: owners by power cell, masses that sum to the owners', and no
site lighter than the floor."""

from __future__ import annotations

import numpy as np

from metacut.sim.cutting.site_lattice import build_site_lattice

SPACING = 0.005  # m
SHAPE = (8, 8, 8)
DENSITY = 1000.0  # kg/m^3


def _lattice(min_site_mass: float):
    inside = np.ones(int(np.prod(SHAPE)), dtype=bool)
    centres = np.array([[0.01, 0.01, 0.01], [0.03, 0.03, 0.03]])
    radii = np.array([0.02, 0.001])
    masses = np.array([0.3, DENSITY * 4.0 / 3.0 * np.pi * 0.001**3])
    lattice = build_site_lattice(
        inside, np.zeros(3), SPACING, SHAPE, centres, radii, masses, min_site_mass
    )
    return lattice, masses


def test_a_sphere_too_light_for_its_sites_owns_none():
    """A 1 mm ball (4 mg) at a corner of a 2 cm one: by power distance it owns the sites
    around its centre (nodes of 4 mg or less among nodes of 0.6 g); with a floor of a tenth of
    a cell (12.5 mg) they go to the big ball, and every site's mass comes from it."""
    plain, masses = _lattice(0.0)
    assert plain.owner_counts[1] >= 1
    np.testing.assert_allclose(
        plain.site_masses[plain.owners == 1], masses[1] / plain.owner_counts[1], rtol=1e-15
    )
    floored, _ = _lattice(0.1 * DENSITY * SPACING**3)
    assert floored.owner_counts.tolist() == [int(np.prod(SHAPE)), 0]
    assert np.all(floored.owners == 0)
    assert abs(floored.site_masses.sum() - masses[0]) <= 1e-14 * masses[0]
    assert floored.site_masses.min() >= 0.1 * DENSITY * SPACING**3
