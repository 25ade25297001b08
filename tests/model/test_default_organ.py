"""The built-in default organ: a closed, textured, liver-sized surface, and a model that meets the
construction targets."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from metacut import default_organ
from metacut.model.default_organ import default_surface
from tests.model.test_builder import assert_targets


@pytest.fixture(scope="module")
def surface():
    return default_surface(seed=0)


def test_closed_single_shell_genus_zero_outward(surface):
    mesh = trimesh.Trimesh(surface.vertices, surface.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.euler_number == 2
    assert len(mesh.split(only_watertight=False)) == 1
    assert surface.volume() > 0.0
    areas = surface.face_areas()
    assert areas.min() > 1e-12 * surface.bbox_diagonal() ** 2


def test_liver_sized_and_y_up(surface):
    extent = surface.vertices.max(axis=0) - surface.vertices.min(axis=0)
    assert 0.15 <= extent.max() <= 0.20
    assert 0.8e-3 <= surface.volume() <= 1.8e-3  # litres: a small to large adult liver
    assert np.argmin(extent) == 1  # the flattest axis is y: the organ lies on its back, y up
    assert 10_000 <= surface.face_count <= 20_000


def test_uvs_and_a_tissue_texture(surface):
    uv = surface.corner_uvs
    assert uv.shape == (surface.face_count, 3, 2)
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    assert np.ptp(uv, axis=1).max() <= 0.5  # no triangle stretched across a seam
    texture = surface.texture
    assert texture.dtype == np.uint8 and texture.ndim == 3 and texture.shape[2] == 3
    mean = texture.reshape(-1, 3).mean(axis=0)
    assert mean[0] > mean[1] and mean[0] > mean[2]  # reddish
    assert texture.reshape(-1, 3).std(axis=0).min() > 3.0  # not a flat colour


def test_deterministic_for_a_seed_and_varied_across_seeds(surface):
    again = default_surface(seed=0)
    np.testing.assert_array_equal(again.vertices, surface.vertices)
    np.testing.assert_array_equal(again.faces, surface.faces)
    np.testing.assert_array_equal(again.texture, surface.texture)
    other = default_surface(seed=1)
    assert other.vertices.shape != surface.vertices.shape or not np.array_equal(
        other.vertices, surface.vertices
    )


def test_default_organ_model_reaches_the_targets():
    organ = default_organ(spheres=500)
    assert organ.surface.name == "default"
    # the target count is an upper bound: the build stops once every sample point is covered
    assert 300 <= organ.sphere_count <= 500
    assert_targets(organ.report())
    assert organ.build["warnings"] == []
