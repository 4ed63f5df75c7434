"""Semantic class maps of `imavatar preprocess`: the split by face oval, eyes, lips and a neck line on a
synthetic face with a known answer, on the astronaut photograph through the detector (skips without
mediapipe), and the semantic/ files the pipeline writes."""
import numpy as np
import pytest
from PIL import Image

from imavatar.data.semantics import (BACKGROUND, CLOTH, EYES, HAIR, MOUTH, OTHER, SKIN, class_fractions,
                                     read_semantic)
from imavatar.errors import ImavatarError
from imavatar.preprocess.semantic import (FACE_OVAL, INNER_LIPS, LEFT_EYE, NECK_INSET, RIGHT_EYE, polygon_mask,
                                          semantic_classes)

from preprocess_helpers import MEDIAPIPE, astronaut_frames, needs_mediapipe, write_video

H = W = 100
CX, CY, RX, RY = 50.0, 40.0, 20.0, 25.0  # the face oval: top at y = 15, chin at y = 65, face height 50


def ring(n, cx, cy, rx, ry):
    """n points [n, 2] on an ellipse, clockwise on screen from its top (as the face-mesh rings run)."""
    t = 2 * np.pi * np.arange(n) / n
    return np.stack([cx + rx * np.sin(t), cy - ry * np.cos(t)], 1)


@pytest.fixture
def face():
    """A fake face mesh [478, 2]: an elliptic oval, two round eyes, an oval mouth."""
    mesh = np.zeros((478, 2))
    mesh[FACE_OVAL] = ring(len(FACE_OVAL), CX, CY, RX, RY)
    mesh[RIGHT_EYE] = ring(len(RIGHT_EYE), 42, 35, 3, 3)  # the subject's right eye is on the image's left
    mesh[LEFT_EYE] = ring(len(LEFT_EYE), 58, 35, 3, 3)
    mesh[INNER_LIPS] = ring(len(INNER_LIPS), 50, 53, 6, 2)
    return mesh


def person(top=5):
    mask = np.zeros((H, W), bool)
    mask[top:, 10:90] = True
    return mask


def test_synthetic_face_has_the_analytic_classes(face):
    out = semantic_classes(person(), face, "frame 0", neck_depth=0.4)
    assert out.shape == (H, W) and out.dtype == np.uint8
    np.testing.assert_array_equal(out != BACKGROUND, person())  # the foreground is the mask
    at = lambda x, y: out[y, x]  # noqa: E731 (pixel column x, row y)
    assert at(50, 40) == SKIN and at(50, 25) == SKIN  # face centre, forehead
    assert at(42, 35) == EYES and at(58, 35) == EYES and at(50, 53) == MOUTH
    assert at(50, 12) == HAIR and at(15, 40) == HAIR and at(80, 20) == HAIR  # above and beside the face
    # the neck line lies 0.4 x 50 = 20 px under the chin (y = 65): rows with centres <= 85 are neck
    assert at(50, 70) == SKIN and at(50, 84) == SKIN and at(50, 85) == CLOTH and at(50, 99) == CLOTH
    # beside the neck: hair down to the shoulders' line 0.1 x 50 = 5 px under the chin, then cloth (the
    # jaw's x-range 50 -+ 18.8 px widened by 0.15 of its width: shoulders left of x = 25.6)
    assert at(15, 69) == HAIR and at(15, 71) == CLOTH and at(15, 84) == CLOTH and at(30, 84) == HAIR
    # the jaw is the ring's lowest third (points at 110..250 deg, x = 50 -+ 20 sin 110 deg), narrowed by the inset
    half = RX * np.sin(np.radians(110)) * (1 - 2 * NECK_INSET)
    inside = (np.arange(W) + 0.5 >= CX - half) & (np.arange(W) + 0.5 <= CX + half)
    np.testing.assert_array_equal(out[75] == SKIN, inside & person()[75])
    assert set(np.unique(out[75][~inside & person()[75]])) == {HAIR, CLOTH}
    # the chin's sides outside the oval and above the neck box are hair, not skin
    assert at(32, 62) == HAIR
    # the whole face is skin, eyes or mouth
    oval = polygon_mask(face[FACE_OVAL], (H, W))
    assert set(np.unique(out[oval])) == {SKIN, EYES, MOUTH}


def test_classes_are_clipped_to_the_mask(face):
    out = semantic_classes(person(top=30), face, "frame 0")  # the mask cuts through the face
    np.testing.assert_array_equal(out != BACKGROUND, person(top=30))
    assert (out[:30] == BACKGROUND).all() and out[40, 50] == SKIN


def test_deeper_neck_line_moves_cloth_down(face):
    shallow = semantic_classes(person(), face, "frame 0", neck_depth=0.2)
    deep = semantic_classes(person(), face, "frame 0", neck_depth=0.5)
    assert shallow[80, 50] == CLOTH and deep[80, 50] == SKIN
    assert (deep == CLOTH).sum() < (shallow == CLOTH).sum()


