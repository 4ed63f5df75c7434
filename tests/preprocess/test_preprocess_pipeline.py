"""`imavatar preprocess` end to end: bad inputs, mediapipe missing, detection on real and synthetic
faces, and a short video through the whole command into a dataset the loaders accept.

Tests that need mediapipe skip unless an interpreter with it exists (scripts/setup_preprocess.sh).
"""
import numpy as np
import pytest
from PIL import Image

from imavatar.errors import ImavatarError
from imavatar.preprocess import detect
from imavatar.preprocess.landmarks import mediapipe_to_builtin, mediapipe_to_ibug
from imavatar.preprocess.pipeline import preprocess
from imavatar.preprocess.video import read_footage
from preprocess_helpers import MEDIAPIPE, astronaut_frames, needs_mediapipe, write_video


# ------------------------------------------------------------------ bad inputs (no mediapipe needed)
def test_missing_input(tmp_path):
    with pytest.raises(ImavatarError, match="input not found"):
        read_footage(tmp_path / "nope.mp4")


def test_not_a_video(tmp_path):
    p = tmp_path / "notes.mp4"
    p.write_text("this is not a video\n")
    with pytest.raises(ImavatarError, match="not a readable video"):
        read_footage(p)


def test_image_folder_problems(tmp_path):
    with pytest.raises(ImavatarError, match="no images found"):
        read_footage(tmp_path)
    Image.new("RGB", (8, 8)).save(tmp_path / "1.png")
    Image.new("RGB", (9, 8)).save(tmp_path / "2.png")
    with pytest.raises(ImavatarError, match="one size per folder"):
        read_footage(tmp_path)


def test_bad_shape_options(tmp_path, capsys):
    from imavatar.cli import main

    video = tmp_path / "v.mp4"
    write_video(video, [np.zeros((32, 32, 3), np.uint8)] * 2)
    assert main(["preprocess", str(video), "--out", str(tmp_path / "o"), "--subject", "builtin:0",
                 "--shape-dims", "5"]) == 2
    assert "builtin:0 is a fixed person" in capsys.readouterr().err
    assert main(["preprocess", str(video), "--out", str(tmp_path / "o"), "--shape-dims", "99"]) == 2
    assert "the built-in space has 7 components, got 99" in capsys.readouterr().err
    assert main(["preprocess", str(video), "--out", str(tmp_path / "o"), "--flame", str(tmp_path / "no.pkl")]) == 2
    assert "FLAME model file not found" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_video_is_decoded_at_the_requested_rate(tmp_path):
    frames = [np.full((32, 48, 3), 10 * i, np.uint8) for i in range(10)]
    write_video(tmp_path / "v.mp4", frames, fps=10)
    f = read_footage(tmp_path / "v.mp4", fps=5)
    assert f.frames[0].shape == (32, 48, 3) and 4 <= len(f.frames) <= 6
    np.testing.assert_allclose(np.diff(f.times), 0.2)


