"""Meshing a signed-distance field: marching cubes, cleanup, decimation, relaxation.

Marching cubes runs on the warped grid (grid.py); the largest component is
kept; edge-collapse decimation (decimate.py) thins the mesh towards a
target edge length field; a tangential relaxation evens out the triangles and
puts every vertex back on the exact zero level set.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from skimage.measure import marching_cubes

from .decimate import decimate
from .grid import Fisheye, grid_axes, sample_narrow_band
from .sdf import norm, value_and_gradient


def largest_component(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the connected component with the most faces; reindex vertices."""
    n = len(verts)
    i = faces[:, [0, 1, 2]].ravel()
    j = faces[:, [1, 2, 0]].ravel()
    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    face_label = labels[faces[:, 0]]
    keep_label = np.bincount(face_label).argmax()
    faces = faces[face_label == keep_label]
    used = np.unique(faces)
    remap = np.full(n, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces]


def signed_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed mesh; positive when faces wind counter-clockwise seen from outside."""
    a, b, c = (verts[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def project_to_surface(sdf, verts: np.ndarray, steps: int = 2) -> np.ndarray:
    """Newton steps along the gradient onto the zero level set of sdf: [N, 3] -> [N]."""
    x = verts.copy()
    for _ in range(steps):
        f, g = value_and_gradient(sdf, x)
        x -= (f / np.maximum((g * g).sum(-1), 1e-12))[:, None] * g
    return x


def vertex_adjacency(n: int, faces: np.ndarray):
    """Row-normalised vertex adjacency [n, n] (sparse): A @ x averages each vertex's neighbours."""
    i = faces[:, [0, 1, 2, 1, 2, 0]].ravel()
    j = faces[:, [1, 2, 0, 0, 1, 2]].ravel()
    A = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    A.data[:] = 1.0  # duplicate edges counted once
    deg = np.asarray(A.sum(1)).ravel()
    return (A.multiply(1.0 / np.maximum(deg, 1)[:, None])).tocsr()


def relax(sdf, verts: np.ndarray, faces: np.ndarray, iterations: int = 3, step: float = 0.5,
          offsets: np.ndarray | None = None) -> np.ndarray:
    """Even out triangles: project onto the level set, then move each vertex towards the mean
    of its neighbours within the tangent plane; repeat, and end on the surface.

    offsets [V, 3]: where each vertex should sit relative to its neighbours' mean (mean - vertex);
    None: at the mean. Registration keeps the reference mesh's own triangle layout this way.
    """
    A = vertex_adjacency(len(verts), faces)
    x = verts.copy()
    for _ in range(iterations):
        f, g = value_and_gradient(sdf, x)
        x -= (f / np.maximum((g * g).sum(-1), 1e-12))[:, None] * g
        n = g / np.maximum(norm(g), 1e-12)[:, None]
        move = A @ x - x
        if offsets is not None:
            move -= offsets
        move -= (move * n).sum(-1, keepdims=True) * n  # stay on the tangent plane
        x += step * move
    return project_to_surface(sdf, x)


def mesh_sdf(sdf, lo, hi, warp: Fisheye, target=None) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface of the zero level set of sdf inside the box [lo, hi] (metres).

    Marching cubes on the warped grid and the largest component; then, if a target
    edge-length field [N, 3] -> [N] is given, decimation towards it; finally tangential
    relaxation, which ends with every vertex on the level set. Returns vertices [V, 3]
    and outward-wound faces [F, 3].
    """
    axes = grid_axes(warp, lo, hi)
    values = sample_narrow_band(sdf, warp, axes)
    idx_verts, faces, _, _ = marching_cubes(values, level=0.0)
    q = idx_verts + np.array([a[0] for a in axes])
    verts, faces = largest_component(warp(q), faces.astype(np.int64))
    if target is not None:
        verts, faces = decimate(verts, faces, target)
    verts = relax(sdf, verts, faces)
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces
