"""Geometry metrics: Chamfer distance, normal consistency, keypoint error.

Meshes are compared through random surface samples (trimesh, area-weighted) and
nearest neighbours (scipy cKDTree). Distances are in scene units (the scaled FLAME
units of docs/conventions.md); a fixed seed makes every number reproducible and
a mesh compared with itself gives exactly 0 / 1.
"""
from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from ..errors import ImavatarError
from ..mesh_utils import closest_on_triangles, vertex_normals
from . import _inputs

DEFAULT_SAMPLES = 100_000


def _mesh(verts, faces, name: str, context: str | None) -> trimesh.Trimesh:
    v = _inputs.points(verts, f"{name} vertices", 3, context)
    f = _inputs.to_numpy(faces, f"{name} faces", context)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0 or f.dtype.kind not in "iu":
        raise ImavatarError(f"{_inputs.where(context)}{name} faces: expected integer indices of shape [F, 3] "
                            f"with F > 0, got shape {list(f.shape)} dtype {f.dtype}")
    if f.min() < 0 or f.max() >= len(v):
        raise ImavatarError(f"{_inputs.where(context)}{name} faces: indices must lie in [0, {len(v) - 1}], "
                            f"got [{f.min()}, {f.max()}]")
    mesh = trimesh.Trimesh(v, f.astype(np.int64), process=False)
    if not mesh.area > 0:
        raise ImavatarError(f"{_inputs.where(context)}{name}: the mesh has zero surface area")
    return mesh


