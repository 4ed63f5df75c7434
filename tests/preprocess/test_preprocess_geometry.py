"""Pure functions of preprocessing: the 478 -> 68 (+2) mapping, crop boxes and their smoothing, masks, splits,
crop/source mappings, tiles of the small-face search."""
import numpy as np
import pytest

from imavatar.errors import ImavatarError
from imavatar.preprocess.crop import (crop_image, face_box, gaussian_weights, points_from_crop, points_to_crop,
                                     smooth_boxes)
from imavatar.preprocess.landmarks import (BUILTIN_TABLE, IBUG_FROM_MEDIAPIPE, IRIS_CENTRES, builtin_table,
                                          keypoint_convention, landmark_weights, mediapipe_keypoints,
                                          mediapipe_to_builtin, mediapipe_to_ibug)
from imavatar.preprocess.passes import FaceTrack
from imavatar.preprocess.masks import clean_mask
from imavatar.preprocess.pipeline import split_by_time
from imavatar.preprocess.tiles import most_central_hit, search_frames, tile_levels


def test_mapping_table_is_68_distinct_mesh_vertices():
    assert IBUG_FROM_MEDIAPIPE.shape == (68,)
    assert len(set(IBUG_FROM_MEDIAPIPE.tolist())) == 68
    assert IBUG_FROM_MEDIAPIPE.min() >= 0 and IBUG_FROM_MEDIAPIPE.max() < 468  # irises are 468..477
    assert IBUG_FROM_MEDIAPIPE[8] == 152  # chin
    assert IRIS_CENTRES.tolist() == [468, 473]


def test_mediapipe_to_ibug_picks_the_rows():
    pts = np.stack([np.arange(478), -np.arange(478), np.arange(478) * 2], -1)[None].repeat(2, 0)  # [2, 478, 3]
    out = mediapipe_to_ibug(pts)
    assert out.shape == (2, 70, 3)
    np.testing.assert_array_equal(out[1, :68, 0], IBUG_FROM_MEDIAPIPE)
    np.testing.assert_array_equal(out[0, 68:, 1], -IRIS_CENTRES)
    assert mediapipe_to_ibug(pts[..., :2], irises=False).shape == (2, 68, 2)
    with pytest.raises(ImavatarError, match="478"):
        mediapipe_to_ibug(np.zeros((468, 2)))


def test_builtin_table_loads_as_plain_arrays_and_ships():
    index, weight = builtin_table()
    n = index.shape[1]
    assert index.shape == weight.shape == (68, n) and 1 <= n <= 64
    assert index.min() >= 0 and index.max() < 468  # mesh vertices, not the irises
    np.testing.assert_allclose(weight.sum(1), 1, atol=1e-5)  # affine: invariant to where the face is
    np.testing.assert_array_equal(index[:, 0], IBUG_FROM_MEDIAPIPE)  # each point starts from its iBUG vertex
    assert all(len(set(r)) == n for r in index.tolist())
    with np.load(BUILTIN_TABLE, allow_pickle=False) as z:  # no pickled objects
        subjects = z["subjects"]
        assert z["index"].shape == (68, n)
    assert subjects.min() >= 1 and subjects.max() <= 200  # the space's training range, never an unseen subject
    from pathlib import Path

    pyproject = (Path(__file__).resolve().parents[2] / "pyproject.toml").read_text()
    assert f'"imavatar.preprocess" = ["{BUILTIN_TABLE.name}"]' in pyproject  # installed with the package


def test_mediapipe_to_builtin_is_what_the_table_says():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(3, 478, 2)) * 50 + 128
    index, weight = builtin_table()
    out = mediapipe_to_builtin(pts)
    assert out.shape == (3, 70, 2) and out.dtype == np.float64
    for i in (0, 8, 19, 30, 45, 57, 66):
        np.testing.assert_allclose(out[:, i], (weight[i][None, :, None] * pts[:, index[i]]).sum(1))
    np.testing.assert_array_equal(out[:, 68:], pts[:, IRIS_CENTRES])
    # a similarity transform of the face mesh moves the keypoints alike
    a = 0.3
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    moved = mediapipe_to_builtin(1.7 * pts @ R.T + np.array([12.0, -5.0]))
    np.testing.assert_allclose(moved, 1.7 * out @ R.T + np.array([12.0, -5.0]), atol=1e-8)
    assert mediapipe_keypoints(pts[0], "builtin", irises=False).shape == (68, 2)
    np.testing.assert_array_equal(mediapipe_keypoints(pts, "ibug"), mediapipe_to_ibug(pts))
    with pytest.raises(ImavatarError, match="convention"):
        mediapipe_keypoints(pts, "flame")
    with pytest.raises(ImavatarError, match="478"):
        mediapipe_to_builtin(np.zeros((468, 2)))


def test_keypoint_convention_by_subject():
    assert keypoint_convention("builtin:space") == keypoint_convention("builtin:1000") == "builtin"
    assert keypoint_convention("flame:/models/generic_model.pkl") == keypoint_convention("generic_model") == "ibug"


