"""A UV texture for the export: xatlas unwraps, the texture is sampled per texel.

The texel -> surface point lookup is a vectorised barycentric rasteriser over each
triangle's texel bounding box. Empty texels take the value of the nearest covered one,
so bilinear and mip filtering never pull in a background colour at the seams.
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


def rasterize_uv(uv: np.ndarray, faces: np.ndarray, size: int,
                 batch_texels: int = 1 << 18) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which triangle covers each texel centre.

    uv: [V, 2], faces: [F, 3] -> texel flat indices [N], face [N], barycentrics [N, 3]
    The candidates (each triangle's texel bounding box) are tested in batches of about
    `batch_texels`, which bounds the memory whatever the texture size.
    """
    p = uv[faces] * size - 0.5  # [F, 3, 2] in texel-centre coordinates (x = column, y = row)
    lo = np.clip(np.floor(p.min(1)).astype(np.int64), 0, size - 1)
    hi = np.clip(np.ceil(p.max(1)).astype(np.int64), 0, size - 1)
    counts = (hi[:, 0] - lo[:, 0] + 1) * (hi[:, 1] - lo[:, 1] + 1)
    cum = np.cumsum(counts)
    cuts = np.unique(np.r_[0, np.searchsorted(cum, np.arange(batch_texels, cum[-1], batch_texels)), len(faces)])
    parts = [_rasterize_faces(p, lo, hi, np.arange(a, b), size) for a, b in zip(cuts[:-1], cuts[1:])]
    texel, face, bary = (np.concatenate(x) for x in zip(*parts))
    # a texel on a shared edge: keep one triangle (the first)
    texel, first = np.unique(texel, return_index=True)
    return texel, face[first], bary[first]


def _rasterize_faces(p: np.ndarray, lo: np.ndarray, hi: np.ndarray, which: np.ndarray,
                     size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The covered texels of the faces `which` [n]: texel [M], face [M], bary [M, 3] (texel order not unique)."""
    nx, ny = hi[which, 0] - lo[which, 0] + 1, hi[which, 1] - lo[which, 1] + 1
    counts = nx * ny
    k = np.repeat(np.arange(len(which)), counts)
    face = which[k]
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    x = lo[face, 0] + local % nx[k]
    y = lo[face, 1] + local // nx[k]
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
    return (y * size + x)[inside], face[inside], bary[inside]


def dilate(image: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """Give every empty texel the value of the nearest covered one. image [S, S, C], covered [S, S]"""
    _, (row, col) = ndimage.distance_transform_edt(~covered, return_indices=True)
    return image[row, col]


def bake_texture(uv: np.ndarray, faces: np.ndarray, size: int,
                 sample: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
    """sample(face [N], bary [N, 3]) -> values [N, C] in [0, 1] (e.g. sRGB); -> uint8 image [S, S, C]"""
    texel, face, bary = rasterize_uv(uv, faces, size)
    values = sample(face, bary)
    image = np.zeros((size * size, values.shape[1]), np.float32)
    image[texel] = values
    covered = np.zeros(size * size, bool)
    covered[texel] = True
    out = dilate(image.reshape(size, size, -1), covered.reshape(size, size))
    return (out.clip(0, 1) * 255).round().astype(np.uint8)
