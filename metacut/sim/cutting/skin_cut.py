"""The organ's display surface after a stroke: opened along the stroke's sweep, closed by
textured cut faces (``metacut.geometry.surface_cut``, ``metacut.geometry.cut_texture``), and
the rest positions the skin binding sees each vertex from."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from metacut.geometry.cut_texture import CutTile, bake_cut_texture, sample_texture
from metacut.geometry.surface_cut import cut_surface
from metacut.geometry.surface_query import SurfaceQuery
from metacut.io.surface_mesh import CAPSULE, CUT_FACE, SurfaceMesh

#: Rim colour where the organ has no texture (sRGB, a liver capsule's red-brown).
PLAIN_CAPSULE = np.array([150, 70, 60], dtype=np.uint8)

#: Binding positions lie this far inside the surface (m): a vertex on a cut face (on the
#: swept surface) then sees the spheres on its own side only.
BINDING_INSET = 1e-6


class SkinCut(NamedTuple):
    """The surface after a stroke and where its vertices came from."""

    surface: SurfaceMesh
    """The opened, closed surface with its cut faces."""
    sources: np.ndarray
    """(V',) int64 the old surface's vertex of each vertex (-1 for a new one)."""
    rebind: np.ndarray
    """(V',) bool vertices to bind again: new ones, and old ones the cut moved."""


def cut_organ_surface(
    surface: SurfaceMesh,
    polylines: np.ndarray,
    spacing: float,
    query: SurfaceQuery | None = None,
) -> SkinCut | None:
    """``surface`` cut along the sweep between the stroke's rest ``polylines`` ((N + 1, B + 1,
    3), m), its cut faces textured (points ``spacing`` m apart; ``query``: inside queries of
    ``surface``); None when the sweep misses the surface.

    Raises:
        metacut.geometry.surface_cut.SurfaceCutError: the cut could not be made consistent.
    """
    uvs = surface.corner_uvs
    if uvs is None:
        uvs = np.zeros((surface.face_count, 3, 2))
    cut = cut_surface(
        surface.vertices,
        surface.faces,
        surface.materials(),
        uvs,
        polylines,
        spacing=spacing,
        query=query,
    )
    if cut is None:
        return None
    rim_colours = _rim_colours(surface, cut.rim_uvs, cut.rim_materials)
    corner_uvs = cut.corner_uvs.copy()
    old_cut = np.flatnonzero(cut.face_materials == CUT_FACE)
    old_cut = old_cut[~np.isin(old_cut, cut.new_cut_faces)]
    tile = CutTile(
        corner_params=cut.corner_uvs[cut.new_cut_faces],
        rim_params=cut.rim_params,
        rim_colours=rim_colours,
    )
    image, (tile_uvs,) = bake_cut_texture([tile])
    texture, old_scale, new_scale = _stacked(surface.cut_texture, image)
    corner_uvs[old_cut] = _rescaled(corner_uvs[old_cut], *old_scale)
    corner_uvs[cut.new_cut_faces] = _rescaled(tile_uvs, *new_scale)
    rebind = cut.vertex_sources < 0
    rebind[: len(cut.moved)] |= cut.moved
    return SkinCut(
        surface=SurfaceMesh(
            vertices=cut.vertices,
            faces=cut.faces,
            corner_uvs=corner_uvs,
            texture=surface.texture,
            name=surface.name,
            notes=surface.notes,
            face_materials=cut.face_materials,
            cut_texture=texture,
        ),
        sources=cut.vertex_sources,
        rebind=rebind,
    )


def binding_positions(surface: SurfaceMesh) -> np.ndarray:
    """(V, 3) rest positions a vertex's skin binding is seen from, m: a vertex on a cut face
    lies on a swept surface, where the crossing rule would put it on the front side whichever
    side it is on, so it is moved ``BINDING_INSET`` inside, against the mean unit normal of
    its cut faces (the skin's normals, larger and tilted, turned it the wrong way for a few
    lip vertices of a curved cut). The others stay where they are."""
    v, f = surface.vertices, surface.faces
    out = v.copy()
    cut = surface.materials() == CUT_FACE
    if not cut.any():
        return out
    faces = f[cut]
    normals = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    unit = normals / np.where(length > 0.0, length, 1.0)
    summed = np.zeros_like(v)
    for k in range(3):
        np.add.at(summed, faces[:, k], unit)
    size = np.linalg.norm(summed, axis=1, keepdims=True)
    out -= BINDING_INSET * summed / np.where(size > 1e-9, size, np.inf)
    return out


def _rim_colours(surface: SurfaceMesh, uvs: np.ndarray, materials: np.ndarray) -> np.ndarray:
    """(R, 3) uint8 the colour of the face next to each rim point."""
    colours = np.tile(PLAIN_CAPSULE, (len(uvs), 1))
    for material, image in ((CAPSULE, surface.texture), (CUT_FACE, surface.cut_texture)):
        on = materials == material
        if image is not None and on.any():
            colours[on] = sample_texture(image, uvs[on])
    return colours


def _stacked(
    old: np.ndarray | None, new: np.ndarray
) -> tuple[np.ndarray, tuple[float, float, float], tuple[float, float, float]]:
    """``old`` with ``new`` below it (padded to the wider), and the (u scale, v scale, v
    offset) that take each one's UVs (v up) into the stacked image."""
    new = new[..., :3]
    if old is None:
        return new, (1.0, 1.0, 0.0), (1.0, 1.0, 0.0)
    old = old[..., :3]
    width = max(old.shape[1], new.shape[1])
    height = old.shape[0] + new.shape[0]
    out = np.zeros((height, width, 3), dtype=np.uint8)
    out[: old.shape[0], : old.shape[1]] = old
    out[old.shape[0] :, : new.shape[1]] = new
    # v up: the old image's rows 0..h_old-1 are the top, so its v maps to [h_new/H, 1]
    old_scale = (old.shape[1] / width, old.shape[0] / height, new.shape[0] / height)
    new_scale = (new.shape[1] / width, new.shape[0] / height, 0.0)
    return out, old_scale, new_scale


def _rescaled(uvs: np.ndarray, u_scale: float, v_scale: float, v_offset: float) -> np.ndarray:
    out = uvs.copy()
    out[..., 0] *= u_scale
    out[..., 1] = v_offset + v_scale * out[..., 1]
    return out
