"""The surface's two materials in one texture: capsule and cut images side by side.

polyscope takes one texture per colour quantity, and the surface has two images: the organ's
own skin (``CAPSULE`` faces) and the interior tissue that cut faces show (``CUT_FACE`` faces,
``metacut.io.surface_mesh``). :func:`texture_atlas` puts them side by side in one image and
:func:`atlas_corner_uvs` moves each face's UVs into its material's part of it, so the whole
surface stays one mesh: a frame moves its vertices only, and the atlas is built again only when
the images change (a stroke's finish adds cut faces but keeps the images).

Without a texture, a material shows a small image of its plain colour; without corner UVs the
viewer colours the faces by material instead (:data:`MATERIAL_COLORS`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from metacut.io.surface_mesh import CAPSULE, CUT_FACE
from metacut.viewer.viewer import ViewerError

PLAIN_SURFACE_COLOR = (0.80, 0.45, 0.42)
"""RGB in [0, 1] of capsule faces without a texture."""

CUT_FACE_COLOR = (0.62, 0.22, 0.24)
"""RGB in [0, 1] of cut faces without a cut texture (darker than the capsule: the inside)."""

MATERIAL_COLORS = np.zeros((2, 3))
"""(2, 3) plain colour of each material, indexed by its value (CAPSULE, CUT_FACE)."""
MATERIAL_COLORS[CAPSULE] = PLAIN_SURFACE_COLOR
MATERIAL_COLORS[CUT_FACE] = CUT_FACE_COLOR

SOLID_IMAGE_SIZE = 4
"""Pixels on a side of the plain-colour image that stands in for a missing texture."""


@dataclass(frozen=True)
class TextureAtlas:
    """Images side by side in one, each at the top of its column.

    Attributes:
        image: (H, W, 3) float32 in [0, 1], row 0 at the top; below a shorter image its last
            row repeats (so filtering at its lower edge reads no other colour).
        boxes: (M, 4) float64 ``[u0, v0, u1, v1]`` of image m in the atlas's UVs (v up).
        sizes: (M, 2) int64 (width, height) pixels of image m.
    """

    image: np.ndarray
    boxes: np.ndarray
    sizes: np.ndarray


def texture_atlas(images: Sequence[np.ndarray]) -> TextureAtlas:
    """The atlas of ``images`` ((H_m, W_m, 3 or 4) uint8 each; alpha is dropped), left to
    right in the order given."""
    if not images:
        raise ViewerError("texture_atlas needs at least one image, got none")
    for index, image in enumerate(images):
        if image.ndim != 3 or image.shape[2] < 3 or image.dtype != np.uint8:
            raise ViewerError(
                f"texture image {index} must be (H, W, 3) uint8, got {image.shape} {image.dtype}"
            )
    height = max(image.shape[0] for image in images)
    columns = [
        np.pad(image[..., :3], ((0, height - image.shape[0]), (0, 0), (0, 0)), mode="edge")
        for image in images
    ]
    atlas = np.concatenate(columns, axis=1).astype(np.float32) / np.float32(255.0)
    sizes = np.array([(image.shape[1], image.shape[0]) for image in images], dtype=np.int64)
    width = int(sizes[:, 0].sum())
    left = np.concatenate([[0], np.cumsum(sizes[:, 0])[:-1]])
    boxes = np.stack(
        [
            left / width,
            1.0 - sizes[:, 1] / height,
            (left + sizes[:, 0]) / width,
            np.ones(len(images)),
        ],
        axis=1,
    )
    return TextureAtlas(image=atlas, boxes=boxes, sizes=sizes)


def atlas_corner_uvs(
    atlas: TextureAtlas, corner_uvs: np.ndarray, materials: np.ndarray
) -> np.ndarray:
    """(F * 3, 2) float64 corner UVs into ``atlas``: face f's UVs (``corner_uvs`` (F, 3, 2),
    v up) moved into the box of image ``materials[f]``.

    A face whose UVs lie outside [0, 1] (a tiled texture) moves by whole tiles to its
    centroid's tile first; then every UV is clamped half a texel inside its image, so that
    filtering never reads the neighbouring image (a face across a tile seam is clamped).
    """
    uv = np.array(corner_uvs, dtype=np.float64)
    mean = uv.mean(axis=1, keepdims=True)
    uv -= np.where((mean < 0.0) | (mean > 1.0), np.floor(mean), 0.0)
    half = 0.5 / atlas.sizes[materials][:, None, :]
    uv = np.clip(uv, half, 1.0 - half)
    box = atlas.boxes[materials]
    low = box[:, None, :2]
    return (low + uv * (box[:, None, 2:] - low)).reshape(-1, 2)


def material_images(textures: tuple[np.ndarray | None, np.ndarray | None]) -> list[np.ndarray]:
    """The image of each material, indexed by its value, from ``Simulation.surface_textures()``
    (capsule image, cut image): a missing one is a small image of the material's plain colour."""
    images: list[np.ndarray] = [np.zeros((1, 1, 3), dtype=np.uint8)] * len(MATERIAL_COLORS)
    for material, texture in zip((CAPSULE, CUT_FACE), textures, strict=True):
        if texture is None:
            rgb = np.round(MATERIAL_COLORS[material] * 255.0).astype(np.uint8)
            texture = np.broadcast_to(rgb, (SOLID_IMAGE_SIZE, SOLID_IMAGE_SIZE, 3))
        images[material] = np.asarray(texture)
    return images


def face_materials(sim: Any, face_count: int) -> np.ndarray:
    """(F,) int64 ``sim.surface_face_materials()``, checked against the F faces drawn.

    Raises:
        ViewerError: a wrong shape or a material other than CAPSULE (0) and CUT_FACE (1).
    """
    materials = np.asarray(sim.surface_face_materials())
    if materials.shape != (face_count,):
        raise ViewerError(
            f"surface_face_materials must hold one material per face, shape ({face_count},), "
            f"got {materials.shape}"
        )
    unknown = materials[(materials != CAPSULE) & (materials != CUT_FACE)]
    if unknown.size:
        raise ViewerError(
            f"surface_face_materials must be CAPSULE ({CAPSULE}) or CUT_FACE ({CUT_FACE}), "
            f"got {int(unknown[0])}"
        )
    return materials.astype(np.int64, copy=False)
