"""The synthetic benchmark: GT consistency against an independent ray caster, ranges, determinism, CLI."""
from __future__ import annotations

import filecmp
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from imavatar.cli import main
from imavatar.data.camera import keypoints_to_pixels, pixel_grid, pixel_rays
from imavatar.data.dataset import FrameDataset
from imavatar.data.format import read_sequence
from imavatar.mesh_utils import vertex_normals
from imavatar.data.synth import SynthConfig, generate, synthetic_intrinsics
from imavatar.data.trajectory import MotionConfig, extrapolation_trajectory, magnitudes, train_trajectory
from imavatar.errors import ImavatarError
from imavatar.morphable import MorphableHead

from data_helpers import raycast

RES = 40
CFG = SynthConfig(resolution=RES, train_frames=10, test_frames=4, seed=3)


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory, ellipsoid_head) -> Path:
    out = tmp_path_factory.mktemp("synth")
    summary = generate(out, ellipsoid_head, CFG, progress=False)
    assert set(summary["splits"]) == {"train", "test"}
    return out


def _walk(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


@pytest.mark.gl
def test_layout_and_format(synth_dir):
    train = read_sequence(synth_dir / "train", check_images="full")
    test = read_sequence(synth_dir / "test", check_images="full")
    assert len(train) == 10 and len(test) == 4 and train.resolution == (RES, RES)
    assert [f.image_number for f in train.frames] == list(range(1, 11))
    files = _walk(synth_dir / "test")
    for k in range(1, 5):
        for rel in (f"image/{k}.png", f"mask/{k}.png", f"normal/{k}.png", f"depth/{k}.npy", f"mesh/{k}.ply"):
            assert rel in files
    assert not (synth_dir / "train" / "mesh").exists()
    f = -train.intrinsics[0]
    assert train.intrinsics[1] == f and 2.0 < f < 5.0
    for frame in train.frames + test.frames:
        assert set(frame.extra) == {"expression_norm", "jaw_magnitude", "neck_magnitude"}
        assert frame.extra["expression_norm"] == pytest.approx(float(np.linalg.norm(frame.expression)), rel=1e-5)
        assert frame.extra["jaw_magnitude"] == pytest.approx(float(np.linalg.norm(frame.pose[6:9])), rel=1e-5)
        assert frame.extra["neck_magnitude"] == pytest.approx(float(np.linalg.norm(frame.pose[3:6])), rel=1e-5)
    ds = FrameDataset(test, progress=False)
    assert {"normal", "normal_mask", "depth"} <= set(ds[0])


@pytest.mark.gl
def test_gt_matches_an_independent_ray_caster(synth_dir, ellipsoid_head):
    """Mask = silhouette, normals = interpolated mesh normals, depth = z-distance, mesh = posed head."""
    seq = read_sequence(synth_dir / "test")
    item = FrameDataset(seq, progress=False)[2]
    frame = seq.frames[2]
    head = MorphableHead(ellipsoid_head)
    with torch.no_grad():
        verts = head(torch.from_numpy(frame.expression)[None], torch.from_numpy(frame.pose)[None]).vertices[0].numpy()
    ply = trimesh.load(synth_dir / "test" / "mesh" / "3.ply", process=False)
    np.testing.assert_allclose(np.asarray(ply.vertices), verts, atol=1e-6)
    faces = np.asarray(ply.faces)
    np.testing.assert_array_equal(faces, ellipsoid_head.faces)

    o, d = pixel_rays(pixel_grid(RES, RES)[None], item["world_mat"][None], item["K"][None])
    o, d = o[0].numpy(), d[0].numpy()
    hit, t, fidx, bary = raycast(verts, faces, o, d)
    mask = item["mask"].numpy().reshape(-1)
    iou = (hit & mask).sum() / (hit | mask).sum()
    assert iou > 0.99 and (hit != mask).sum() <= 3  # ties on triangle edges at most

    both = hit & mask
    vn = vertex_normals(verts, faces).astype(np.float64)
    n_ref = (vn[faces[fidx[both]]] * bary[both][..., None]).sum(1)
    n_ref /= np.linalg.norm(n_ref, axis=1, keepdims=True)
    tri = verts[faces[fidx[both]]]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n_ref[(face_n * d[both]).sum(1) > 0] *= -1  # a triangle seen from behind shows its other side
    n_gt = item["normal"].numpy().reshape(-1, 3)[both]
    angle = np.degrees(np.arccos(np.clip((n_ref * n_gt).sum(1), -1, 1)))
    assert np.median(angle) < 0.6 and angle.max() < 2.0  # 8-bit encoding
    x = o[both] + t[both, None] * d[both]
    depth_ref = 4.0 - x[:, 2]
    np.testing.assert_allclose(item["depth"].numpy().reshape(-1)[both], depth_ref, atol=1e-4)


@pytest.mark.gl
def test_keypoints_land_inside_the_face_mask(synth_dir):
    for split in ("train", "test"):
        seq = read_sequence(synth_dir / split)
        ds = FrameDataset(seq, progress=False)
        for i in range(len(ds)):
            item = ds[i]
            m = item["mask"].numpy()
            uv = keypoints_to_pixels(item["keypoints"], RES, RES).numpy()
            cols, rows = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
            assert ((cols >= 0) & (cols < RES) & (rows >= 0) & (rows < RES)).all()
            assert m[rows, cols].all(), f"{split} frame {i}: a keypoint falls outside the mask"
            x0, y0, x1, y1 = item["bbox"].tolist()
            assert (uv[:, 0] > x0).all() and (uv[:, 0] < x1).all() and (uv[:, 1] > y0).all() and (uv[:, 1] < y1).all()


@pytest.mark.gl
def test_train_and_test_ranges(synth_dir):
    cfg = CFG.motion
    tr = read_sequence(synth_dir / "train", check_images="none")
    te = read_sequence(synth_dir / "test", check_images="none")
    get = lambda seq, key: np.array([f.extra[key] for f in seq.frames])  # noqa: E731
    assert get(tr, "expression_norm").max() == pytest.approx(cfg.train_expr_norm, rel=1e-5)
    lo, hi = cfg.test_expr_scale
    en = get(te, "expression_norm")
    assert en.min() >= lo * cfg.train_expr_norm * (1 - 1e-5) and en.max() <= hi * cfg.train_expr_norm * (1 + 1e-5)
    assert get(te, "jaw_magnitude").min() > get(tr, "jaw_magnitude").max()
    assert get(te, "neck_magnitude").min() > get(tr, "neck_magnitude").max()


def test_trajectories_at_default_lengths():
    cfg = MotionConfig()
    expr, pose = train_trajectory(300, np.random.default_rng([0, 0]), cfg)
    m = magnitudes(expr, pose)
    assert m["expression_norm"].max() == pytest.approx(cfg.train_expr_norm, rel=1e-5)
    assert m["expression_norm"].mean() < 0.7 * cfg.train_expr_norm
    assert (expr[:, cfg.train_expr_components:] == 0).all()  # low-dimensional
    energy = (expr ** 2).mean(0)
    assert energy[:3].sum() > 0.5 * energy.sum()  # concentrated in the first components
    assert m["jaw_magnitude"].min() == pytest.approx(0, abs=1e-6)
    assert m["jaw_magnitude"].max() == pytest.approx(cfg.train_jaw_max, rel=1e-5)
    assert (pose[:, 6] >= 0).all()  # the jaw only opens
    assert m["neck_magnitude"].max() == pytest.approx(cfg.train_neck_max, rel=1e-5)
    assert np.linalg.norm(pose[:, 9:12], axis=1).max() <= cfg.eye_max + 1e-6
    assert np.median(np.linalg.norm(pose[:, 9:12], axis=1)) < 0.7 * cfg.eye_max  # mostly forward
    assert (pose[:, :3] == 0).all()
    # smooth: frame-to-frame steps are small against the range
    assert np.abs(np.diff(pose[:, 3:6], axis=0)).max() < 0.1 * cfg.train_neck_max
    assert np.linalg.norm(np.diff(expr, axis=0), axis=1).max() < 0.5 * cfg.train_expr_norm

    texpr, tpose = extrapolation_trajectory(60, np.random.default_rng([0, 1]), cfg)
    tm = magnitudes(texpr, tpose)
    lo, hi = (s * cfg.train_expr_norm for s in cfg.test_expr_scale)
    assert tm["expression_norm"].min() == pytest.approx(lo, rel=1e-5)
    assert tm["expression_norm"].max() == pytest.approx(hi, rel=1e-5)
    assert tm["jaw_magnitude"].min() > m["jaw_magnitude"].max()
    assert tm["neck_magnitude"].min() > m["neck_magnitude"].max()
    assert (np.abs(texpr[:, cfg.train_expr_components:]).sum(1) > 0).all()  # components unseen in training


@pytest.mark.gl
def test_same_seed_same_bytes(tmp_path, ellipsoid_head):
    cfg = SynthConfig(resolution=24, train_frames=3, test_frames=2, seed=5)
    generate(tmp_path / "a", ellipsoid_head, cfg, progress=False)
    generate(tmp_path / "b", ellipsoid_head, cfg, progress=False)
    files = _walk(tmp_path / "a")
    assert files == _walk(tmp_path / "b") and len(files) == 2 + 5 * 3 + 6 * 2  # json; image, mask, normal, depth, semantic (+ mesh in test)
    _, mismatch, errors = filecmp.cmpfiles(tmp_path / "a", tmp_path / "b", files, shallow=False)
    assert not mismatch and not errors
    other = SynthConfig(resolution=24, train_frames=3, test_frames=2, seed=6)
    generate(tmp_path / "c", ellipsoid_head, other, progress=False)
    assert (tmp_path / "a/train/flame_params.json").read_bytes() != (tmp_path / "c/train/flame_params.json").read_bytes()


@pytest.mark.gl
def test_refuses_to_overwrite(tmp_path, ellipsoid_head):
    cfg = SynthConfig(resolution=16, train_frames=1, test_frames=1)
    (tmp_path / "mine" / "train").mkdir(parents=True)
    (tmp_path / "mine" / "train" / "notes.txt").write_text("keep me")
    with pytest.raises(ImavatarError, match="not empty"):
        generate(tmp_path / "mine", ellipsoid_head, cfg, progress=False)
    with pytest.raises(ImavatarError, match="did not write"):
        generate(tmp_path / "mine", ellipsoid_head, cfg, overwrite=True, progress=False)
    assert (tmp_path / "mine" / "train" / "notes.txt").exists() and not (tmp_path / "mine" / "test").exists()
    generate(tmp_path / "ours", ellipsoid_head, cfg, progress=False)
    generate(tmp_path / "ours", ellipsoid_head, cfg, overwrite=True, progress=False)


def test_intrinsics_frame_the_head():
    rest = np.array([[-0.3, -0.5, 0.0], [0.3, 0.5, 0.1]])
    f = -synthetic_intrinsics(rest, 0.75)[0]
    assert f == pytest.approx(0.75 * 4 / 1.0)
    # an off-centre mesh is kept inside the frame
    f = -synthetic_intrinsics(np.array([[0.0, -1.0, 0.0], [0.0, 0.2, 0.0]]), 0.75)[0]
    assert f * 1.0 / 4 <= 0.48 + 1e-6


@pytest.mark.gl
def test_cli_synth_then_check(tmp_path, ellipsoid_head, capsys):
    spec_file = tmp_path / "head.npz"
    ellipsoid_head.save_npz(spec_file)
    out = tmp_path / "bench"
    rc = main(["synth", "--out", str(out), "--subject", str(spec_file), "--res", "16", "--train-frames", "3",
               "--test-frames", "2", "--seed", "1", "--quiet"])
    assert rc == 0 and "expression norm" in capsys.readouterr().out
    assert main(["check", str(out)]) == 0
    text = capsys.readouterr().out
    assert "frames       3" in text and "frames       2" in text and "problems found: none" in text
    assert "2 of 2 sequence(s) usable" in text
    assert main(["check", str(out), "--sequence", "test", "--quick"]) == 0
    capsys.readouterr()
    data = json.loads((out / "test" / "flame_params.json").read_text())
    data["frames"][1]["pose"] = data["frames"][1]["pose"][:-1]
    (out / "test" / "flame_params.json").write_text(json.dumps(data))
    assert main(["check", str(out)]) == 2
    captured = capsys.readouterr()
    assert "frame 1 ('./image/2'): field 'pose' must have shape [15]" in captured.err
    assert "1 of 2 sequence(s) usable" in captured.out
    assert main(["check", str(tmp_path / "nothing")]) == 2


@pytest.mark.gl
def test_default_subject_is_the_builtin_head(tmp_path, capsys):
    """`imavatar synth` without --subject renders builtin:0; its GT agrees with the ray caster."""
    out = tmp_path / "bench"
    assert main(["synth", "--out", str(out), "--res", "24", "--train-frames", "2", "--test-frames", "1",
                 "--quiet"]) == 0
    assert "subject builtin:0" in capsys.readouterr().out
    seq = read_sequence(out / "test", check_images="full")
    assert seq.extra["synthetic"]["subject"] == "builtin:0"
    item = FrameDataset(seq, progress=False)[0]
    ply = trimesh.load(out / "test" / "mesh" / "1.ply", process=False)
    o, d = pixel_rays(pixel_grid(24, 24)[None], item["world_mat"][None], item["K"][None])
    hit, *_ = raycast(np.asarray(ply.vertices), np.asarray(ply.faces), o[0].numpy(), d[0].numpy(), chunk=16)
    mask = item["mask"].numpy().reshape(-1)
    assert (hit & mask).sum() / (hit | mask).sum() > 0.98
    uv = keypoints_to_pixels(item["keypoints"], 24, 24).numpy().astype(int)
    assert item["mask"].numpy()[uv[:, 1], uv[:, 0]].all()
