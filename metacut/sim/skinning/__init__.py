"""Skinning: the display surface follows the spheres (per-frame numba kernels, no allocation)."""

from metacut.sim.skinning.eval_skin import (
    eval_skin,
    locality_order,
    vertex_face_csr,
    vertex_normals,
)
from metacut.sim.skinning.kernels import skin_frame

__all__ = ["eval_skin", "locality_order", "skin_frame", "vertex_face_csr", "vertex_normals"]