def test_mediapipe_missing_gives_the_setup_hint(tmp_path, monkeypatch):
    monkeypatch.setattr(detect, "candidate_pythons", lambda: [])
    with pytest.raises(ImavatarError, match="setup_preprocess.sh"):
        detect.find_mediapipe_python()
    with pytest.raises(ImavatarError, match="file not found"):
        detect.find_mediapipe_python(str(tmp_path / "python"))
    frames = [np.zeros((32, 32, 3), np.uint8)] * 3
    write_video(tmp_path / "v.mp4", frames)
    with pytest.raises(ImavatarError, match="setup_preprocess.sh"):
        preprocess(tmp_path / "v.mp4", tmp_path / "out", spec=None, progress=False)
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ with mediapipe
@needs_mediapipe
def test_landmarks_and_mask_on_a_photograph():
    import skimage.data

    img = skimage.data.astronaut()
    det = detect.run_detection([img], MEDIAPIPE, static=True, progress=False)
    assert det.found.tolist() == [True]
    kp = mediapipe_to_ibug(det.landmarks[0, :, :2])
    # the face of the photograph lies in x 170..280, y 60..200 (pixels of the 512 image)
    assert kp[:, 0].min() > 160 and kp[:, 0].max() < 290 and kp[:, 1].min() > 50 and kp[:, 1].max() < 210
    assert kp[36:42, 0].mean() < kp[42:48, 0].mean()  # subject's right eye is on the image left
    assert kp[27, 1] < kp[30, 1] < kp[51, 1] < kp[57, 1] < kp[8, 1]  # nose top, tip, lips, chin downwards
    assert np.linalg.norm(kp[68] - kp[36:42].mean(0)) < 6 and np.linalg.norm(kp[69] - kp[42:48].mean(0)) < 6
    mask = det.mask[0] > 127
    x0, y0 = np.floor(kp[:68].min(0)).astype(int)
    x1, y1 = np.ceil(kp[:68].max(0)).astype(int)
    assert mask[y0:y1, x0:x1].mean() > 0.95  # the face is foreground
    assert mask[:150, :120].mean() < 0.05  # the top-left corner (flag) is background


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A few frames rendered from the built-in head, with their GT keypoints."""
    from imavatar.data.format import read_sequence
    from imavatar.data.synth import SynthConfig, generate
    from imavatar.morphable.subject import resolve_subject

    out = tmp_path_factory.mktemp("synth")
    spec = resolve_subject("builtin:0")
    generate(out, spec, SynthConfig(resolution=128, train_frames=6, test_frames=1), progress=False)
    return spec, read_sequence(out / "train", check_images="none")


@pytest.mark.gl
@needs_mediapipe
def test_mapping_agrees_with_the_heads_own_landmarks(synthetic):
    """On renders of the built-in head the mapped face-mesh points land on the head's 68 landmarks:
    eyes, nose and lips within a few % of the face size (a wrong index would be off by 10-30%)."""
    _, seq = synthetic
    frames = [np.array(Image.open(seq.image_path(i)).convert("RGB").resize((256, 256), Image.BILINEAR))
              for i in range(len(seq))]
    det = detect.run_detection(frames, MEDIAPIPE, static=True, progress=False)
    assert det.found.all()
    for i, f in enumerate(seq.frames):
        gt = (f.flame_keypoints + 1) / 2 * 256
        ours = mediapipe_to_ibug(det.landmarks[i, :, :2], irises=False)
        e = np.linalg.norm(gt - ours, axis=1) / np.ptp(gt, 0).max()
        assert e.mean() < 0.06
        assert e[27:68].max() < 0.08  # nose, eyes, lips
        assert e[:17].mean() < 0.12 and e[17:27].mean() < 0.1  # jaw line and brows follow other conventions


@pytest.mark.gl
@needs_mediapipe
def test_calibrated_mapping_follows_the_builtin_heads_convention(synthetic):
    """The calibrated table (fitted on other subjects, 1..200) moves the jaw line and brows onto the
    built-in head's landmarks: builtin:0's own embedding is the identity space's."""
    _, seq = synthetic
    frames = [np.array(Image.open(seq.image_path(i)).convert("RGB").resize((256, 256), Image.BILINEAR))
              for i in range(len(seq))]
    det = detect.run_detection(frames, MEDIAPIPE, static=True, progress=False)
    assert det.found.all()
    gt = np.stack([(f.flame_keypoints[:68] + 1) / 2 * 256 for f in seq.frames])
    size = np.ptp(gt, 1).max(1)[:, None]
    e_ibug = np.linalg.norm(mediapipe_to_ibug(det.landmarks[..., :2], irises=False) - gt, axis=-1) / size
    e_ours = np.linalg.norm(mediapipe_to_builtin(det.landmarks[..., :2], irises=False) - gt, axis=-1) / size
    assert e_ours.mean() < 0.5 * e_ibug.mean()
    assert e_ours[:, :17].mean() < 0.4 * e_ibug[:, :17].mean() and e_ours[:, 17:27].mean() < 0.4 * e_ibug[:, 17:27].mean()


