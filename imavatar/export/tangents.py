"""Tangent frames of a UV-mapped mesh and the tangent-space normal map written in them.

glTF gives a vertex a unit tangent t along +u and a sign w; a renderer forms the bitangent
b = w (n x t) per vertex, interpolates n, t and b over the triangle, normalises each and
shades with normalize(T x + B y + N z) for the map's (x, y, z) = 2 rgb - 1 (three.js with
TANGENT attributes, glTF's convention: +y towards the image's top, i.e. decreasing v).
Baking inverts exactly that, so the map holds what the frame the renderer builds needs,
whatever the frame's skew; no MikkTSpace implementation is needed as the tangents travel
with the file.
"""
from __future__ import annotations

import numpy as np


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-20)


def vertex_tangents(vertices: np.ndarray, normals: np.ndarray, uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per-vertex tangents [V, 4]: xyz the unit direction of increasing u orthogonal to the normal,
    w = +-1 so that w (n x t) points up the image (decreasing v).

    vertices [V, 3], normals [V, 3] unit, uv [V, 2] (glTF: v down), faces [F, 3].
    Per face dP/du and dP/dv (Lengyel) are summed at its corners; a vertex whose faces give
    no direction gets any unit vector orthogonal to its normal.
    """
    p, t = vertices[faces], uv[faces]  # [F, 3, 3], [F, 3, 2]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    r = np.where(np.abs(det) > 1e-20, 1.0 / np.where(det == 0, 1.0, det), 0.0)[:, None]
    dp_du = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * r  # [F, 3]
    dp_dv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * r
    tu, tv = np.zeros_like(vertices, dtype=np.float64), np.zeros_like(vertices, dtype=np.float64)
    for k in range(3):
        np.add.at(tu, faces[:, k], dp_du)
        np.add.at(tv, faces[:, k], dp_dv)
    n = _unit(np.asarray(normals, np.float64))
    tan = tu - n * (n * tu).sum(1, keepdims=True)
    # no usable direction: any axis orthogonal to the normal
    fallback = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    tan = np.where(np.linalg.norm(tan, axis=1, keepdims=True) > 1e-12, tan, fallback)
    tan = _unit(tan)
    w = np.where((np.cross(n, tan) * -tv).sum(1) < 0, -1.0, 1.0)
    return np.concatenate([tan, w[:, None]], 1)


def interpolated_frame(normals: np.ndarray, tangents: np.ndarray, faces: np.ndarray, face: np.ndarray,
                       bary: np.ndarray) -> np.ndarray:
    """The renderer's frame at surface points: per-vertex n, t, b = w (n x t) interpolated, each normalised.

    normals [V, 3], tangents [V, 4], face [N], bary [N, 3] -> [N, 3, 3] with columns T, B, N
    """
    b = tangents[:, 3:] * np.cross(normals, tangents[:, :3])
    frame = [_unit(np.einsum("nk,nkd->nd", bary, a[faces[face]])) for a in (tangents[:, :3], b, normals)]
    return np.stack(frame, -1)


def encode_normals(target: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Normal-map texel values [N, 3] in [0, 1] whose decoding in `frame` [N, 3, 3] (columns T, B, N)
    points along the unit normals `target` [N, 3]."""
    ok = np.abs(np.linalg.det(frame)) > 1e-6  # a collapsed frame (tangent along the normal): a flat texel
    m = np.tile([0.0, 0.0, 1.0], (len(target), 1))
    m[ok] = _unit(np.linalg.solve(frame[ok], target[ok][..., None])[..., 0])
    return 0.5 * (m + 1.0)
