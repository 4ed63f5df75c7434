"""Builders shared by the data tests: a closed test head and small sequences on disk."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from imavatar.data.format import Frame, Sequence, bbox_from_keypoints, write_sequence
from imavatar.morphable import HeadSpec


def _bumps(v: np.ndarray, centres: np.ndarray, width: float) -> np.ndarray:
    """[V, K] smooth Gaussian bumps of the vertices around K centres."""
    d2 = ((v[:, None, :] - centres[None]) ** 2).sum(-1)
    return np.exp(-d2 / (2 * width ** 2))


def make_ellipsoid_head(subdivisions: int = 3, seed: int = 0) -> HeadSpec:
    """A closed, outward-oriented ellipsoid 'head' with smooth fields and FLAME's structure (metres)."""
    rng = np.random.default_rng(seed)
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    unit = np.asarray(ico.vertices)
    v = unit * np.array([0.08, 0.1, 0.085])
    V = len(v)
    normals = unit / np.linalg.norm(unit, axis=1, keepdims=True)

    # expression components: radial bumps of decreasing strength
    centres = normals[rng.choice(V, 50, replace=False)] * np.array([0.08, 0.1, 0.085])
    bumps = _bumps(v, centres, 0.03)  # [V, 50]
    strength = 4e-3 / (1 + np.arange(50) / 5)
    expr_dirs = bumps[:, :, None] * normals[:, None, :] * strength[None, :, None]
    pose_dirs = _bumps(v, centres[:36], 0.04)[:, :, None] * normals[:, None, :] * 1e-3

    # joints: global and neck near the centre, jaw low in front, eyes high in front
    targets = np.array([[0, 0, 0], [0, -0.06, 0], [0, -0.05, 0.06], [-0.03, 0.03, 0.07], [0.03, 0.03, 0.07]])
    jr = np.ones((5, V))
    jr[2:] = _bumps(v, targets[2:], 0.015).T + 1e-9
    jr /= jr.sum(1, keepdims=True)
    y, z = v[:, 1], v[:, 2]
    logits = np.stack([
        np.zeros(V),
        4 * (-y / 0.1),  # the neck moves the lower half
        6 * (-y / 0.1) + 6 * (z / 0.085) - 5,  # the jaw: low front
        -((v - targets[3]) ** 2).sum(1) / 2e-4,
        -((v - targets[4]) ** 2).sum(1) / 2e-4,
    ], 1)
    w = np.exp(logits - logits.max(1, keepdims=True))
    w /= w.sum(1, keepdims=True)

    # 68 landmarks on faces of the front
    face_centres = v[ico.faces].mean(1)
    front = np.where(face_centres[:, 2] > 0.05)[0]
    lmk_faces = rng.choice(front, 68, replace=False)
    bary = rng.random((68, 3)) + 0.2
    bary /= bary.sum(1, keepdims=True)

    colors = 0.55 + 0.3 * np.sin(v @ rng.normal(size=(3, 3)) * 40)
    return HeadSpec(
        v_template=v.astype(np.float32), faces=np.asarray(ico.faces, dtype=np.int64),
        expr_dirs=expr_dirs.astype(np.float32), pose_dirs=pose_dirs.astype(np.float32),
        weights=w.astype(np.float32), j_regressor=jr.astype(np.float32),
        lmk_faces=lmk_faces.astype(np.int64), lmk_bary=bary.astype(np.float32),
        colors=np.clip(colors, 0, 1).astype(np.float32), name="ellipsoid")


S = 16


def frame_entry(rng, k: int, extra=None) -> Frame:
    kp = rng.uniform(-0.6, 0.6, (68, 2)).astype(np.float32)
    wm = np.concatenate([np.eye(3), [[0.0], [0.0], [-4.0]]], 1).astype(np.float32)
    return Frame(file_path=f"./image/{k}", world_mat=wm, expression=rng.normal(size=50).astype(np.float32),
                 pose=rng.normal(size=15).astype(np.float32) * 0.1, bbox=bbox_from_keypoints(kp),
                 flame_keypoints=kp, extra=extra or {})


def write_images(root: Path, n: int, size=(S, S), seed: int = 0) -> None:
    """image/<k>.png and mask/<k>.png, k = 1..n (1-indexed like the authors)."""
    rng = np.random.default_rng(seed)
    (root / "image").mkdir(parents=True, exist_ok=True)
    (root / "mask").mkdir(parents=True, exist_ok=True)
    for k in range(1, n + 1):
        Image.fromarray(rng.integers(0, 256, (*size, 3), dtype=np.uint8)).save(root / "image" / f"{k}.png")
        m = np.zeros(size, np.uint8)
        m[size[0] // 4:3 * size[0] // 4, size[1] // 4:3 * size[1] // 4] = 255
        Image.fromarray(m).save(root / "mask" / f"{k}.png")


def make_sequence(root: Path, n: int = 4, seed: int = 0) -> Sequence:
    rng = np.random.default_rng(seed)
    frames = [frame_entry(rng, k + 1, extra={"note": f"frame{k}", "expression_norm": float(k)}) for k in range(n)]
    seq = Sequence(root=root, frames=frames, intrinsics=np.array([-2.5, 2.5, 0.5, 0.5], np.float32),
                   shape_params=rng.normal(size=100).astype(np.float32), extra={"source": {"made": "by a test"}})
    write_images(root, n, seed=seed)
    write_sequence(seq)
    return seq




def raycast(vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray, dirs: np.ndarray, chunk: int = 256):
    """Slow reference ray caster (Moller-Trumbore over every ray x triangle pair).

    vertices [V, 3], faces [F, 3], origins/dirs [N, 3] -> hit [N] bool, t [N], face [N], bary [N, 3]
    (the nearest hit; barycentric weights of the face's three vertices).
    """
    tri = vertices[faces].astype(np.float64)  # [F, 3, 3]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    N = len(origins)
    best_t = np.full(N, np.inf)
    best_f = np.full(N, -1)
    best_uv = np.zeros((N, 2))
    for s in range(0, N, chunk):
        o, d = origins[s:s + chunk, None].astype(np.float64), dirs[s:s + chunk, None].astype(np.float64)
        p = np.cross(d, e2[None])
        det = (e1[None] * p).sum(-1)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = o - tri[None, :, 0]
        u = (tv * p).sum(-1) * inv
        q = np.cross(tv, e1[None])
        v = (d * q).sum(-1) * inv
        t = (e2[None] * q).sum(-1) * inv
        valid = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        t = np.where(valid, t, np.inf)
        f = t.argmin(1)
        rows = np.arange(len(f))
        best_t[s:s + chunk] = t[rows, f]
        best_f[s:s + chunk] = f
        best_uv[s:s + chunk] = np.stack([u[rows, f], v[rows, f]], -1)
    hit = np.isfinite(best_t)
    bary = np.stack([1 - best_uv[:, 0] - best_uv[:, 1], best_uv[:, 0], best_uv[:, 1]], -1)
    return hit, best_t, best_f, bary
