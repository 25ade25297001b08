"""Organs shared by the verification tests (built once per session)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import metacut as mc
from metacut.io.surface_mesh import SurfaceMesh


def box_organ(length: float, height: float, width: float, *, spheres: int) -> mc.Organ:
    """Organ of a box ``[0, length] x [-h/2, h/2] x [-w/2, w/2]`` (m), twice-subdivided faces."""
    mesh = trimesh.creation.box(extents=[length, height, width]).subdivide().subdivide()
    surface = SurfaceMesh(
        vertices=np.asarray(mesh.vertices) + np.array([length / 2.0, 0.0, 0.0]),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        name="box",
    )
    return mc.build_organ(surface, spheres=spheres, seed=1)


@pytest.fixture(scope="session")
def small_organ() -> mc.Organ:
    """The default liver with 150 spheres (fast to step)."""
    return mc.default_organ(spheres=150)