def test_face_track_keypoints_in_either_convention():
    rng = np.random.default_rng(1)
    N, R = 3, 256
    first_mesh = rng.uniform(100, 300, (N, 478, 2))
    crop_mesh = rng.uniform(0, R, (N, 478, 2))
    boxes = np.array([[200.0, 200.0, 400.0]] * N)
    track = FaceTrack(boxes=boxes, first=mediapipe_to_ibug(first_mesh), first_found=np.ones(N, bool),
                      searched=np.zeros(N, bool), crop=mediapipe_to_ibug(crop_mesh),
                      crop_found=np.array([True, False, True]), mask=np.zeros((N, R, R), np.uint8), resolution=R,
                      first_mesh=first_mesh.astype(np.float32), crop_mesh=crop_mesh.astype(np.float32))
    ours = track.keypoints(128, "builtin")
    np.testing.assert_allclose(ours[0], mediapipe_to_builtin(crop_mesh[0].astype(np.float32) * 0.5), atol=1e-4)
    np.testing.assert_allclose(ours[1], mediapipe_to_builtin(points_to_crop(first_mesh[1].astype(np.float32),
                                                                            boxes[1], 128)), atol=1e-4)
    ibug = track.keypoints(128)
    np.testing.assert_allclose(ibug[0], mediapipe_to_ibug(crop_mesh[0]) * 0.5)
    np.testing.assert_allclose(ibug[1], points_to_crop(mediapipe_to_ibug(first_mesh[1]), boxes[1], 128))


def test_landmark_weights():
    w = landmark_weights(70, jaw=0.25, iris=2.0)
    assert w[:17].tolist() == [0.25] * 17 and w[17:68].min() == 1 and w[68:].tolist() == [2.0, 2.0]
    with pytest.raises(ImavatarError):
        landmark_weights(69)


def test_face_box_is_a_square_around_the_points():
    pts = np.array([[10.0, 20.0], [50.0, 20.0], [30.0, 40.0]])
    cx, cy, size = face_box(pts, scale=2.0, lift=0.0)
    assert (cx, cy, size) == (30.0, 30.0, 80.0)
    assert face_box(pts, scale=2.0, lift=0.25)[1] == pytest.approx(30.0 - 20.0)


def test_smoothing_keeps_constants_and_lines_and_fills_gaps():
    n = 40
    t = np.arange(n, dtype=float)
    boxes = np.stack([3 + 0.5 * t, np.full(n, 7.0), 100 - t], 1)
    valid = np.ones(n, bool)
    valid[[5, 6, 20]] = False
    garbage = boxes.copy()
    garbage[~valid] = 1e6  # rows of invalid frames must not matter
    out = smooth_boxes(garbage, valid, sigma=2.0)
    np.testing.assert_allclose(out[:, 1], 7.0)
    r = int(np.ceil(3 * 2.0))
    # a symmetric kernel reproduces a line exactly away from the ends; gaps take the interpolated line
    np.testing.assert_allclose(out[r:-r, 0], boxes[r:-r, 0], atol=1e-9)
    np.testing.assert_allclose(out[r:-r, 2], boxes[r:-r, 2], atol=1e-9)
    np.testing.assert_allclose(smooth_boxes(garbage, valid, 0.0), boxes, atol=1e-9)


def test_smoothing_reduces_jitter_by_the_kernel_factor():
    rng = np.random.default_rng(0)
    n, sigma = 4000, 3.0
    noise = rng.normal(0, 1, (n, 3))
    out = smooth_boxes(noise, np.ones(n, bool), sigma)
    w = gaussian_weights(sigma)
    expected_var = (w ** 2).sum()  # variance of a weighted mean of iid unit noise
    assert out[50:-50].var(0) == pytest.approx(np.full(3, expected_var), rel=0.1)
    with pytest.raises(ImavatarError, match="no frame"):
        smooth_boxes(noise[:3], np.zeros(3, bool), sigma)


@pytest.mark.parametrize("size", [40.0, 150.0, 300.0])  # enlarging, shrinking, shrinking by > 2x (two steps)
def test_crop_maps_pixels_like_points_to_crop(size):
    H, W = 200, 240
    centre_src = np.array([131.3, 77.6])  # a smooth blob centred here (continuous pixel coordinates)
    vs, us = np.mgrid[0:H, 0:W] + 0.5
    blob = np.exp(-((us - centre_src[0]) ** 2 + (vs - centre_src[1]) ** 2) / (2 * 3.0 ** 2))
    img = np.repeat(np.rint(blob * 255).astype(np.uint8)[..., None], 3, -1)
    box = np.array([128.0, 80.0, size])  # the blob lies well inside the box
    res = 32
    crop = crop_image(img, box, res).astype(float)[..., 0]
    expect = points_to_crop(centre_src, box, res)
    vv, uu = np.mgrid[0:res, 0:res] + 0.5
    centre = np.array([(crop * uu).sum(), (crop * vv).sum()]) / crop.sum()
    np.testing.assert_allclose(centre, expect, atol=0.1)


def test_crop_outside_the_frame_is_filled():
    img = np.full((20, 20, 3), 200, np.uint8)
    crop = crop_image(img, np.array([0.0, 0.0, 20.0]), 10, fill=(0, 0, 0))
    assert crop[:4, :4].max() == 0 and crop[-3:, -3:].min() == 200


