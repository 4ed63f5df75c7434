"""Fixtures of the viewer tests: a small head spec (icosphere with a jaw), an EGL context, and a
sphere avatar (analytic sdf, a real texture field) with the textured source baked from it."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from imavatar.morphable import N_EXPR, N_POSE_FEATURES, HeadSpec

RADIUS = 0.08  # metres, like a head (0.32 units after the x4 scale)
SPHERE_RADIUS = 0.5  # of the sphere avatar (scaled units)


def _smooth(d2: np.ndarray, width: float) -> np.ndarray:
    return np.exp(-d2 / (2 * width ** 2))


def make_test_spec(subdivisions: int = 4, seed: int = 0) -> HeadSpec:
    """An icosphere head: expr0 opens a 'smile' around the mouth (front, lower third), other
    expressions are local bumps, the lower front third is skinned to the jaw, the bottom
    to the neck, two front patches to the eyes."""
    rng = np.random.default_rng(seed)
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=RADIUS)
    v = np.asarray(ico.vertices, np.float64)
    f = np.asarray(ico.faces, np.int64)
    V = len(v)
    x, y, z = v.T / RADIUS
    mouth = np.array([0.0, -0.45, 0.89]) * RADIUS
    expr = np.zeros((V, N_EXPR, 3))
    w_mouth = _smooth(((v - mouth) ** 2).sum(1), 0.25 * RADIUS)
    w_mouth[w_mouth < 1e-3] = 0
    expr[:, 0, 0] = 0.01 * w_mouth * np.sign(x)  # corners pulled sideways
    expr[:, 0, 1] = 0.006 * w_mouth  # and up
    for k in range(1, N_EXPR):
        centre = rng.normal(size=3)
        centre = centre / np.linalg.norm(centre) * RADIUS
        w = _smooth(((v - centre) ** 2).sum(1), 0.2 * RADIUS)
        w[w < 1e-3] = 0
        expr[:, k] = 0.004 * w[:, None] * v / RADIUS
    pose_dirs = np.zeros((V, N_POSE_FEATURES, 3))
    jaw_feat = slice(9, 18)  # features of the jaw joint (neck 0:9, jaw 9:18, eyes 18:36)
    chin = _smooth(((v - np.array([0, -0.8, 0.6]) * RADIUS) ** 2).sum(1), 0.3 * RADIUS)
    chin[chin < 1e-3] = 0
    pose_dirs[:, jaw_feat, 2] = 0.002 * chin[:, None]
    # skinning: jaw below the mouth at the front, neck at the bottom, eyes in two patches
    jaw = np.clip((-0.3 - y) / 0.25, 0, 1) * np.clip((z + 0.1) / 0.3, 0, 1)
    neck = np.clip((-0.75 - y) / 0.2, 0, 1) * (1 - jaw)
    eyes = []
    for sx in (1.0, -1.0):  # eye_l at +x
        c = np.array([0.38 * sx, 0.3, 0.87]) * RADIUS
        e = np.clip(1 - np.sqrt(((v - c) ** 2).sum(1)) / (0.2 * RADIUS), 0, 1)
        eyes.append(e)
    rest = np.clip(1 - jaw - neck - eyes[0] - eyes[1], 0, 1)
    W = np.stack([rest, neck, jaw, eyes[0], eyes[1]], 1)
    W /= W.sum(1, keepdims=True)
    J = np.zeros((5, V))
    J[0] = 1.0 / V
    for j, sel in ((1, y < -0.9), (2, np.abs(y + 0.3) < 0.08), (3, eyes[0] > 0.5), (4, eyes[1] > 0.5)):
        J[j, sel] = 1.0 / sel.sum()
    colors = np.stack([0.8 + 0.1 * y, 0.6 + 0.1 * x, 0.5 + 0.1 * z], 1).clip(0, 1)
    return HeadSpec(v_template=v.astype(np.float32), faces=f, expr_dirs=expr.astype(np.float32),
                    pose_dirs=pose_dirs.astype(np.float32), weights=W.astype(np.float32),
                    j_regressor=J.astype(np.float32), lmk_faces=np.arange(68) * 7 % len(f),
                    lmk_bary=np.full((68, 3), 1 / 3, np.float32), colors=colors.astype(np.float32),
                    name="test-sphere")


@pytest.fixture(scope="session")
def test_spec() -> HeadSpec:
    return make_test_spec()


@pytest.fixture(scope="session")
def test_source(test_spec):
    from viewer.source import GroundTruthSource

    return GroundTruthSource(test_spec, name="test-sphere")


@pytest.fixture(scope="session")
def gl_ctx():
    from imavatar.gl import egl_context

    ctx = egl_context("tests")
    yield ctx
    ctx.release()


@pytest.fixture(scope="session")
def spec_file(tmp_path_factory, test_spec):
    path = tmp_path_factory.mktemp("head") / "test_head.npz"
    test_spec.save_npz(path)
    return path


def write_sequence_json(folder, expressions, poses):
    """A minimal valid flame_params.json (no images) with the given per-frame parameters."""
    frames = [{"file_path": f"./image/{i + 1}", "world_mat": np.c_[np.eye(3), [0, 0, -4]].tolist(),
               "expression": list(map(float, e)), "pose": list(map(float, p)), "bbox": [-0.5, -0.5, 0.5, 0.5],
               "flame_keypoints": np.zeros((68, 2)).tolist()} for i, (e, p) in enumerate(zip(expressions, poses))]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "flame_params.json"
    path.write_text(json.dumps({"frames": frames, "intrinsics": [-2.8, 2.8, 0.5, 0.5], "shape_params": [0.0] * 100}))
    return path


@pytest.fixture
def make_sequence():
    return write_sequence_json


@pytest.fixture(scope="session")
def sphere_avatar(test_spec):
    """An ImplicitAvatar whose sdf is a sphere of SPHERE_RADIUS at the origin, with the cpu preset's
    (SH-shaded) texture field, its weights doubled: more colour detail than a fresh field has."""
    import torch

    from imavatar.fields.analytic import SphereSDF
    from imavatar.fields.presets import preset
    from imavatar.models.implicit import ImplicitAvatar
    from imavatar.morphable import MorphableHead

    torch.manual_seed(0)
    cfg = preset("cpu")
    avatar = ImplicitAvatar(MorphableHead(test_spec), cfg,
                            geometry=SphereSDF(SPHERE_RADIUS, feature_dim=cfg.geometry.feature_dim))
    with torch.no_grad():
        for p in avatar.texture.mlp.parameters():
            p.mul_(2.0)
    return avatar


SH_LIGHT = np.array([[3.2, 3.0, 2.8], [0.5, 0.3, 0.4], [0.6, 0.7, 0.2], [-0.4, -0.2, 0.3], [0.2, -0.1, 0.1],
                     [-0.3, 0.2, 0.1], [0.25, 0.3, 0.2], [0.15, -0.2, 0.1], [-0.2, 0.1, 0.3]])  # [9, 3], uneven


@pytest.fixture(scope="session")
def textured_sphere(sphere_avatar, test_spec):
    """A source: an icosphere on the sphere avatar's surface, skinned rigidly to the head's global
    joint (the test head's centre, the origin), textured by the bake and lit by SH_LIGHT."""
    from viewer.bake import bake_surface_texture
    from viewer.source import BakedMesh, HeadDrivenSource

    ico = trimesh.creation.icosphere(subdivisions=3, radius=SPHERE_RADIUS)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces)
    V = len(v)
    W = np.zeros((V, 5))
    W[:, 0] = 1.0
    texture = bake_surface_texture(sphere_avatar, v, f, 256, progress=False)
    mesh = BakedMesh(v, f, np.zeros((V, N_EXPR, 3)), np.zeros((V, N_POSE_FEATURES, 3)), W, np.full((V, 3), 0.7),
                     texture=texture)
    source = HeadDrivenSource("textured-sphere", mesh, test_spec)
    source.set_lighting("sh", SH_LIGHT)
    return source