def test_no_landmarks_label_the_person_other():
    out = semantic_classes(person(), None, "frame 3")
    assert set(np.unique(out[person()])) == {OTHER} and (out[~person()] == BACKGROUND).all()


def test_bad_input_names_the_frame(face):
    with pytest.raises(ImavatarError, match="frame 7: .*person mask"):
        semantic_classes(np.zeros((4, 4, 3)), face, "frame 7")
    with pytest.raises(ImavatarError, match="frame 7: .*face-mesh points"):
        semantic_classes(person(), face[:100], "frame 7")
    bad = face.copy()
    bad[FACE_OVAL[3]] = np.nan
    with pytest.raises(ImavatarError, match="frame 7: .*not all finite"):
        semantic_classes(person(), bad, "frame 7")
    with pytest.raises(ImavatarError, match="frame 7: .*degenerate"):
        semantic_classes(person(), np.zeros((478, 2)), "frame 7")
    with pytest.raises(ImavatarError, match="frame 7: .*neck depth"):
        semantic_classes(person(), face, "frame 7", neck_depth=-0.1)


@needs_mediapipe
def test_astronaut_photograph_through_the_detector():
    """The whole photograph (face, neck in a turtleneck, spacesuit to the bottom edge): face and eyes
    from the face mesh, hair above the face, cloth along the bottom."""
    import skimage.data

    from imavatar.preprocess.detect import run_detection
    from imavatar.preprocess.masks import clean_mask

    img = skimage.data.astronaut()
    det = run_detection([img], MEDIAPIPE, static=True, progress=False)
    assert det.found[0]
    mask, mesh = clean_mask(det.mask[0]), det.landmarks[0, :, :2]
    out = semantic_classes(mask, mesh, "astronaut")
    np.testing.assert_array_equal(out != BACKGROUND, mask)
    oval = mesh[FACE_OVAL]
    cx, cy = oval.mean(0)
    assert out[int(cy), int(cx)] == SKIN
    for ring_ in (LEFT_EYE, RIGHT_EYE):
        ex, ey = mesh[ring_].mean(0)
        assert out[int(ey), int(ex)] == EYES
    top = oval[np.argmin(oval[:, 1])]
    face_h = np.ptp(oval[:, 1])
    above = [(int(top[0]) + dx, int(top[1] - 0.06 * face_h)) for dx in (-10, 0, 10)]
    assert all(mask[y, x] and out[y, x] == HAIR for x, y in above)
    rows = np.flatnonzero(mask.any(1))
    bottom = out[rows[-10]:rows[-1] + 1][mask[rows[-10]:rows[-1] + 1]]
    assert (bottom == CLOTH).mean() > 0.95
    share = class_fractions(out)
    assert 0.03 < share["skin"] < 0.25 and 0.03 < share["hair"] < 0.25 and 0.5 < share["cloth"] < 0.95
    assert 0 < share["eyes"] < 0.01 and share["other"] == 0


@needs_mediapipe
def test_pipeline_writes_a_semantic_map_per_frame(tmp_path):
    from imavatar.data.dataset import FrameDataset
    from imavatar.data.format import read_sequence
    from imavatar.data.locate import open_split
    from imavatar.morphable.subject import resolve_subject
    from imavatar.preprocess.pipeline import PreprocessConfig, preprocess

    write_video(tmp_path / "me.mp4", astronaut_frames(5))
    cfg = PreprocessConfig(resolution=64, preview="png")
    cfg.tracking.iters_rigid, cfg.tracking.iters = 30, 30
    out = tmp_path / "data"
    preprocess(tmp_path / "me.mp4", out, resolve_subject("builtin:0"), cfg, mediapipe_python=MEDIAPIPE,
               progress=False)
    kept = 0
    for split in ("train", "test"):
        seq = read_sequence(out / split, check_images="none")
        kept += len(seq.frames)
        names = sorted(p.name for p in (out / split / "semantic").iterdir())
        assert names == sorted(f"{k}.png" for k in range(1, len(seq.frames) + 1))
        for k in range(1, len(seq.frames) + 1):
            classes = read_semantic(out / split / "semantic" / f"{k}.png", f"{split} frame {k}")
            mask = np.array(Image.open(out / split / "mask" / f"{k}.png")) > 127
            assert classes.shape == (64, 64) and classes.dtype == np.uint8
            np.testing.assert_array_equal(classes != BACKGROUND, mask)
            assert (classes == SKIN).any() and (classes == HAIR).any() and (classes == EYES).any()
    assert read_sequence(out / "train", check_images="none").extra["preprocess"]["semantic"]["neck_depth"] == 0.4
    item = FrameDataset(open_split(out, "train"), progress=False)[0]
    assert item["semantic"].shape == (64, 64)
    # the preview shows each frame's classes beside it: 64 px crops are drawn 4x, two panels per cell, 4 a row
    preview = np.asarray(Image.open(out / "preview.png"))
    assert preview.shape == (256 * -(-kept // 4), min(kept, 4) * 2 * 256, 3)