def test_clean_mask_keeps_the_largest_region_without_holes():
    prob = np.zeros((40, 40), np.uint8)
    prob[5:30, 5:30] = 255
    prob[15:18, 15:18] = 0  # a hole
    prob[35:38, 35:38] = 255  # a speck
    m = clean_mask(prob)
    assert m[5:30, 5:30].all() and m.sum() == 25 * 25


def test_split_by_time():
    t = np.arange(20) / 10
    assert split_by_time(t, None).sum() == 2 and split_by_time(t, None)[-2:].all()
    np.testing.assert_array_equal(split_by_time(t, 1.5), t >= 1.5)
    with pytest.raises(ImavatarError, match="--test-from"):
        split_by_time(t, 5.0)
    with pytest.raises(ImavatarError, match="at least 2"):
        split_by_time(t[:1], None)


# ------------------------------------------------------------------ crop <-> source, tiles, search frames
def test_points_from_crop_inverts_points_to_crop():
    rng = np.random.default_rng(4)
    pts = rng.uniform(0, 500, (7, 70, 2))
    for box in (np.array([120.5, 300.0, 64.0]), np.array([250.0, 100.0, 900.0])):
        for res in (128, 256):
            back = points_from_crop(points_to_crop(pts, box, res), box, res)
            np.testing.assert_allclose(back, pts, atol=1e-9)
    # the crop's corners are the box's corners
    np.testing.assert_allclose(points_from_crop(np.array([[0.0, 0.0], [256.0, 256.0]]), np.array([100.0, 50.0, 40.0]), 256),
                               [[80.0, 30.0], [120.0, 70.0]])


@pytest.mark.parametrize("H,W", [(720, 1280), (480, 640), (600, 600), (1000, 300)])
def test_tiles_hold_every_face_up_to_half_a_tile(H, W):
    """Every square of side <= half a tile's side, anywhere in the frame, lies wholly inside
    some tile of that level: checked on a dense grid of positions."""
    levels = tile_levels(H, W, min_side=96, levels=3)
    assert levels, "at least one level"
    for boxes in levels:
        side = boxes[0, 2]
        assert np.all(boxes[:, 2] == side)
        lo, hi = boxes[:, :2] - side / 2, boxes[:, :2] + side / 2
        assert lo.min() >= -1e-9 and hi[:, 0].max() <= W + 1e-9 and hi[:, 1].max() <= H + 1e-9
        f = side / 2
        for x in np.linspace(0, W - f, 23):
            for y in np.linspace(0, H - f, 17):
                inside = (lo[:, 0] <= x + 1e-9) & (lo[:, 1] <= y + 1e-9) & (hi[:, 0] >= x + f - 1e-9) & (hi[:, 1] >= y + f - 1e-9)
                assert inside.any(), (side, x, y)
    sides = [b[0, 2] for b in levels]
    assert sides == sorted(sides, reverse=True) and min(sides) >= 96
    # a square frame's whole-frame level is left out (the first pass saw it); tiny frames get none
    assert tile_levels(600, 600)[0][0, 2] == 300
    assert tile_levels(64, 64) == []


def test_most_central_hit():
    boxes = np.array([[50.0, 50.0, 100.0], [100.0, 50.0, 100.0], [150.0, 50.0, 100.0]])
    face = np.array([[90.0, 45.0], [110.0, 55.0]])  # centred on tile 1, at the edges of tiles 0 and 2
    pts = np.stack([face] * 3)
    assert most_central_hit(pts, np.array([True, True, True]), boxes) == 1
    assert most_central_hit(pts, np.array([True, False, True]), boxes) in (0, 2)
    assert most_central_hit(pts, np.zeros(3, bool), boxes) is None


def test_search_frames():
    found = np.zeros(30, bool)
    found[[0, 1, 2]] = True
    # frames 3..7 are within 5 of a face; 8.. are far: every 5th of them
    np.testing.assert_array_equal(search_frames(found, 5), [8, 13, 18, 23, 28])
    np.testing.assert_array_equal(search_frames(np.zeros(12, bool), 5), [0, 5, 10])
    assert len(search_frames(np.ones(12, bool), 5)) == 0
    gap = np.ones(20, bool)
    gap[4] = False  # a single frame without a face among faces: its box is interpolated, no search
    assert len(search_frames(gap, 5)) == 0


def test_smoothing_follows_a_steady_motion_to_the_ends():
    """A face moving at constant speed: the box stays on it in the first and last frames too
    (a plain normalised average would lag by about sigma frames there), also in short videos."""
    for n in (3, 8, 40):
        t = np.arange(n, dtype=float)
        boxes = np.stack([100 + 8 * t, 50 - 3 * t, 90 + 0.5 * t], 1)
        np.testing.assert_allclose(smooth_boxes(boxes, np.ones(n, bool), 3.0), boxes, atol=1e-9)
    one = smooth_boxes(np.array([[1.0, 2.0, 3.0]]), np.ones(1, bool), 3.0)
    np.testing.assert_allclose(one, [[1.0, 2.0, 3.0]])
