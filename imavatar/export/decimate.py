"""Decimation of the export mesh to about a target face count, and moving per-vertex
attributes onto the new vertices."""
from __future__ import annotations

import numpy as np

from ..errors import ImavatarError
from ..mesh_utils import closest_on_triangles, vertex_normals
from ..morphable.builtin.decimate import decimate


def decimate_to(vertices: np.ndarray, faces: np.ndarray, target_faces: int, rounds: int = 3,
                adaptive: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Edge-collapse decimation to about `target_faces`, with target edge lengths tuned (F ~ 1 / length^2)
    until the face count is near it. adaptive: lengths follow the surface's curvature (curvature_scale),
    so lips, eyelids, nostrils and ears keep more triangles than the scalp for the same count.
    -> vertices [V', 3], faces [F', 3]"""
    from scipy.spatial import cKDTree

    if target_faces < 4:
        raise ImavatarError(f"--faces {target_faces}: expected a face count of at least 4")
    if target_faces >= len(faces):
        return vertices, faces
    scale = curvature_scale(vertices, faces) if adaptive else np.ones(len(vertices))
    tree = cKDTree(vertices)
    e = vertices[faces[:, [1, 2, 0]]] - vertices[faces]
    # the mean length that target_faces uniform triangles would have, in units of the scale
    length = float(np.linalg.norm(e, axis=-1).mean()) * np.sqrt(len(faces) / target_faces) / float(np.mean(scale))
    best = (vertices, faces)
    for _ in range(rounds):
        v, f = decimate(vertices, faces, lambda p, s=length: s * scale[tree.query(p)[1]])
        if abs(len(f) - target_faces) < abs(len(best[1]) - target_faces):
            best = (v, f)
        if abs(len(f) - target_faces) <= 0.1 * target_faces:
            break
        length *= np.sqrt(len(f) / target_faces)
    return best


def curvature_scale(vertices: np.ndarray, faces: np.ndarray, lo: float = 0.4, hi: float = 2.0,
                    smooth: int = 4) -> np.ndarray:
    """Relative target edge length per vertex [V]: (median curvature / curvature)^(1/2), clipped to
    [lo, hi]. A linear triangle of side L on a surface of curvature k deviates by ~k L^2, so these
    lengths spread the deviation evenly. Curvature: the angle between vertex normals across each
    edge over its length, averaged around each vertex and `smooth` times over its neighbours."""
    from ..morphable.builtin.decimate import unique_edges

    n = vertex_normals(vertices, faces)
    edges = unique_edges(faces)
    a, b = edges[:, 0], edges[:, 1]
    length = np.maximum(np.linalg.norm(vertices[a] - vertices[b], axis=1), 1e-12)
    bend = np.arccos(np.clip((n[a] * n[b]).sum(1), -1.0, 1.0)) / length
    count = np.bincount(a, minlength=len(vertices)) + np.bincount(b, minlength=len(vertices))
    total = lambda x: np.bincount(a, x[b], len(vertices)) + np.bincount(b, x[a], len(vertices))  # noqa: E731
    k = (np.bincount(a, bend, len(vertices)) + np.bincount(b, bend, len(vertices))) / np.maximum(count, 1)
    for _ in range(smooth):
        k = (k + total(k)) / (1 + count)
    return np.clip(np.sqrt(np.median(k) / np.maximum(k, 1e-12)), lo, hi)


def closest_surface_points(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, k: int = 8,
                           chunk: int = 16384) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project points [N, 3] lying near the mesh onto it -> positions [N, 3], face [N], bary [N, 3].

    Candidates are the k faces with the nearest centroids, which holds the true closest face
    for points within about an edge length of the surface (decimated vertices, texels of a
    decimated mesh). Chunks of `chunk` points bound the memory.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(vertices[faces].mean(1))
    k = min(k, len(faces))
    pos, face, bary = np.empty((len(points), 3)), np.empty(len(points), np.int64), np.empty((len(points), 3))
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk]
        _, cand = tree.query(p, k=k)
        cand = cand.reshape(len(p), k)
        d2, b = _closest_among(p, vertices[faces[cand]])  # [n, k], [n, k, 3]
        best = d2.argmin(1)
        rows = np.arange(len(p))
        face[s:s + chunk], bary[s:s + chunk] = cand[rows, best], b[rows, best]
        pos[s:s + chunk] = np.einsum("nk,nkd->nd", bary[s:s + chunk], vertices[faces[face[s:s + chunk]]])
    return pos, face, bary


def _plane_projection(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthogonal projection of points p [n, 3] onto the planes of triangles tri [n, k, 3, 3]
    -> squared distances [n, k], barycentrics [n, k, 3], whether the foot lies inside [n, k]."""
    a = tri[:, :, 0]
    e0, e1, w = tri[:, :, 1] - a, tri[:, :, 2] - a, p[:, None] - a
    d00, d01, d11 = (e0 * e0).sum(-1), (e0 * e1).sum(-1), (e1 * e1).sum(-1)
    d20, d21 = (w * e0).sum(-1), (w * e1).sum(-1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 1e-30, den, 1e-30)
    v, u = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
    bary = np.stack([1 - v - u, v, u], -1)
    off = w - v[..., None] * e0 - u[..., None] * e1
    return (off * off).sum(-1), bary, (bary >= 0).all(-1)


def _closest_among(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """closest_on_triangles(p [n, 3], tri [n, k, 3, 3]) for the candidates that can be the nearest:
    a foot inside its triangle gives the exact distance, and the plane distance bounds every other
    triangle's from below, so only those below the best inside foot need the full test; the others
    get an infinite distance. -> squared distances [n, k], barycentrics [n, k, 3]"""
    d2, bary, inside = _plane_projection(p, tri)
    best_inside = np.where(inside, d2, np.inf).min(1)
    need = ~inside & (d2 < best_inside[:, None])
    rows, cols = np.nonzero(need)
    if len(rows):
        d2[rows, cols], bary[rows, cols] = closest_on_triangles(p[rows], tri[rows, cols])
    return np.where(inside | need, d2, np.inf), bary


def interpolate(values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex values [V, ...] at (face [N], bary [N, 3])."""
    corner = values[faces[face]]  # [N, 3, ...]
    return np.einsum("nk,nk...->n...", bary, corner)
