"""`imavatar drive` headless on a short rendered video of a known head, and a camera that is not there."""
import importlib.util
import json
import sys

import numpy as np
import pytest

from drive_helpers import MEDIAPIPE, needs_mediapipe
from imavatar.cli import main
from imavatar.data.format import read_parameters, read_sequence
from imavatar.data.locate import open_split
from imavatar.preprocess.dense import dense_table


@needs_mediapipe
def test_drive_a_rendered_video(rendered, tmp_path, capsys):
    seq, video, frames = rendered
    truth = read_sequence(seq, check_images="none")
    fx = -float(truth.intrinsics[0])  # the render's camera: fx / S, S the frame's shorter side (192)
    out = tmp_path / "drive"
    rc = main(["drive", "builtin:0", "--source", str(video), "--out", str(out), "--driver-subject", "builtin:0",
               "--identity-frames", "4", "--identity-iters", "50", "--focal", f"{fx}", "--mode", "absolute",
               "--no-smooth", "--mediapipe-python", MEDIAPIPE, "--quiet"])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert "12 frames (12 with a face)" in printed
    n = len(frames)
    fitted = read_sequence(out, check_images="header")  # image/ and mask/ too: `imavatar render --data` replays it
    assert len(fitted) == n and fitted.resolution == (192, 256) and "drive" in fitted.extra
    assert fitted.extra["drive"]["dense_points"] == len(dense_table().point)  # the built-in head: the second pass
    assert len(open_split(out, "test")) == n
    expression, pose = read_parameters(out / "retargeted.json")  # what `imavatar-view --sequence` plays
    assert expression.shape == (n, 50) and np.abs(pose[:, :3]).max() == 0
    timing = json.loads((out / "timing.json").read_text())
    assert len(timing["frames"]) == n and timing["summary"]["frames_timed"] == n - 4
    assert all(r["fit_ms"] > 0 and r["render_ms"] > 0 for r in timing["frames"][4:])
    assert timing["summary"]["capture_to_output_ms"]["mean"] > 0 and timing["summary"]["fps"] > 0
    assert (out / "driven.mp4").stat().st_size > 1000 and not (out / "partial.driven.mp4").exists()
    # the driver's fit against the truth, loosely: the face mesh on a synthetic head is only so good
    got = np.stack([f.pose for f in fitted.frames])
    want = np.stack([f.pose for f in truth.frames])
    assert np.abs(got[:, 3:6] - want[:, 3:6]).mean() < 0.05  # neck, radians
    assert np.abs(got[:, 6] - want[:, 6]).mean() < 0.12  # jaw opening
    assert all(f.extra["face_found"] for f in fitted.frames)


def test_a_missing_camera_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "drive"
    assert main(["drive", "builtin:0", "--source", "webcam:57", "--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    assert len(err) == 1 and "webcam:57" in err[0] and "/dev/video57" in err[0]
    assert not out.exists()


@pytest.mark.skipif(importlib.util.find_spec("mediapipe") is not None, reason="this interpreter has mediapipe")
def test_no_face_mesh_is_one_line_and_writes_nothing(rendered, tmp_path, capsys):
    out = tmp_path / "drive"
    assert main(["drive", "builtin:0", "--source", str(rendered[1]), "--out", str(out),
                 "--mediapipe-python", sys.executable]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    assert len(err) == 1 and "cannot import mediapipe" in err[0] and "setup_preprocess.sh" in err[0]
    assert not out.exists()
