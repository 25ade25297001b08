"""E means Young's modulus: small-load sag of an organ against finite elements on its mesh.

The reference is P2 (quadratic) tetrahedra from TetGen + scikit-fem (``tests/reference``), the
clamp the same material in both models (``tests/reference/fe_match.py``). The issue asks for
about 20 % relative L2 over the surface vertices. A clamp-free check (``tests/reference/
fe_free.py``) bends the free organ by a self-equilibrated body force, so that the figure does
not depend on how each model represents a clamp.
"""

from __future__ import annotations

import pytest

import metacut as mc
from tests.reference.fe_free import compare_free_bending
from tests.reference.fe_match import compare_with_fe

TISSUE = mc.Material(youngs_modulus=5e3, poisson_ratio=0.45, density=1060.0, damping=10.0)


@pytest.fixture(scope="module")
def sofa_liver(shared_data) -> mc.Organ:
    return mc.build_organ(
        shared_data / "sofa" / "liver-smoothUV.obj", scale=0.03, spheres=500, seed=1, quiet=True
    )


def test_sofa_liver_sag_matches_finite_elements(sofa_liver):
    """Measured: relative L2 0.205 (equilibrium) and 0.208 (XPBD, 4 x 2), magnitude 1.00 and
    1.00 of the FE's; ``python bench/fe_compare.py`` prints them."""
    result = compare_with_fe(sofa_liver, TISSUE, frames=180)
    assert result["oracle_rel_l2"] < 0.25
    assert result["xpbd_rel_l2"] < 0.25
    assert 0.8 < result["oracle_ratio"] < 1.25
    assert 0.8 < result["xpbd_ratio"] < 1.25


def test_free_sofa_liver_bends_as_finite_elements_do(sofa_liver):
    """No clamp: the free liver under a self-equilibrated bending load. Measured: magnitude
    1.01 of the FE's (c was set on it), relative L2 0.17 after removing each rigid part (0.22
    with the extent points at a ball's second moment and centre-to-centre links)."""
    result = compare_free_bending(sofa_liver, TISSUE)
    assert 0.75 < result["ratio"] < 1.25
    assert result["rel_l2"] < 0.25


def test_sofa_tongue_sag_matches_finite_elements(shared_data):
    """A second organ, 5 cm across, with a real UV unwrap. Measured: relative L2 0.201
    (equilibrium) and 0.216 (XPBD), magnitude 0.87 and 1.12 (0.272 / 0.80 and 0.212 / 1.06
    with the extent points at a ball's second moment, centre-to-centre links and points held
    without the pin rule)."""
    tongue = mc.build_organ(
        shared_data / "sofa" / "tongue.obj", scale=0.03, spheres=500, seed=1, quiet=True
    )
    result = compare_with_fe(tongue, TISSUE, frames=180)
    assert result["oracle_rel_l2"] < 0.25
    assert result["xpbd_rel_l2"] < 0.25
    assert 0.75 < result["oracle_ratio"] < 1.25
    assert 0.75 < result["xpbd_ratio"] < 1.25


@pytest.fixture(scope="module")
def default_organ() -> mc.Organ:
    return mc.default_organ(spheres=500)


def test_free_default_organ_bends_as_finite_elements_do(default_organ):
    """No clamp, P1 (P2 reads 0.33 / 1.13). Measured: relative L2 0.35, magnitude 1.16 of the
    FE's (0.32 / 0.95 with the extent points at a ball's second moment, centre-to-centre links
    and c = 3.4; with the links taken widest first: 0.46, 1.15)."""
    result = compare_free_bending(default_organ, TISSUE, order=1)
    assert 0.75 < result["ratio"] < 1.25
    assert result["rel_l2"] < 0.4


@pytest.mark.xfail(
    strict=True,
    reason="known gap (issue 3): with 500 spheres the default organ's surface misses the clamped "
    "FE sag by 0.41 relative L2 (XPBD 0.43, P1; 0.35 without a clamp; skinning the exact FE "
    "field already misses by 0.25); docs/deformation.md",
)
def test_default_organ_sag_matches_finite_elements(default_organ):
    result = compare_with_fe(default_organ, TISSUE, order=1, frames=180)
    assert result["oracle_rel_l2"] < 0.3
    assert result["xpbd_rel_l2"] < 0.3
