"""Detection passes: the second pass on the crops agrees with the first pass on whole frames,
and a face too small for the first pass is found by the tile search and landmarked on its crop.
Needs mediapipe (skips without it)."""
import numpy as np
from PIL import Image

from imavatar.preprocess import detect
from imavatar.preprocess.crop import points_from_crop
from imavatar.preprocess.landmarks import mediapipe_to_ibug
from imavatar.preprocess.passes import detect_faces
from preprocess_helpers import MEDIAPIPE, astronaut_frames, needs_mediapipe

pytestmark = needs_mediapipe


def test_second_pass_agrees_with_the_first_on_the_astronaut_clip():
    """8 frames of 192 px, crops of 256 px: both passes find every frame and their landmarks
    agree to 3 px mean per frame, 8 px for any point (measured: 1.7 px mean, 2.0 px for the
    worst frame, 4.3 px max)."""
    faces = detect_faces(astronaut_frames(8, 192), MEDIAPIPE, progress=False)
    assert faces.first_found.all() and faces.crop_found.all() and not faces.searched.any()
    assert faces.mask.shape == (8, 256, 256)
    first, second = faces.first_in_crop(256), faces.keypoints(256)
    d = np.linalg.norm(first - second, axis=-1)  # [8, 70]
    assert d.mean(1).max() < 3 and d.max() < 8
    # keypoints at another output size are the same points, scaled
    np.testing.assert_allclose(faces.keypoints(128), second / 2, atol=1e-9)
    # the masks of the crops hold the face and leave out the wall behind
    for i in range(8):
        u, v = second[i, :68].astype(int).T
        assert (faces.mask[i, v, u] > 127).mean() > 0.95
        assert (faces.mask[i, :24, :24] > 127).mean() < 0.1


def test_small_face_in_a_big_frame():
    """The photograph shrunk to 256 px (a 46 px face) in 1280 x 720 frames: the whole-frame
    pass finds nothing, the tile search finds frame 0, the crops of the others come from the
    interpolated boxes, and every frame's landmarks land within 3% of the face size (mean) of
    the landmarks found on the full-size photograph, mapped into the frame."""
    import skimage.data

    photo = skimage.data.astronaut()
    side = 256
    small = np.array(Image.fromarray(photo).resize((side, side), Image.BILINEAR))
    offsets = [(300 + 6 * i, 100 + 4 * i) for i in range(3)]
    frames = []
    for x, y in offsets:
        canvas = np.full((720, 1280, 3), 90, np.uint8)
        canvas[y:y + side, x:x + side] = small
        frames.append(canvas)
    faces = detect_faces(frames, MEDIAPIPE, progress=False)
    assert faces.searched.tolist() == [True, False, False]  # searched: the whole-frame pass missed it
    assert not faces.first_found[1:].any()
    assert faces.crop_found.all()
    ref = mediapipe_to_ibug(detect.run_detection([photo], MEDIAPIPE, static=True, progress=False,
                                                 masks=False).landmarks[0, :, :2])
    for i, (x, y) in enumerate(offsets):
        expect = ref * side / 512 + [x, y]
        got = points_from_crop(faces.keypoints(256)[i], faces.boxes[i], 256)
        size = np.ptp(expect[:68], 0).max()
        assert np.linalg.norm(got - expect, axis=-1).mean() < 0.03 * size
        # the crop holds the whole face (the box of frame 0 serves frames 1-2, where the face has moved)
        cx, cy, box = faces.boxes[i]
        assert np.abs(expect - [cx, cy]).max() < 0.5 * box
        assert 1.5 * size < box < 3 * size
