"""Triangle-mesh helpers every layer shares (pure numpy; imports nothing else of ours).

  vertex_normals(vertices, faces)     area-weighted unit normals, zero where undefined
  closest_on_triangles(points, tri)   closest point of triangles to points: squared distances and barycentrics

Connected components: `trimesh.Trimesh.split` (by shared edges) where a mesh is a Trimesh
(extract/marching.py); the built-in head's construction keeps its own vertex-connectivity pass
(morphable/builtin/mesh.py), whose vertex order the head's arrays depend on.
"""
from __future__ import annotations

import numpy as np


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, in the vertices' dtype.

    vertices: [V, 3] float, faces: [F, 3] -> [V, 3]; zero for a vertex with no face or only
    degenerate ones (a caller whose format needs unit normals fills those itself).
    """
    tri = vertices[faces]  # [F, 3, 3]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 x area
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], face_n)
    length = np.sqrt(np.einsum("...i,...i->...", n, n))
    return n / np.maximum(length, 1e-20)[:, None]


def closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point of each triangle to each point (Ericson, Real-Time Collision Detection 5.1.5:
    region tests against the vertices, edges and face, vectorised).

    p: [N, 3], tri: [N, 3, 3] or [N, T, 3, 3] -> squared distances [N] or [N, T] and barycentrics
    [..., 3]. (`trimesh.triangles.closest_point` gives the same points, without barycentrics.)
    """
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    q = p.reshape(p.shape[:1] + (1,) * (tri.ndim - 3) + p.shape[1:])
    ab, ac, ap = b - a, c - a, q - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = q - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = q - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    eps = 1e-30
    denom = va + vb + vc
    v = vb / np.where(np.abs(denom) > eps, denom, eps)
    w = vc / np.where(np.abs(denom) > eps, denom, eps)
    bary = np.stack([1 - v - w, v, w], -1)  # interior by default
    cases = [  # (condition, barycentrics), applied in reverse priority so the first wins
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), "bc"),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), "ac"),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), "ab"),
        ((d6 >= 0) & (d5 <= d6), "c"),
        ((d3 >= 0) & (d4 <= d3), "b"),
        ((d1 <= 0) & (d2 <= 0), "a"),
    ]
    for cond, kind in cases:
        if kind == "a":
            val = np.broadcast_to([1.0, 0, 0], bary.shape)
        elif kind == "b":
            val = np.broadcast_to([0, 1.0, 0], bary.shape)
        elif kind == "c":
            val = np.broadcast_to([0, 0, 1.0], bary.shape)
        elif kind == "ab":
            t = d1 / np.where(np.abs(d1 - d3) > eps, d1 - d3, eps)
            val = np.stack([1 - t, t, np.zeros_like(t)], -1)
        elif kind == "ac":
            t = d2 / np.where(np.abs(d2 - d6) > eps, d2 - d6, eps)
            val = np.stack([1 - t, np.zeros_like(t), t], -1)
        else:
            t = (d4 - d3) / np.where(np.abs((d4 - d3) + (d5 - d6)) > eps, (d4 - d3) + (d5 - d6), eps)
            val = np.stack([np.zeros_like(t), 1 - t, t], -1)
        bary = np.where(cond[..., None], val, bary)
    closest = np.einsum("ntk,ntkd->ntd" if tri.ndim == 4 else "nk,nkd->nd", bary, tri)
    return ((closest - q) ** 2).sum(-1), bary
