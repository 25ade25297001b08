"""E means Young's modulus: small-load sag of an organ against finite elements on its mesh.

The reference is P2 (quadratic) tetrahedra from TetGen + scikit-fem (``tests/reference``), the
clamp the same material in both models (``tests/reference/fe_match.py``). The issue asks for
about 20 % relative L2 over the surface vertices.
"""

from __future__ import annotations

import pytest

import metacut as mc
from tests.reference.fe_match import compare_with_fe

TISSUE = mc.Material(youngs_modulus=5e3, poisson_ratio=0.45, density=1060.0, damping=10.0)


def test_sofa_liver_sag_matches_finite_elements(shared_data):
    """Measured: relative L2 0.221 (equilibrium) and 0.217 (XPBD, 4 x 2), magnitude 0.89 and
    1.07 of the FE's; ``python bench/fe_compare.py`` prints them."""
    organ = mc.build_organ(
        shared_data / "sofa" / "liver-smoothUV.obj", scale=0.03, spheres=500, seed=1, quiet=True
    )
    result = compare_with_fe(organ, TISSUE, frames=180)
    assert result["oracle_rel_l2"] < 0.3
    assert result["xpbd_rel_l2"] < 0.3
    assert 0.8 < result["oracle_ratio"] < 1.25
    assert 0.8 < result["xpbd_ratio"] < 1.25


@pytest.mark.xfail(
    strict=True,
    reason="known gap (issue 3): on the default organ the calibration fitted to beams does not "
    "carry over; with 500 spheres the surface misses the FE sag by 0.57 relative L2 (XPBD 0.98)",
)
def test_default_organ_sag_matches_finite_elements():
    organ = mc.default_organ(spheres=500)
    result = compare_with_fe(organ, TISSUE, order=1, frames=180)
    assert result["oracle_rel_l2"] < 0.3
    assert result["xpbd_rel_l2"] < 0.3
