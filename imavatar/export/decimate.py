"""Decimation of the export mesh to about a target face count, and moving per-vertex
attributes onto the new vertices."""
from __future__ import annotations

import numpy as np

from ..errors import ImavatarError
from ..mesh_utils import closest_on_triangles
from ..morphable.builtin.decimate import decimate


def decimate_to(vertices: np.ndarray, faces: np.ndarray, target_faces: int, rounds: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Edge-collapse decimation with a uniform target edge length, tuned (F ~ 1 / length^2)
    until the face count is near `target_faces`. -> vertices [V', 3], faces [F', 3]"""
    if target_faces < 4:
        raise ImavatarError(f"--decimate {target_faces}: expected a face count of at least 4")
    if target_faces >= len(faces):
        return vertices, faces
    e = vertices[faces[:, [1, 2, 0]]] - vertices[faces]
    length = float(np.linalg.norm(e, axis=-1).mean()) * np.sqrt(len(faces) / target_faces)
    best = (vertices, faces)
    for _ in range(rounds):
        v, f = decimate(vertices, faces, lambda p, s=length: np.full(len(p), s))
        if abs(len(f) - target_faces) < abs(len(best[1]) - target_faces):
            best = (v, f)
        if abs(len(f) - target_faces) <= 0.1 * target_faces:
            break
        length *= np.sqrt(len(f) / target_faces)
    return best


def closest_surface_points(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                           k: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project points [N, 3] lying near the mesh onto it -> positions [N, 3], face [N], bary [N, 3].

    Candidates are the faces around the k nearest vertices, which finds the true closest
    face for points within about an edge length of the surface (decimated vertices).
    """
    from scipy.spatial import cKDTree

    _, near = cKDTree(vertices).query(points, k=min(k, len(vertices)))
    near = near.reshape(len(points), -1)
    # faces around each vertex, padded to the largest valence
    order = np.argsort(faces.ravel(), kind="stable")
    vert_of = faces.ravel()[order]
    start = np.searchsorted(vert_of, np.arange(len(vertices)))
    count = np.bincount(vert_of, minlength=len(vertices))
    valence = int(count.max())
    slot = np.minimum(start[:, None] + np.arange(valence), len(order) - 1)
    ring = np.where(np.arange(valence) < count[:, None], order[slot] // 3, -1)  # [V, valence]
    cand = ring[near].reshape(len(points), -1)  # [N, k * valence]
    cand = np.where(cand < 0, cand.max(1, keepdims=True), cand)
    N, C = cand.shape
    tri = vertices[faces[cand.ravel()]]
    _, bary = closest_on_triangles(np.repeat(points, C, 0), tri)
    pos = np.einsum("nk,nkd->nd", bary, tri)
    dist = np.linalg.norm(pos - np.repeat(points, C, 0), axis=1).reshape(N, C)
    best = dist.argmin(1)
    pick = np.arange(N) * C + best
    return pos[pick], cand[np.arange(N), best], bary[pick]


def interpolate(values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex values [V, ...] at (face [N], bary [N, 3])."""
    corner = values[faces[face]]  # [N, 3, ...]
    return np.einsum("nk,nk...->n...", bary, corner)
