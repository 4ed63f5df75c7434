"""A tiny FLAME-structured head (an ellipsoid of ~160 vertices) for tests and benchmarks.

It has the real structure (5 joints, 50 expression and 36 pose-corrective bases,
smooth skinning weights, 68 landmarks) at a fraction of the built-in head's cost.
Units are FLAME's (metres); MorphableHead scales them.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from ..morphable.spec import N_EXPR, N_JOINTS, N_LANDMARKS, N_POSE_FEATURES, HeadSpec

# global, neck, jaw, eye_l, eye_r (metres, FLAME rest pose: face looks down +z)
TOY_JOINTS = np.array([[0.0, -0.02, 0.0], [0.0, -0.06, -0.01], [0.0, -0.03, 0.02],
                       [0.03, 0.02, 0.05], [-0.03, 0.02, 0.05]])
TOY_RADII = np.array([0.075, 0.095, 0.085])


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.cos(phi), np.sin(theta) * np.sin(phi)], -1)


def toy_head_spec(seed: int = 0, n_vertices: int = 162) -> HeadSpec:
    rng = np.random.RandomState(seed)
    v = _fibonacci_sphere(n_vertices) * TOY_RADII
    faces = ConvexHull(v).simplices.astype(np.int64)
    # joints: Gaussian-weighted vertex averages around the target locations
    d2 = ((v[None] - TOY_JOINTS[:, None]) ** 2).sum(-1)  # [5, V]
    j_reg = np.exp(-d2 / (2 * 0.04 ** 2))
    j_reg /= j_reg.sum(1, keepdims=True)
    # skinning: global everywhere, neck below, jaw at the lower front, eyes near the eyes
    sig = lambda a: 1 / (1 + np.exp(-a))  # noqa: E731
    w = np.stack([
        np.full(len(v), 0.3),
        sig(-(v[:, 1] + 0.03) / 0.01),
        sig(-(v[:, 1] + 0.01) / 0.01) * sig((v[:, 2] - 0.02) / 0.01),
        np.exp(-((v - TOY_JOINTS[3]) ** 2).sum(-1) / 0.02 ** 2),
        np.exp(-((v - TOY_JOINTS[4]) ** 2).sum(-1) / 0.02 ** 2),
    ], -1)
    w /= w.sum(1, keepdims=True)
    # expression bases: smooth bumps of decreasing strength
    centers = v[rng.choice(len(v), N_EXPR)]
    dirs = rng.randn(N_EXPR, 3)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    bump = np.exp(-((v[:, None] - centers[None]) ** 2).sum(-1) / 0.03 ** 2)  # [V, 50]
    strength = 0.004 / (1 + np.arange(N_EXPR) / 5)
    expr_dirs = bump[..., None] * (strength[:, None] * dirs)[None]
    pose_dirs = 1e-4 * rng.randn(len(v), N_POSE_FEATURES, 3) * bump[:, :1, None]
    lmk_faces = rng.choice(len(faces), N_LANDMARKS)
    colors = 0.5 + 0.4 * v / TOY_RADII
    return HeadSpec(
        v_template=v.astype(np.float32), faces=faces, expr_dirs=expr_dirs.astype(np.float32),
        pose_dirs=pose_dirs.astype(np.float32), weights=w.astype(np.float32),
        j_regressor=j_reg.astype(np.float32), lmk_faces=lmk_faces.astype(np.int64),
        lmk_bary=np.full((N_LANDMARKS, 3), 1 / 3, dtype=np.float32), colors=np.clip(colors, 0, 1).astype(np.float32),
        name="toy",
    )


assert TOY_JOINTS.shape == (N_JOINTS, 3)
