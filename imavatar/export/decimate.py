"""Decimation of the export mesh to about a target face count, and moving per-vertex
attributes onto the new vertices."""
from __future__ import annotations

import numpy as np
from ..errors import ImavatarError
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


def closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Closest points' barycentrics on triangles: p [N, 3], tri [N, 3, 3] -> [N, 3].

    Region tests of the point against the triangle's vertices, edges and face
    (Ericson, Real-Time Collision Detection, 5.1.5), vectorised over N.
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    dot = lambda u, v: (u * v).sum(-1)  # noqa: E731
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp, cp = p - b, p - c
    d3, d4, d5, d6 = dot(ab, bp), dot(ac, bp), dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    safe = lambda x: np.where(np.abs(x) > 1e-30, x, 1e-30)  # noqa: E731
    denom = safe(va + vb + vc)
    v, w = vb / denom, vc / denom
    out = np.stack([1 - v - w, v, w], 1)  # inside the face
    regions = [
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda: np.stack([1 - d1 / safe(d1 - d3), d1 / safe(d1 - d3), 0 * d1], 1)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda: np.stack([1 - d2 / safe(d2 - d6), 0 * d2, d2 / safe(d2 - d6)], 1)),
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), lambda: (lambda t: np.stack([0 * t, 1 - t, t], 1))(
            (d4 - d3) / safe((d4 - d3) + (d5 - d6)))),
        ((d1 <= 0) & (d2 <= 0), lambda: np.tile([1.0, 0, 0], (len(p), 1))),
        ((d3 >= 0) & (d4 <= d3), lambda: np.tile([0, 1.0, 0], (len(p), 1))),
        ((d6 >= 0) & (d5 <= d6), lambda: np.tile([0, 0, 1.0], (len(p), 1))),
    ]
    for mask, value in regions:  # later (vertex) regions take precedence, as in the sequential test
        out = np.where(mask[:, None], value(), out)
    return out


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
    bary = closest_on_triangles(np.repeat(points, C, 0), tri)
    pos = np.einsum("nk,nkd->nd", bary, tri)
    dist = np.linalg.norm(pos - np.repeat(points, C, 0), axis=1).reshape(N, C)
    best = dist.argmin(1)
    pick = np.arange(N) * C + best
    return pos[pick], cand[np.arange(N), best], bary[pick]


def interpolate(values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex values [V, ...] at (face [N], bary [N, 3])."""
    corner = values[faces[face]]  # [N, 3, ...]
    return np.einsum("nk,nk...->n...", bary, corner)
