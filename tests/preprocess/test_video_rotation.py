"""Phone videos' rotation flag: frames come out as a phone shows them, with the upright size."""
import subprocess

import imageio_ffmpeg
import numpy as np
import pytest

from imavatar.errors import ImavatarError
from imavatar.preprocess.video import quarter_turns, read_footage, rotation_degrees

W, H = 64, 48
RED, BLUE = (255, 0, 0), (0, 0, 255)


def _pattern() -> np.ndarray:
    """Grey with a red top-left and a blue bottom-right block (16 x 16: whole chroma blocks)."""
    img = np.full((H, W, 3), 128, np.uint8)
    img[:16, :16] = RED
    img[-16:, -16:] = BLUE
    return img


def _ffmpeg(*args):
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", *args], check=True,
                   stdin=subprocess.DEVNULL, capture_output=True)


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """clip(degrees): the pattern's 3-frame mp4, flagged with a counter-clockwise display rotation
    (stream-copied, as a phone writes it: the pixels stay landscape)."""
    folder = tmp_path_factory.mktemp("rotation")
    raw = folder / "pattern.rgb"
    np.repeat(_pattern()[None], 3, 0).tofile(raw)
    plain = folder / "plain.mp4"
    _ffmpeg("-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{W}x{H}", "-r", "10", "-i", str(raw),
            "-c:v", "libx264", "-qp", "0", "-pix_fmt", "yuv444p", str(plain))

    def make(degrees):
        if degrees is None:
            return plain
        out = folder / f"rot{degrees}.mp4"
        if not out.exists():
            _ffmpeg("-display_rotation", str(degrees), "-i", str(plain), "-c", "copy", str(out))
        return out

    return make


def _corner(frame, colour) -> str:
    """Which corner of `frame` holds the block of `colour`."""
    h, w = frame.shape[:2]
    corners = {"top-left": frame[:4, :4], "top-right": frame[:4, w - 4:],
               "bottom-left": frame[h - 4:, :4], "bottom-right": frame[h - 4:, w - 4:]}
    near = [name for name, px in corners.items() if np.abs(px.astype(int) - colour).max() < 40]
    assert len(near) == 1, near
    return near[0]


# a player turns the picture counter-clockwise by the flag's angle; -90 and 270 are the same flag
# (a phone held upright writes -90: its sensor's top-left ends up top-right)
CASES = [(None, (H, W), "top-left"), (0, (H, W), "top-left"), (90, (W, H), "bottom-left"),
         (180, (H, W), "bottom-right"), (-90, (W, H), "top-right"), (270, (W, H), "top-right")]


@pytest.mark.parametrize("degrees, shape, red_at", CASES)
def test_frames_come_out_upright(clip, degrees, shape, red_at):
    footage = read_footage(clip(degrees))
    assert len(footage.frames) == 3
    frame = footage.frames[0]
    assert frame.shape == (*shape, 3)
    assert _corner(frame, RED) == red_at
    upright = np.rot90(_pattern(), k=(degrees or 0) // 90)
    assert np.abs(frame.astype(int) - upright).mean() < 2


def test_resampled_and_shrunk_frames_stay_upright(clip):
    footage = read_footage(clip(-90), fps=5, max_side=32)
    assert footage.frames[0].shape == (32, 24, 3)
    assert _corner(footage.frames[0], RED) == "top-right"
    assert _corner(footage.frames[0], BLUE) == "bottom-left"


def test_a_flag_that_is_not_a_quarter_turn_is_refused(clip):
    path = clip(45)
    with pytest.raises(ImavatarError) as err:
        read_footage(path)
    message = str(err.value)
    assert str(path) in message and "45 degrees" in message and "\n" not in message


def test_an_ffmpeg_that_does_not_rotate_is_caught(clip, monkeypatch):
    """Were the flag not applied, the size would stay landscape; that must not pass as upright frames."""
    read_frames = imageio_ffmpeg.read_frames
    monkeypatch.setattr(imageio_ffmpeg, "read_frames",
                        lambda path, input_params=None, **kw: read_frames(path, input_params=["-noautorotate"], **kw))
    with pytest.raises(ImavatarError, match="did not apply the video's -90-degree rotation flag"):
        read_footage(clip(-90))
    assert read_footage(clip(180)).frames[0].shape == (H, W, 3)  # no size to check: not caught, not refused


STREAM = "  Stream #0:0[0x1](und): Video: h264 (High), yuv420p(progressive), 1920x1080, 30 fps\n"


@pytest.mark.parametrize("log, degrees", [
    (STREAM + "    Side data:\n      Display Matrix: rotation of -90.00 degrees\n", -90.0),  # ffmpeg 9
    (STREAM + "    Metadata:\n      rotate          : 90\n"
     "    Side data:\n      displaymatrix: rotation of -90.00 degrees\n", -90.0),  # ffmpeg 4: both, matrix wins
    (STREAM + "    Metadata:\n      rotate          : 270\n", -270.0),  # the tag alone is clockwise
    (STREAM + "    Side data:\n      Display Matrix: rotation of 270.00 degrees\n", 270.0),
    (STREAM, 0.0),
    (STREAM + "  Stream #0:1(und): Video: h264, 640x480\n    Side data:\n"
     "      Display Matrix: rotation of 90.00 degrees\n", 0.0),  # another stream's flag
    ("Input #0, mov, from 'x.mp4':\n  Stream #0:0: Audio: aac\n", 0.0),
])
def test_rotation_is_read_from_the_log(log, degrees):
    assert rotation_degrees(log) == degrees


@pytest.mark.parametrize("degrees, turns", [(0, 0), (90, 1), (-90, 3), (270, 3), (-270, 1), (180, 2),
                                            (-180, 2), (360, 0), (90.4, 1)])
def test_quarter_turns(degrees, turns):
    assert quarter_turns(degrees, "v.mp4") == turns


def test_quarter_turns_refuses_other_angles():
    with pytest.raises(ImavatarError, match=r"^v\.mp4: the video's rotation flag is 30 degrees"):
        quarter_turns(30, "v.mp4")
