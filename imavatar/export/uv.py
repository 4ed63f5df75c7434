"""A UV texture for the export: xatlas unwraps, the texture is sampled per texel.

The texel -> surface point lookup is a vectorised barycentric rasteriser over each
triangle's texel bounding box. Empty texels next to charts are filled from their
neighbours so bilinear/mip filtering does not pull in the background at seams.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from scipy import ndimage


def unwrap(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> vmapping [V'] (original vertex of each new one), faces [F, 3] into the new vertices,
    uv [V', 2] in [0, 1] (glTF orientation: v grows downwards in the image)."""
    import xatlas

    vmapping, new_faces, uv = xatlas.parametrize(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))
    return vmapping.astype(np.int64), new_faces.astype(np.int64), uv.astype(np.float64)


def rasterize_uv(uv: np.ndarray, faces: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which triangle covers each texel centre.

    uv: [V, 2], faces: [F, 3] -> texel flat indices [N], face [N], barycentrics [N, 3]
    """
    p = uv[faces] * size - 0.5  # [F, 3, 2] in texel-centre coordinates (x = column, y = row)
    lo = np.clip(np.floor(p.min(1)).astype(np.int64), 0, size - 1)
    hi = np.clip(np.ceil(p.max(1)).astype(np.int64), 0, size - 1)
    nx, ny = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    counts = nx * ny
    face = np.repeat(np.arange(len(faces)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    x = lo[face, 0] + local % nx[face]
    y = lo[face, 1] + local // nx[face]
    a, b, c = p[face, 0], p[face, 1], p[face, 2]
    q = np.stack([x, y], 1).astype(np.float64)
    v0, v1, v2 = b - a, c - a, q - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    bary = np.stack([1 - l1 - l2, l1, l2], 1)
    inside = ok & (bary >= -1e-9).all(1)
    texel = (y * size + x)[inside]
    # a texel on a shared edge: keep one triangle
    texel, first = np.unique(texel, return_index=True)
    return texel, face[inside][first], bary[inside][first]


def dilate(image: np.ndarray, covered: np.ndarray, passes: int = 8) -> np.ndarray:
    """Grow the covered texels' colours into the empty ones. image [S, S, 3], covered [S, S]"""
    img, mask = image.astype(np.float64).copy(), covered.astype(np.float64)
    for _ in range(passes):
        num = ndimage.uniform_filter(img * mask[..., None], size=(3, 3, 1), mode="nearest")
        den = ndimage.uniform_filter(mask, size=3, mode="nearest")
        grow = (mask == 0) & (den > 0)
        img[grow] = num[grow] / den[grow][:, None]
        mask = np.where(grow, 1.0, mask)
    return img


def bake_texture(uv: np.ndarray, faces: np.ndarray, size: int,
                 color_at: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
    """color_at(face [N], bary [N, 3]) -> sRGB [N, 3] in [0, 1]; -> uint8 image [S, S, 3]"""
    texel, face, bary = rasterize_uv(uv, faces, size)
    image = np.zeros((size * size, 3))
    image[texel] = color_at(face, bary)
    covered = np.zeros(size * size, bool)
    covered[texel] = True
    out = dilate(image.reshape(size, size, 3), covered.reshape(size, size))
    return (out.clip(0, 1) * 255).round().astype(np.uint8)
