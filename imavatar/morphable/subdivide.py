"""Midpoint subdivision of a head spec: four triangles per face, every field interpolated.

The new vertices sit at edge midpoints on the base surface (no smoothing), with the mean
of their two ends' blendshapes, correctives, skinning weights and colours, so the dense
head poses exactly like the base head's surface. The joint regressor keeps its weights on
the original vertices (listed first), so the joints do not change either; landmarks keep
their points through re-expressed barycentric coordinates.
"""
from __future__ import annotations

import numpy as np

from .spec import HeadSpec


def _edge_midpoints(faces: np.ndarray, n_verts: int) -> tuple[np.ndarray, np.ndarray]:
    """faces [F, 3] -> unique edges [E, 2] and, per face, the new vertex index of edges
    (0-1, 1-2, 2-0) [F, 3] (new vertices are numbered n_verts + edge index)."""
    corners = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], 1)  # [F, 3, 2]
    keys = np.sort(corners.reshape(-1, 2), axis=1)
    edges, inverse = np.unique(keys, axis=0, return_inverse=True)
    return edges, n_verts + inverse.reshape(-1, 3)


def _landmarks(lmk_faces: np.ndarray, lmk_bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Base-face landmarks [68] + barycentrics [68, 3] -> the same points on the four sub-faces."""
    sub, bary = np.empty_like(lmk_faces), np.empty_like(lmk_bary)
    for i, (f, (u, v, w)) in enumerate(zip(lmk_faces, lmk_bary)):
        # sub-face order matches subdivide(): corner 0, corner 1, corner 2, centre
        if u >= 0.5:
            sub[i], bary[i] = 4 * f, (2 * u - 1, 2 * v, 2 * w)  # (c0, m01, m20)
        elif v >= 0.5:
            sub[i], bary[i] = 4 * f + 1, (2 * v - 1, 2 * w, 2 * u)  # (c1, m12, m01)
        elif w >= 0.5:
            sub[i], bary[i] = 4 * f + 2, (2 * w - 1, 2 * u, 2 * v)  # (c2, m20, m12)
        else:
            sub[i], bary[i] = 4 * f + 3, (1 - 2 * w, 1 - 2 * u, 1 - 2 * v)  # (m01, m12, m20)
    return sub.astype(np.int64), bary


def _split_faces(faces: np.ndarray, mid: np.ndarray) -> np.ndarray:
    """faces [F, 3] and their edges' new vertices [F, 3] -> the 4F sub-faces, face f's at 4f .. 4f + 3
    (corner 0, corner 1, corner 2, centre)."""
    c0, c1, c2 = faces.T
    m01, m12, m20 = mid.T
    return np.stack([np.stack([c0, m01, m20], 1), np.stack([c1, m12, m01], 1),
                     np.stack([c2, m20, m12], 1), np.stack([m01, m12, m20], 1)], 1).reshape(-1, 3)


def midpoint_levels(faces: np.ndarray, n_verts: int, levels: int) -> tuple[list[np.ndarray], np.ndarray]:
    """`levels` midpoint subdivisions of a mesh's connectivity: -> (the edges [E_l, 2] each level splits, in
    the numbering of that level's input, and the final faces [F 4^levels, 3]). Level 1 numbers its vertices
    as subdivide() does."""
    edges_all, f, n = [], np.asarray(faces, np.int64), int(n_verts)
    for _ in range(levels):
        edges, mid = _edge_midpoints(f, n)
        edges_all.append(edges)
        f, n = _split_faces(f, mid), n + len(edges)
    return edges_all, f


def midpoint_vertices(vertices: np.ndarray, edges: list[np.ndarray]) -> np.ndarray:
    """vertices [..., V, C] -> the vertices of the midpoint levels `edges` (midpoint_levels) [..., V_L, C]:
    every field (positions, colours, labels as floats) averaged along the split edges."""
    v = np.asarray(vertices)
    for e in edges:
        v = np.concatenate([v, 0.5 * (v[..., e[:, 0], :] + v[..., e[:, 1], :])], axis=-2)
    return v


def subdivide(spec: HeadSpec) -> HeadSpec:
    """-> a head with V + E vertices and 4F faces that poses like `spec` on its surface."""
    V = spec.num_vertices
    edges, mid = _edge_midpoints(spec.faces, V)
    faces = _split_faces(spec.faces, mid)

    def dense(a: np.ndarray) -> np.ndarray:  # a: [V, ...] -> [V + E, ...]
        return np.concatenate([a, 0.5 * (a[edges[:, 0]] + a[edges[:, 1]])]).astype(a.dtype)

    lmk_faces, lmk_bary = (None, None) if spec.lmk_faces is None else _landmarks(spec.lmk_faces, spec.lmk_bary)
    j_reg = np.concatenate([spec.j_regressor, np.zeros((spec.j_regressor.shape[0], len(edges)),
                                                       spec.j_regressor.dtype)], 1)
    return HeadSpec(
        v_template=dense(spec.v_template), faces=faces.astype(np.int64), expr_dirs=dense(spec.expr_dirs),
        pose_dirs=dense(spec.pose_dirs), weights=dense(spec.weights), j_regressor=j_reg,
        lmk_faces=lmk_faces, lmk_bary=lmk_bary,
        colors=None if spec.colors is None else dense(spec.colors), parents=spec.parents.copy(), name=spec.name)
