"""`imavatar-view --drive`: a short rendered video of a known head drives the avatar, headless (every frame
in order) and in a real GLFW window under Xvfb (a background thread; the mediapipe process ends with the
window); a missing camera is one line."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "drive"))  # the drive tests' helpers: mediapipe, a rendered video

from drive_helpers import MEDIAPIPE, gone, needs_mediapipe, rendered_video  # noqa: E402
from imavatar.data.format import read_parameters, read_sequence  # noqa: E402
from viewer.app import main  # noqa: E402
from viewer.drive_panel import MARK_COLOUR, panel_picture  # noqa: E402
from test_viewer_window import display  # noqa: E402,F401  (a private Xvfb server: a fixture)

IDENTITY_FRAMES = 4
WINDOW_FPS = 10  # the window test's copy of the video: slow enough that the status file sees most frames


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """(truth sequence folder, the 25 fps mp4, a 10 fps copy of it (what both paths drive with: the same
    pixels and frame times give the same fits), its frames [N, H, W, 3])."""
    from imavatar.video_writer import write_mp4

    seq, video, frames = rendered_video(tmp_path_factory.mktemp("drive_video"))
    slow = video.with_name("face_slow.mp4")
    write_mp4(slow, frames, fps=WINDOW_FPS)
    return seq, video, slow, frames


def _driver_flags(seq) -> list[str]:
    fx = -float(read_sequence(seq, check_images="none").intrinsics[0])
    return ["--driver-subject", "builtin:0", "--identity-frames", str(IDENTITY_FRAMES), "--identity-iters", "50",
            "--focal", f"{fx}", "--mode", "absolute", "--no-smooth", "--mediapipe-python", MEDIAPIPE]


@pytest.fixture(scope="module")
def headless_drive(video, spec_file, tmp_path_factory):
    """The headless path once: (its output folder, its record folder, stdout)."""
    seq = video[0]
    tmp = tmp_path_factory.mktemp("headless_drive")
    script = tmp / "script.json"
    script.write_text(json.dumps([{}, {"camera": [20, 0, 4]}]))  # frame 1 on: another camera
    rc = main([str(spec_file), "--headless", "--drive", str(video[2]), "--script", str(script), "--size", "96x96",
               "--out", str(tmp / "out"), "--drive-record", str(tmp / "rec"), *_driver_flags(seq)])
    assert rc == 0
    return tmp / "out", tmp / "rec"


@needs_mediapipe
@pytest.mark.gl
def test_headless_drive_renders_every_frame_in_order(video, headless_drive):
    seq, _, _, frames = video
    out, rec = headless_drive
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == len(frames)
    images = np.stack([np.asarray(Image.open(p).convert("RGB")) for p in pngs])
    assert images.shape[1:] == (96, 96, 3) and len({im.tobytes() for im in images}) >= len(frames) - 1
    # the record replays with --sequence and follows the video's truth (neck roll and jaw move across frames)
    expression, pose = read_parameters(rec / "retargeted.json")
    truth = np.stack([f.pose for f in read_sequence(seq, check_images="none").frames])
    assert expression.shape == (len(frames), 50) and np.abs(pose[:, :3]).max() == 0
    assert np.ptp(pose[:, 5]) > 0.05 and np.corrcoef(pose[:, 5], truth[:, 5])[0, 1] > 0.9  # neck roll
    assert np.ptp(pose[:, 6]) > 0.03  # the jaw opens and closes
    timing = json.loads((rec / "timing.json").read_text())
    assert timing["summary"]["frames_timed"] == len(frames) - IDENTITY_FRAMES


@needs_mediapipe
@pytest.mark.gl
@pytest.mark.skipif(not shutil.which("Xvfb"), reason="needs Xvfb")
def test_window_follows_the_driver_and_ends_its_worker(video, headless_drive, spec_file, tmp_path, display):
    seq, _, slow, frames = video
    _, rec = headless_drive
    expected = read_parameters(rec / "retargeted.json")[1]  # [N, 15]: every frame, in order, as headless
    env = {**os.environ, "DISPLAY": display}
    status = tmp_path / "status.json"
    proc = subprocess.Popen([sys.executable, "-m", "viewer.app", str(spec_file), "--drive", str(slow),
                             "--size", "900x600", "--status-file", str(status), *_driver_flags(seq)],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    seen, data = {}, None  # the window's neck and jaw values by the source frame they came from
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and proc.poll() is None:
            try:
                data = json.loads(status.read_text())
            except (FileNotFoundError, json.JSONDecodeError):
                time.sleep(0.02)
                continue
            drive = data["drive"]
            if drive["shown_index"] is not None:
                v = data["values"]
                seen[drive["shown_index"]] = [v["neck_pitch"], v["neck_yaw"], v["neck_roll"], v["jaw_pitch"]]
            if drive["ended"] and drive["shown_index"] == len(frames) - 1:
                break
            time.sleep(0.02)
        assert data is not None, "the viewer wrote no status"
        pid = data["drive"]["worker_pid"]
        assert pid is not None and not gone(pid, 0.0)
        picture_rect = data["rects"].get("drive_pause")
    finally:
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        out, _ = proc.communicate(timeout=60)  # the window, its driver process and the worker, on a loaded machine
    text = out.decode(errors="replace")
    assert proc.returncode == 130, text[-2000:]
    assert gone(pid, 5.0), "the face-mesh worker outlived the window"
    assert picture_rect is not None  # the Drive panel was drawn
    # the avatar took the driver's values, frame by frame: the same as every frame of the headless drive
    assert len(seen) >= 3, seen
    for index, values in seen.items():
        np.testing.assert_allclose(values, expected[index, [3, 4, 5, 6]], atol=1e-4, err_msg=f"frame {index}")
    assert np.ptp([v[2] for v in seen.values()]) > 0.02  # the neck moved in the window
    assert data["drive"]["latency_ms"] is not None and data["drive"]["latency_ms"] > 0


def test_a_missing_camera_is_one_line(capsys):
    assert main(["builtin:0", "--drive", "webcam:57"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    assert len(err) == 1 and "webcam:57" in err[0] and "/dev/video57" in err[0], err


def test_drive_flags_need_drive_and_headless_needs_a_file(capsys):
    assert main(["builtin:0", "--focal", "1.2"]) == 2
    assert main(["builtin:0", "--headless", "--drive", "webcam", "--out", "x"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert "--focal needs --drive" in err[0] and "headless driving takes a video file" in err[1]


def test_panel_picture_marks_the_keypoints():
    image = np.zeros((48, 64, 3), np.uint8)
    image[:, 32:] = 200
    keypoints = np.array([[10.0, 10.0], [40.5, 30.5], [63.9, 47.9], [-5.0, 3.0]])
    out = panel_picture(image, keypoints, width=32)  # half size
    assert out.shape == (24, 32, 3)
    assert (out[:, 16:] == 200).sum() > 0 and (out[:, :16] == 0).sum() > 0  # scaled, not cropped
    for x, y in ((5, 5), (20, 15), (31, 23)):  # the keypoints' half-size pixels are marked, the one outside is not
        assert tuple(out[y, x]) == MARK_COLOUR
    assert (out == MARK_COLOUR).all(-1).sum() == 9 + 9 + 4
    np.testing.assert_array_equal(panel_picture(image, None, 64), image)  # full size, no face: the frame itself
