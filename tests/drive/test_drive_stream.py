"""The streaming face mesh: one worker for many frames, and it never outlives its caller (closed, killed
or interrupted); frames from a source that keeps only the newest."""
import importlib.util
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from drive_helpers import MEDIAPIPE, gone, needs_mediapipe
from imavatar.drive.sources import LatestSlot
from imavatar.drive.stream import FaceMeshStream
from imavatar.errors import ImavatarError

ROOT = Path(__file__).resolve().parents[2]


@needs_mediapipe
def test_one_worker_tracks_frames_and_closes(rendered):
    _, _, frames = rendered
    with FaceMeshStream(MEDIAPIPE) as mesh:
        pid = mesh.pid
        hits = [mesh.detect(f) for f in frames[:4]]
        assert all(h.found for h in hits) and mesh.frames == 4
        x, y = hits[0].points[:468, 0], hits[0].points[:468, 1]
        assert 32 < x.min() < x.max() < 224 and 0 < y.min() < y.max() < 192  # on the head, in frame pixels
        mask = mesh.segment_last()
        assert mask.shape == (192, 256) and mask[96, 128] > 127 and mask[5, 5] < 127
        empty = mesh.detect(np.full((192, 256, 3), 255, np.uint8))
        assert not empty.found and not empty.points.any()
    assert gone(pid, 5.0)
    with pytest.raises(ImavatarError, match="closed"):
        mesh.detect(frames[0])


HOLDER = ("import sys, time; sys.path.insert(0, {root!r}); from imavatar.drive.stream import FaceMeshStream; "
          "m = FaceMeshStream({python!r}); print(m.pid, flush=True); time.sleep(60)")


@needs_mediapipe
def test_the_worker_ends_with_its_caller_killed_or_interrupted():
    code = HOLDER.format(root=str(ROOT), python=MEDIAPIPE)
    killed, interrupted = (subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                                            stderr=subprocess.DEVNULL, start_new_session=True) for _ in range(2))
    workers = [int(p.stdout.readline()) for p in (killed, interrupted)]
    os.kill(killed.pid, signal.SIGKILL)  # no clean-up code runs: the closed pipe alone ends the worker
    os.killpg(interrupted.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
    # a loaded machine (the suite's other worker training) can take seconds to tear an interpreter down; the holder
    # sleeps 60 s, so 30 s still tells an ended process from one that ignored the signal
    assert killed.wait(30) == -signal.SIGKILL and interrupted.wait(30) != 0
    assert gone(workers[0], 5.0) and gone(workers[1], 5.0)


@pytest.mark.skipif(importlib.util.find_spec("mediapipe") is not None, reason="this interpreter has mediapipe")
def test_an_interpreter_without_mediapipe_gives_one_line(tmp_path):
    with pytest.raises(ImavatarError) as err:
        FaceMeshStream(sys.executable)
    assert "cannot import mediapipe" in str(err.value) and "setup_preprocess.sh" in str(err.value)
    assert "\n" not in str(err.value)
    with pytest.raises(ImavatarError, match="file not found"):
        FaceMeshStream(str(tmp_path / "python"))


def test_the_newest_frame_wins_and_stale_ones_are_dropped():
    slot = LatestSlot()
    for i in range(5):
        slot.put(i)  # a camera faster than its reader
    assert slot.take(0.1) == 4 and slot.dropped == 4
    assert slot.take(0.05) is None  # nothing new yet
    got = []
    reader = threading.Thread(target=lambda: got.append(slot.take(5.0)))
    reader.start()
    slot.put("fresh")
    reader.join(5.0)
    assert got == ["fresh"]
    slot.close()
    assert slot.take(1.0) is None and slot.closed


@pytest.mark.parametrize("what", ["a file", "a folder"])
def test_a_camera_that_cannot_be_opened_is_one_line(tmp_path, what):
    """A device node that exists but will not stream (busy with another program, or not a camera): ffmpeg's
    refusal becomes one line naming the camera, without waiting for frames."""
    import time

    from imavatar.drive.sources import WebcamSource

    device = tmp_path / "video3"
    device.write_bytes(b"") if what == "a file" else device.mkdir()
    t0 = time.monotonic()
    with pytest.raises(ImavatarError) as err:
        WebcamSource(3, device=str(device))
    message = str(err.value)
    assert message.startswith("webcam:3: cannot open") and str(device) in message and "\n" not in message
    assert time.monotonic() - t0 < 20
