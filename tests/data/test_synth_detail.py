"""Synthetic subjects with detail the head lacks: posing by the rig, magnitudes, `--detail none` unchanged."""
from __future__ import annotations

import filecmp
import json

import numpy as np
import pytest
import torch
import trimesh

from imavatar.data.gt_render import MeshRasterizer
from imavatar.data.synth import SynthConfig, generate, render_sequence, synthetic_intrinsics
from imavatar.data.trajectory import extrapolation_trajectory, train_trajectory
from imavatar.errors import ImavatarError
from imavatar.morphable import FLAME_SCALE, MorphableHead, build_builtin_head
from imavatar.morphable import lbs as L
from imavatar.morphable.detail import DetailedHead, detail_layers
from imavatar.morphable.subdivide import subdivide


@pytest.fixture(scope="module")
def subject() -> DetailedHead:
    return DetailedHead(build_builtin_head(0))


def _files(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


@pytest.mark.gl
def test_detail_none_renders_the_head_as_the_plain_generator_does(tmp_path, ellipsoid_head):
    """generate(detail="none") = render_sequence of the plain MorphableHead, byte for byte, no extra keys."""
    cfg = SynthConfig(resolution=24, train_frames=3, test_frames=2, seed=4, detail="none")
    generate(tmp_path / "new", ellipsoid_head, cfg, progress=False)
    head = MorphableHead(ellipsoid_head).float()
    with torch.no_grad():
        intr = synthetic_intrinsics(head(*head.zeros(1)).vertices[0].numpy(), cfg.fill)
    motions = {"train": train_trajectory(3, np.random.default_rng([4, 0]), cfg.motion),
               "test": extrapolation_trajectory(2, np.random.default_rng([4, 1]), cfg.motion)}
    with MeshRasterizer(24, supersample=cfg.supersample) as r:
        for name, (expr, pose) in motions.items():
            meta = {"split": name, "subject": ellipsoid_head.name, "seed": 4, "resolution": 24,
                    "supersample": cfg.supersample, "motion": cfg.motion.to_json()}
            render_sequence(tmp_path / "old" / name, head, expr, pose, intr, r, cfg, meta, name == "test",
                            progress=False)
    files = _files(tmp_path / "new")
    assert files == _files(tmp_path / "old") and len(files) == 2 + 5 * 3 + 6 * 2
    _, mismatch, errors = filecmp.cmpfiles(tmp_path / "new", tmp_path / "old", files, shallow=False)
    assert not mismatch and not errors
    assert SynthConfig().detail == "none"  # library callers keep today's data unless they ask


def test_subdivision_keeps_the_heads_posing():
    spec = build_builtin_head(0)
    head, dense = MorphableHead(spec), MorphableHead(subdivide(spec))
    e, p = head.zeros(2)
    e[1, :4] = torch.tensor([2.0, -1.5, 1.0, 0.5])
    p[1, 3:9] = torch.tensor([0.2, 0.3, -0.1, 0.3, 0.0, 0.05])
    with torch.no_grad():
        a, b = head(e, p), dense(e, p)
    V = spec.num_vertices
    torch.testing.assert_close(b.vertices[:, :V], a.vertices, atol=1e-6, rtol=0)
    torch.testing.assert_close(b.joints, a.joints, atol=1e-6, rtol=0)
    # landmarks sit on the same surface point (interpolated skinning moves it by micrometres)
    assert (b.landmarks - a.landmarks).norm(dim=-1).max() < 2e-4 * FLAME_SCALE


def test_detail_moves_with_the_skin(subject):
    """posed detailed vertex = base posing + offset carried by that vertex's skinning transform."""
    base = subject.base
    g = torch.Generator().manual_seed(0)
    e = torch.randn(3, 50, generator=g) * 1.5
    p = torch.randn(3, 15, generator=g) * 0.2
    p[:, 6] = p[:, 6].abs() + 0.2  # the jaw opens
    with torch.no_grad():
        got = subject(e, p).vertices
        # independently: LBS applied to (expressed, corrected template + offset) with the base head's joints
        v_shaped = base.v_template + L.blend_shapes(e, base.expr_dirs)
        joints = L.vertices2joints(base.j_regressor, v_shaped)
        rot = L.batch_rodrigues(p.reshape(3, -1, 3))
        v_posed = v_shaped + L.blend_shapes(L.pose_features(rot), base.pose_dirs)
        _, A = L.batch_rigid_transform(rot, joints, base.parents)
        want = L.skin_points(v_posed + subject.offsets, base.weights, A)
    assert (got - want).norm(dim=-1).max() < 1e-5
    # a pure head rotation turns the detail rigidly with the head
    with torch.no_grad():
        rest = subject(*base.zeros(1))
        q = torch.zeros(1, 15)
        q[0, :3] = torch.tensor([0.0, 0.9, 0.0])
        turned = subject(base.zeros(1)[0], q).vertices[0]
    R, j0 = L.batch_rodrigues(q[:, :3])[0], rest.joints[0, 0]  # about the global joint
    torch.testing.assert_close(turned, (rest.vertices[0] - j0) @ R.T + j0, atol=1e-5, rtol=0)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_detail_magnitudes_in_millimetres(k):
    spec = build_builtin_head(k)
    layers = detail_layers(subdivide(spec), seed=k)
    mm = lambda a: 1000 * a  # noqa: E731  (fields are metres, FLAME units)
    assert 1.5 <= mm(np.abs(layers.identity).max()) <= 5.0  # a few millimetres
    assert layers.relief.max() <= 0 and 0.4 <= mm(-layers.relief.min()) <= 1.5  # folds of about 1 mm
    assert layers.hair.min() >= 0 and 8.0 - 0.5 <= mm(layers.hair.max()) <= 14.0  # a hair cap
    lmk = np.einsum("lkd,lk->ld", spec.v_template[spec.faces[spec.lmk_faces]], spec.lmk_bary)
    dense = subdivide(spec).v_template
    face = np.argmin(np.linalg.norm(dense[:, None] - lmk[None, 27:36], axis=-1), axis=0)  # along the nose
    assert (layers.hair[face] == 0).all() and (np.abs(layers.identity[face]) > 0).any()
    eyes = spec.weights[:, 3:5].sum(1) > 0.5
    assert np.abs(layers.offsets[:spec.num_vertices][eyes]).max() == 0  # eyeballs are the head's own
    det = DetailedHead(spec, seed=k)
    # scene units: 1 mm of the subject = 0.004 (FLAME x 4)
    np.testing.assert_allclose(det.offsets.numpy(), layers.offsets * FLAME_SCALE, rtol=1e-6, atol=1e-9)
    # the hair cap is coloured; the face keeps the head's albedo
    assert np.allclose(layers.colors[face], det.base.colors[face].numpy(), atol=1e-6)


def test_detail_is_deterministic_per_subject():
    a = DetailedHead(build_builtin_head(0)).offsets
    b = DetailedHead(build_builtin_head(0)).offsets
    c = DetailedHead(build_builtin_head(1)).offsets
    assert torch.equal(a, b)
    assert a.shape != c.shape or not torch.equal(a, c)


@pytest.mark.gl
def test_synth_full_records_the_base_head_and_renders_the_subject(tmp_path, subject):
    cfg = SynthConfig(resolution=24, train_frames=1, test_frames=1, detail="full")
    generate(tmp_path / "d", build_builtin_head(0), cfg, progress=False)
    meta = json.loads((tmp_path / "d" / "test" / "flame_params.json").read_text())
    assert meta["synthetic"]["subject"] == "builtin:0" and meta["synthetic"]["detail"]["level"] == "full"
    frame = meta["frames"][0]
    with torch.no_grad():
        want = subject(torch.tensor([frame["expression"]]), torch.tensor([frame["pose"]])).vertices[0].numpy()
    ply = trimesh.load(tmp_path / "d" / "test" / "mesh" / "1.ply", process=False)
    np.testing.assert_allclose(np.asarray(ply.vertices), want, atol=1e-6)
    with pytest.raises(ImavatarError, match="--detail must be one of full, none"):
        generate(tmp_path / "e", build_builtin_head(0), SynthConfig(resolution=16, detail="some"), progress=False)