@pytest.mark.gl
@needs_mediapipe
def test_whole_command_on_a_short_video(tmp_path, synthetic, capsys):
    import imageio.v2 as imageio

    from imavatar.cli import main
    from imavatar.data.dataset import FrameDataset
    from imavatar.data.format import read_sequence
    from imavatar.data.locate import open_split

    frames = astronaut_frames(10)
    frames[4] = np.full_like(frames[4], 128)  # a frame without a face
    write_video(tmp_path / "me.mp4", frames)
    out = tmp_path / "data"
    rc = main(["preprocess", str(tmp_path / "me.mp4"), "--out", str(out), "--res", "128", "--iters", "150",
               "--test-from", "0.3", "--preview", "both", "--quiet"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "95th percentile" in printed and "dropped 1 frame(s) without a face: 4" in printed
    assert "fitted 7 built-in shape components of 'builtin:space'" in printed  # the default: identity fitted
    train = read_sequence(out / "train", check_images="full")
    test = read_sequence(out / "test", check_images="full")
    assert len(train) + len(test) == 9 and len(test) == 2  # frame 4 dropped; 0.32 s and 0.36 s are test
    assert train.extra["preprocess"]["frames_without_face"] == [4]
    assert 4 not in [f.extra["source_frame"] for f in train.frames]
    assert train.resolution == (128, 128)
    for f in train.frames:
        assert np.abs(f.flame_keypoints).max() < 1 and f.flame_keypoints.shape == (70, 2)
        assert f.extra["fit_error_px"] < 6  # 128 px crops of a real face fitted with the built-in head
    assert all(f.extra["landmark_pass"] == 2 for f in train.frames + test.frames)  # landmarked on the crops
    assert len(train.shape_params) == 100 and np.abs(train.shape_params[7:]).max() == 0
    assert np.abs(train.shape_params[:7]).max() > 0.05
    assert train.extra["preprocess"]["subject"] == "builtin:space"
    assert train.extra["preprocess"]["keypoints"] == "builtin"  # the face mesh mapped to the built-in head's convention
    assert (out / "preview.png").is_file()
    reader = imageio.get_reader(out / "preview.mp4", format="FFMPEG")
    try:
        assert sum(1 for _ in reader) == 9  # every kept frame
    finally:
        reader.close()
    ds = FrameDataset(open_split(out, "train"))
    item = ds[0]
    assert item is not None
    # the output is protected, and a second run needs --overwrite
    assert main(["preprocess", str(tmp_path / "me.mp4"), "--out", str(out), "--quiet"]) == 2


@needs_mediapipe
def test_builtin_shape_is_fitted_and_training_rebuilds_that_head(tmp_path, capsys):
    """The default built-in head: its shape is fitted, the dataset records builtin:space and the
    shape_params, and training (and `imavatar head --data`) build exactly the head that was fitted."""
    import torch
    import trimesh

    from imavatar.cli import main
    from imavatar.data.locate import open_split
    from imavatar.morphable import FLAME_SCALE
    from imavatar.morphable.builtin.shape_space import builtin_shape_space
    from imavatar.morphable.head import MorphableHead
    from imavatar.preprocess.tracking import LandmarkModel
    from imavatar.train.trainer import training_subject

    write_video(tmp_path / "me.mp4", astronaut_frames(6))
    out = tmp_path / "data"
    assert main(["preprocess", str(tmp_path / "me.mp4"), "--out", str(out), "--res", "128", "--iters", "150",
                 "--quiet"]) == 0
    assert "imavatar head --data" in capsys.readouterr().out
    split = open_split(out, "train")
    seq = split.sequences[0]
    spec, name = training_subject(split, None, None)
    assert name == "builtin:space"
    space = builtin_shape_space()
    E = torch.from_numpy(np.stack([f.expression for f in seq.frames])).float()
    P = torch.from_numpy(np.stack([f.pose for f in seq.frames])).float()
    beta = torch.from_numpy(seq.shape_params[:space.n_shape])
    with torch.no_grad():
        trained = MorphableHead(spec).float()(E, P).landmarks
        fitted = LandmarkModel(MorphableHead(space.head).float(), space.shape_dirs)(E, P, beta)[:, :68]
    torch.testing.assert_close(trained, fitted, atol=1e-5, rtol=0)
    assert main(["head", "--data", str(out), "--out", str(tmp_path / "fitted.ply")]) == 0
    mesh = trimesh.load(tmp_path / "fitted.ply", process=False, force="mesh")
    np.testing.assert_allclose(np.asarray(mesh.vertices), spec.v_template * FLAME_SCALE, atol=1e-5)


@needs_mediapipe
def test_no_face_at_all(tmp_path):
    frames = [np.full((64, 64, 3), 30 * i, np.uint8) for i in range(4)]
    write_video(tmp_path / "wall.mp4", frames)
    with pytest.raises(ImavatarError, match="no face detected in any of the 4 frames"):
        preprocess(tmp_path / "wall.mp4", tmp_path / "out", spec=None, progress=False)
    assert not (tmp_path / "out").exists()


@needs_mediapipe
def test_flame_shape_is_fitted_and_training_rebuilds_that_head(tmp_path, capsys):
    """--flame: the shape is fitted, written as shape_params, and the head training builds from
    the dataset (load_flame with those shape_params) is the head the tracker fitted."""
    import torch

    from imavatar.cli import main
    from imavatar.data.locate import open_split
    from imavatar.morphable.flame import load_flame_shape_space
    from imavatar.morphable.head import MorphableHead
    from imavatar.morphable.subject import resolve_subject
    from imavatar.preprocess.tracking import LandmarkModel
    from imavatar.train.trainer import training_subject
    from preprocess_helpers import smooth_shape_basis, write_flame_npz

    base = resolve_subject("builtin:0")
    flame = write_flame_npz(tmp_path / "flame.npz", base, smooth_shape_basis(base, 10))
    write_video(tmp_path / "me.mp4", astronaut_frames(6))
    out = tmp_path / "data"
    assert main(["preprocess", str(tmp_path / "me.mp4"), "--out", str(out), "--res", "128", "--iters", "150",
                 "--flame", str(flame), "--quiet"]) == 0
    assert "fitted 100 FLAME shape components" in capsys.readouterr().out
    split = open_split(out, "train")
    seq = split.sequences[0]
    beta = seq.shape_params
    assert beta.shape == (100,) and np.abs(beta[:10]).max() > 0.05 and np.abs(beta[10:]).max() == 0
    assert seq.extra["preprocess"]["shape"]["fitted"] == 100

    spec, name = training_subject(split, None, str(flame))
    assert name == f"flame:{flame}"
    recorded, _ = training_subject(split, None, None)  # the dataset names its model: no flag needed
    np.testing.assert_array_equal(recorded.v_template, spec.v_template)
    flame.rename(tmp_path / "moved.npz")
    with pytest.raises(ImavatarError, match="tracked with the FLAME model .* pass --flame"):
        training_subject(split, None, None)
    (tmp_path / "moved.npz").rename(flame)
    E = torch.from_numpy(np.stack([f.expression for f in seq.frames])).float()
    P = torch.from_numpy(np.stack([f.pose for f in seq.frames])).float()
    zero_shape, dirs = load_flame_shape_space(flame, 100)
    with torch.no_grad():
        trained = MorphableHead(spec).float()(E, P).landmarks
        fitted = LandmarkModel(MorphableHead(zero_shape).float(), dirs)(E, P, torch.from_numpy(beta))[:, :68]
    torch.testing.assert_close(trained, fitted, atol=1e-5, rtol=0)
    for f in seq.frames:
        assert f.extra["fit_error_px"] < 6


@needs_mediapipe
def test_dense_points_change_the_fit_not_the_keypoints(tmp_path, capsys):
    """`--dense` fits the built-in head to all 468 face-mesh points too: the dataset records it and
    the 68 (+2) keypoints written are the same as without it."""
    from imavatar.cli import main
    from imavatar.data.format import read_sequence

    write_video(tmp_path / "me.mp4", astronaut_frames(6))
    runs = {}
    for flag in ("--no-dense", "--dense"):
        out = tmp_path / flag.strip("-")
        assert main(["preprocess", str(tmp_path / "me.mp4"), "--out", str(out), "--res", "128", "--iters", "150",
                     "--quiet", flag]) == 0
        runs[flag] = read_sequence(out / "train", check_images="none")
    plain, dense = runs["--no-dense"], runs["--dense"]
    assert plain.extra["preprocess"]["dense_points"] == 0 and dense.extra["preprocess"]["dense_points"] == 468
    for a, b in zip(plain.frames, dense.frames):
        np.testing.assert_array_equal(a.flame_keypoints, b.flame_keypoints)
        assert b.extra["fit_error_px"] < 6
    assert not np.allclose(plain.shape_params, dense.shape_params)
