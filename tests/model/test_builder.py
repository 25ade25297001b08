"""Building organ models: analytic shapes with known answers, the SOFA liver targets, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from metacut import BuildError, SurfaceMesh, build_organ
from metacut.geometry.skin_binding import blend_skin
from metacut.geometry.sphere_graph import component_count

# Targets of issue 2 (coverage judged together with the volume outside the organ).
TARGETS = {
    "coverage": (">=", 0.97),
    "outside_fraction": ("<=", 0.01),
    "protrusion_max_m": ("<=", 1e-3),
    "surface_gap_mean_rel": ("<=", 0.003),
    "surface_gap_max_rel": ("<=", 0.02),
}


def surface_of(mesh: trimesh.Trimesh, name: str) -> SurfaceMesh:
    return SurfaceMesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        name=name,
    )


def assert_targets(report: dict) -> None:
    for key, (op, bound) in TARGETS.items():
        value = report[key]
        ok = value >= bound if op == ">=" else value <= bound
        assert ok, f"{key} = {value:.5g}, target {op} {bound}"
    assert report["components"] == 1
    assert report["links_per_sphere_max"] <= 9


@pytest.fixture(scope="module")
def ball_organ():
    return build_organ(surface_of(trimesh.creation.icosphere(4, radius=0.05), "ball"), spheres=200)


def test_a_ball_is_one_sphere_covering_it(ball_organ):
    report = ball_organ.report()
    assert report["spheres"] == 1
    np.testing.assert_allclose(ball_organ.sphere_centers[0], 0.0, atol=2e-3)
    assert report["coverage"] > 0.995
    assert report["outside_fraction"] < 0.01
    np.testing.assert_allclose(ball_organ.skin_weights[:, 0], 1.0)


def test_box_reaches_the_targets():
    box = trimesh.creation.box((0.12, 0.08, 0.06)).subdivide().subdivide().subdivide()
    organ = build_organ(surface_of(box, "box"), spheres=500, seed=0)
    assert organ.sphere_count == 500
    assert_targets(organ.report())


def test_capsule_reaches_the_targets():
    capsule = trimesh.creation.capsule(height=0.12, radius=0.03, count=[48, 48])
    organ = build_organ(surface_of(capsule, "capsule"), spheres=300, seed=0)
    assert_targets(organ.report())
    # the largest inscribed ball of the capsule is its radius (inscribed radius of the 48-gon,
    # 0.02994 m, plus at most the 0.25 mm allowance) and is centred on the medial axis x = y = 0;
    # a centre off the axis by e has D(c) <= 0.02994 - e, so balls within 50 um of the largest
    # are within about 50 um of the axis, and inside the cylinder part |z| <= 0.06
    radii = organ.sphere_radii
    assert 0.02994 <= radii.max() <= 0.02994 + 2.5e-4
    large = radii > radii.max() - 5e-5
    assert large.sum() >= 5
    np.testing.assert_allclose(organ.sphere_centers[large, :2], 0.0, atol=1.2e-4)
    assert np.all(np.abs(organ.sphere_centers[large, 2]) <= 0.0605)


@pytest.fixture(scope="module")
def liver(shared_data):
    return build_organ(
        shared_data / "sofa" / "liver-smoothUV.obj",
        texture=shared_data / "sofa" / "liver-texture-square.png",
        scale=0.03,
        spheres=500,
        seed=1,
    )


def test_sofa_liver_reaches_the_targets(liver):
    report = liver.report()
    assert report["spheres"] == 500
    assert_targets(report)
    # the minimum-radius rule: r >= 0.25 r_eq (r_eq = radius of a ball of volume V / S)
    assert report["radius_min_m"] >= liver.build["min_radius_m"] - 1e-12
    np.testing.assert_allclose(report["mesh_volume_m3"], 1.0602e-3, rtol=1e-3)


def test_mass_is_density_times_volume(liver):
    np.testing.assert_allclose(
        liver.sphere_masses.sum(), 1060.0 * liver.surface.volume(), rtol=1e-12
    )
    assert np.all(liver.sphere_masses > 0.0)


def test_graph_is_connected_capped_and_consistent(liver):
    links = liver.link_pairs
    assert component_count(links, liver.sphere_count) == 1
    degree = np.bincount(links.ravel(), minlength=liver.sphere_count)
    assert degree.min() >= 1 and degree.max() <= 9
    np.testing.assert_array_equal(np.diff(liver.sphere_neighbor_offsets), degree)
    lengths = np.linalg.norm(
        liver.sphere_centers[links[:, 0]] - liver.sphere_centers[links[:, 1]], axis=1
    )
    np.testing.assert_array_equal(liver.link_rest_lengths, lengths)


def test_liver_skin_binding_reproduces_the_rest_surface(liver):
    np.testing.assert_allclose(liver.skin_weights.sum(axis=1), 1.0, atol=1e-14)
    rest = blend_skin(
        liver.skin_sphere_indices,
        liver.skin_weights,
        liver.surface.vertices,
        liver.sphere_centers,
        liver.sphere_centers,
    )
    np.testing.assert_allclose(rest, liver.surface.vertices, rtol=0, atol=1e-15)


def test_no_sphere_protrudes_beyond_the_allowance(liver):
    from metacut.geometry.surface_query import SurfaceQuery

    query = SurfaceQuery(liver.surface.vertices, liver.surface.faces)
    assert np.all(query.inside(liver.sphere_centers))
    slack = liver.sphere_radii - query.distance(liver.sphere_centers)
    assert slack.max() <= liver.build["protrusion_allowance_m"] + 1e-12


def test_same_seed_same_file_and_another_seed_another_packing(tmp_path):
    capsule = surface_of(trimesh.creation.capsule(height=0.08, radius=0.015, count=[24, 24]), "c")
    paths = []
    for index, seed in enumerate((3, 3, 4)):
        organ = build_organ(capsule, spheres=60, seed=seed)
        paths.append(tmp_path / f"{index}.organ")
        organ.save(paths[-1])
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert paths[0].read_bytes() != paths[2].read_bytes()


def test_two_shells_give_two_components_and_both_are_filled():
    first = trimesh.creation.box((0.06, 0.04, 0.04))
    second = trimesh.creation.box((0.04, 0.04, 0.04))
    second.apply_translation([0.1, 0.0, 0.0])
    both = trimesh.util.concatenate([first, second])
    organ = build_organ(surface_of(both, "pair"), spheres=300)
    report = organ.report()
    assert report["components"] == 2
    assert set(np.unique(organ.sphere_shells)) == {0, 1}
    assert report["coverage"] > 0.93
    # spheres go where the volume is: the first box has 1.5 times the second's volume
    per_shell = np.bincount(organ.sphere_shells)
    assert 1.0 < per_shell[0] / per_shell[1] < 2.5
    shells = organ.sphere_shells
    assert np.all(shells[organ.link_pairs[:, 0]] == shells[organ.link_pairs[:, 1]])


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"spheres": 0}, "spheres must be an integer in [1, 100000], got 0"),
        ({"seed": -1}, "seed must be a non-negative integer, got -1"),
        ({"density": float("nan")}, "density must be a positive number of kg/m^3, got nan"),
        ({"protrusion_m": 0.5}, "protrusion_m must be in [0, 0.01) m, got 0.5"),
        ({"colour": "red"}, "unknown build option"),
    ],
)
def test_bad_parameters_are_refused_with_the_value(options, message):
    ball = surface_of(trimesh.creation.icosphere(2, radius=0.05), "ball")
    with pytest.raises(BuildError) as error:
        build_organ(ball, **options)
    assert message in str(error.value)


def test_a_thin_slab_builds_and_warns_how_many_spheres_it_needs(shared_data):
    organ = build_organ(shared_data / "sofa_env/tissue_retraction/tissue_surface.obj", spheres=300)
    report = organ.report()
    assert report["coverage"] < 0.9
    (warning,) = organ.build["warnings"]
    assert warning.startswith(f"coverage is only {report['coverage']:.3f}: the organ is thin")
    assert "spheres would fill it (--spheres)" in warning


def test_a_shell_too_small_for_any_sphere_is_reported():
    organ_box = trimesh.creation.box((0.08, 0.05, 0.05))
    speck = trimesh.creation.box((1e-4, 1e-4, 1e-4))
    speck.apply_translation([0.1, 0.0, 0.0])
    organ = build_organ(
        surface_of(trimesh.util.concatenate([organ_box, speck]), "speck"), spheres=60
    )
    assert organ.report()["components"] == 1
    assert any("hold no sphere" in w for w in organ.build["warnings"])
    np.testing.assert_allclose(organ.skin_weights.sum(axis=1), 1.0)
