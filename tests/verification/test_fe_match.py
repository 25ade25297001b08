"""E means Young's modulus, and a clamp means a clamp: small-load response of organs against
finite elements with the user's clamp.

The reference is P2 (quadratic) tetrahedra from TetGen + scikit-fem (``tests/reference``),
clamped on every node inside the same ``metacut.Box`` that pins the sphere model
(``tests/reference/fe_match.py``): nothing of the clamp is fitted to the model. A clamp-free
check (``tests/reference/fe_free.py``) bends the free organ by a self-equilibrated body force.
Each figure is relative L2 over the surface vertices / magnitude against the FE; ``python
bench/fe_compare.py`` prints them (``--spheres``, ``--mesh``).
"""

from __future__ import annotations

import pytest

import metacut as mc
from tests.reference.fe_free import compare_free_bending
from tests.reference.fe_match import SMALL_GRAVITY, compare_with_fe, end_clamp, tip_spot

TISSUE = mc.Material(youngs_modulus=5e3, poisson_ratio=0.45, density=1060.0, damping=10.0)


@pytest.fixture(scope="module")
def sofa_liver(shared_data) -> mc.Organ:
    return mc.build_organ(
        shared_data / "sofa" / "liver-smoothUV.obj", scale=0.03, spheres=500, seed=1, quiet=True
    )


@pytest.fixture(scope="module")
def clamped_liver(sofa_liver) -> dict[str, dict[str, float]]:
    """The SOFA liver clamped over the 10 % of its length at its min-x end, under g/100 and,
    separately, under 0.01 N upward on the surface within 1.5 cm of its max-x vertex."""
    vertices = sofa_liver.surface.vertices
    spot = tip_spot(vertices, axis=0, radius=0.015)
    return compare_with_fe(
        sofa_liver,
        TISSUE,
        end_clamp(vertices, 0.1, axis=0, high_end=False),
        {
            "gravity": (SMALL_GRAVITY, None),
            "traction": ((0.0, 0.0, 0.0), (spot, (0.0, 0.01, 0.0))),
        },
    )


@pytest.mark.parametrize("case", ["gravity", "traction"])
def test_sofa_liver_clamped_at_its_end_matches_finite_elements(clamped_liver, case):
    """Measured (500 spheres): gravity 0.132 / 1.07 at equilibrium and 0.174 / 1.14 for XPBD
    4 x 2; traction 0.100 / 1.03 and 0.134 / 1.09. With 150 and 1000 spheres the equilibrium
    reads 0.153 / 0.89 and 0.109 / 1.06 (gravity), 0.175 / 0.85 and 0.094 / 1.04 (traction).
    Before pins held their material (the box's points only): 0.91 / 1.84."""
    result = clamped_liver[case]
    assert result["clamped_vertex_max_move_m"] < 1e-9
    for solver in ("oracle", "xpbd"):
        assert result[f"{solver}_rel_l2"] < 0.30
        assert 0.8 < result[f"{solver}_ratio"] < 1.25


def test_sofa_tongue_clamped_at_its_root_matches_finite_elements(shared_data):
    """The tongue (5 x 4 x 9 cm, a real UV unwrap) clamped over the 15 % of its length at its
    root (the thick end, max z). Measured: 0.069 / 0.99 at equilibrium. The real-time solver
    at its default 4 substeps x 2 sweeps is not converged on this small organ (its small
    spheres' links are stiff for the substep): it reads 0.27 / 1.26, 1.27x its own
    equilibrium (1000 spheres: 0.50 / 1.49); 8 substeps settle within 0.06 of the equilibrium,
    so that is what is checked here."""
    tongue = mc.build_organ(
        shared_data / "sofa" / "tongue.obj", scale=0.03, spheres=500, seed=1, quiet=True
    )
    clamp = end_clamp(tongue.surface.vertices, 0.15, axis=2, high_end=True)
    result = compare_with_fe(tongue, TISSUE, clamp, {"gravity": (SMALL_GRAVITY, None)}, substeps=8)
    result = result["gravity"]
    assert result["clamped_vertex_max_move_m"] < 1e-9
    for solver in ("oracle", "xpbd"):
        assert result[f"{solver}_rel_l2"] < 0.30
        assert 0.8 < result[f"{solver}_ratio"] < 1.25


def test_free_sofa_liver_bends_as_finite_elements_do(sofa_liver):
    """No clamp: the free liver under a self-equilibrated bending load. Measured: magnitude
    1.01 of the FE's (c was set on it), relative L2 0.17 after removing each rigid part (0.22
    with the extent points at a ball's second moment and centre-to-centre links)."""
    result = compare_free_bending(sofa_liver, TISSUE)
    assert 0.75 < result["ratio"] < 1.25
    assert result["rel_l2"] < 0.25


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


def test_default_organ_clamped_at_its_end_matches_finite_elements(default_organ):
    """The default organ clamped over the 10 % of its length at its max-x end, P1. Measured:
    0.135 / 0.98 at equilibrium and 0.135 / 1.02 for XPBD (P2: 0.153 / 0.91 and 0.135 / 0.95).
    Its min-x end is a thin lobe tip: hung from it the organ sags 7 cm under g/100, out of the
    linear regime, so that end is not a test."""
    clamp = end_clamp(default_organ.surface.vertices, 0.1, axis=0, high_end=True)
    result = compare_with_fe(
        default_organ, TISSUE, clamp, {"gravity": (SMALL_GRAVITY, None)}, order=1
    )["gravity"]
    for solver in ("oracle", "xpbd"):
        assert result[f"{solver}_rel_l2"] < 0.25
        assert 0.8 < result[f"{solver}_ratio"] < 1.25


@pytest.mark.xfail(
    strict=True,
    reason="known gap: hung from the balls of its top 30 % of spheres (a Balls clamp made of "
    "the model's own overlapping balls) the default organ misses the FE sag by 0.45 relative "
    "L2 (magnitude 0.78, P1; the SOFA liver 0.31 / 0.75, P2): the held material of the many "
    "spheres overlapping such a clamp holds too stiffly; docs/deformation.md",
)
def test_default_organ_hung_from_a_band_of_its_balls_matches_finite_elements(default_organ):
    centres, radii = default_organ.sphere_centers, default_organ.sphere_radii
    low, high = centres[:, 1].min(), centres[:, 1].max()
    top = centres[:, 1] >= high - 0.3 * (high - low)
    band = mc.Balls(centres[top], radii[top])
    result = compare_with_fe(
        default_organ, TISSUE, band, {"gravity": ((0.0, -1.0, 0.0), None)}, order=1
    )["gravity"]
    assert result["oracle_rel_l2"] < 0.3
    assert result["xpbd_rel_l2"] < 0.3