def surface_samples(mesh: trimesh.Trimesh, n_samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform surface points [n, 3] and their face normals [n, 3]."""
    pts, face_idx = trimesh.sample.sample_surface(mesh, int(n_samples), seed=seed)
    return np.asarray(pts), np.asarray(mesh.face_normals)[face_idx]


def _nearest(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance [N] and index [N] of the nearest dst point for every src point."""
    dist, idx = cKDTree(dst).query(src, k=1, workers=-1)
    return dist, idx


def compare_meshes(verts_a, faces_a, verts_b, faces_b, n_samples: int = DEFAULT_SAMPLES, seed: int = 0,
                   *, context: str | None = None) -> dict[str, float]:
    """Chamfer distance (both directions and their mean) and normal consistency from one sampling.

    verts_*: [V, 3], faces_*: [F, 3]. Keys: chamfer, chamfer_a_to_b, chamfer_b_to_a,
    normal_consistency.
    """
    if int(n_samples) < 1:
        raise ImavatarError(f"{_inputs.where(context)}n_samples: expected a positive count, got {n_samples}")
    mesh_a, mesh_b = _mesh(verts_a, faces_a, "mesh a", context), _mesh(verts_b, faces_b, "mesh b", context)
    pa, na = surface_samples(mesh_a, n_samples, seed)
    pb, nb = surface_samples(mesh_b, n_samples, seed)
    d_ab, i_ab = _nearest(pa, pb)
    d_ba, i_ba = _nearest(pb, pa)
    # |cos| of nearest-neighbour normals: meshes from different tools disagree on orientation
    nc_ab = np.abs((na * nb[i_ab]).sum(-1)).mean()
    nc_ba = np.abs((nb * na[i_ba]).sum(-1)).mean()
    return {
        "chamfer": float(0.5 * (d_ab.mean() + d_ba.mean())),
        "chamfer_a_to_b": float(d_ab.mean()),
        "chamfer_b_to_a": float(d_ba.mean()),
        "normal_consistency": float(0.5 * (nc_ab + nc_ba)),
    }


def chamfer_distance(verts_a, faces_a, verts_b, faces_b, n_samples: int = DEFAULT_SAMPLES, seed: int = 0,
                     *, context: str | None = None) -> float:
    """Symmetric Chamfer distance: mean over both directions of the mean nearest-sample distance.

    Not squared, in scene units. Sampling adds a small positive bias of the order of
    the sample spacing (about sqrt(area / n_samples)).
    """
    return compare_meshes(verts_a, faces_a, verts_b, faces_b, n_samples, seed, context=context)["chamfer"]


def normal_consistency(verts_a, faces_a, verts_b, faces_b, n_samples: int = DEFAULT_SAMPLES, seed: int = 0,
                       *, context: str | None = None) -> float:
    """Mean |n_a . n_b| of nearest surface samples, averaged over both directions (1 = perfect)."""
    return compare_meshes(verts_a, faces_a, verts_b, faces_b, n_samples, seed,
                          context=context)["normal_consistency"]


def keypoint_error_px(pred, gt, *, context: str | None = None) -> float:
    """Mean Euclidean distance in pixels between corresponding keypoints pred, gt: [K, 2]."""
    p = _inputs.points(pred, "pred keypoints", 2, context)
    g = _inputs.points(gt, "gt keypoints", 2, context)
    _inputs.same_shape(p, g, ("pred keypoints", "gt keypoints"), context)
    if len(p) == 0:
        raise ImavatarError(f"{_inputs.where(context)}keypoints: no keypoints given")
    return float(np.linalg.norm(p - g, axis=-1).mean())


def smooth_normals_at(verts: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The mesh's interpolated vertex normals at its closest points to `points` [N, 3] (searched over the
    triangles around each point's nearest vertex, exact on a mesh finer than the points' distance to it):
    verts [V, 3], faces [F, 3] -> unit normals [N, 3]."""
    _, nearest = cKDTree(verts).query(points, workers=-1)
    ring = trimesh.Trimesh(verts, faces, process=False).vertex_faces[nearest]  # [N, K] padded with -1
    candidates = faces[np.maximum(ring, 0)]  # [N, K, 3]
    dist2, bary = closest_on_triangles(points, verts[candidates])  # [N, K], [N, K, 3]
    best = np.where(ring >= 0, dist2, np.inf).argmin(1)
    rows = np.arange(len(points))
    normals = np.einsum("nk,nkd->nd", bary[rows, best], vertex_normals(verts, faces)[candidates[rows, best]])
    return normals / np.linalg.norm(normals, axis=1, keepdims=True).clip(min=1e-12)


def shading_normal_gap(verts: np.ndarray, faces: np.ndarray, region: np.ndarray | None = None, levels: int = 2,
                       n_samples: int = DEFAULT_SAMPLES, seed: int = 0) -> dict:
    """How far a mesh's shading normals (its vertex normals interpolated over each triangle, what a
    rasteriser shades and writes into a normal map) are from the normals of a smooth surface through
    it, the mesh Loop-smoothed `levels` times: verts [V, 3], faces [F, 3], region [F] bool (triangles
    sampled; default all) -> {'mean_deg', 'median_deg', 'triangles'} at n_samples area-uniform points
    (each compared with the smoothed mesh's normal at its closest point). A smooth surface, an sdf's
    level set among them, is scored against such normal maps with about this error built in."""
    import torch

    from ..fields.template_sdf import loop_smoothed

    v, f = np.asarray(verts, np.float64), np.asarray(faces, np.int64)
    region = np.ones(len(f), bool) if region is None else np.asarray(region, bool)
    tri, vn = v[f[region]], vertex_normals(v, f)[f[region]]  # [T, 3, 3] each
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not region.any() or area.sum() <= 0:
        raise ImavatarError("shading_normal_gap: the region has no triangle with an area")
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(tri), n_samples, p=area / area.sum())
    bary = rng.dirichlet([1.0, 1.0, 1.0], n_samples)  # [N, 3]
    points = np.einsum("nk,nkd->nd", bary, tri[pick])
    shading = np.einsum("nk,nkd->nd", bary, vn[pick])
    shading /= np.linalg.norm(shading, axis=1, keepdims=True).clip(min=1e-12)
    sv, sf = loop_smoothed(torch.from_numpy(v), torch.from_numpy(f), levels)
    smooth = smooth_normals_at(sv.double().numpy(), sf.numpy(), points)
    angle = np.degrees(np.arccos(np.clip((shading * smooth).sum(1), -1.0, 1.0)))
    return {"mean_deg": float(angle.mean()), "median_deg": float(np.median(angle)), "triangles": int(region.sum())}
