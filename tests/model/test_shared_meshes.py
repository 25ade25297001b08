"""Every closed organ mesh in ../shared/data builds into a sound model (bench/meshes.py's list)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from metacut import build_organ

_spec = importlib.util.spec_from_file_location(
    "bench_meshes", Path(__file__).resolve().parents[2] / "bench" / "meshes.py"
)
_bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_bench)


@pytest.mark.parametrize(("relative", "units"), _bench.CLOSED_MESHES, ids=lambda v: str(v))
def test_closed_mesh_builds(shared_data, relative, units):
    organ = build_organ(shared_data / relative, spheres=150, seed=1, **units)
    report = organ.report()
    shells = len(np.unique(organ.sphere_shells))
    assert report["components"] == shells
    assert 1 <= report["links_per_sphere_max"] <= 9
    assert report["protrusion_max_m"] <= 2.5e-4 + 1e-12
    np.testing.assert_allclose(report["mass_kg"], 1060.0 * report["mesh_volume_m3"], rtol=1e-12)
    np.testing.assert_allclose(organ.skin_weights.sum(axis=1), 1.0, atol=1e-12)
    # thin walls (HuBMAP capsules) and the tissue slab: 150 spheres cannot fill them and the
    # build says so (their union holds too few evaluation points for the outside figure)
    coverage_warned = any(w.startswith("coverage is only") for w in organ.build["warnings"])
    assert coverage_warned == (report["coverage"] < 0.9)
    if not coverage_warned:
        assert report["outside_fraction"] <= 0.01
