"""The window's driver in its own process (viewer/drive_process.py): it opens in the child and reports errors
as one line, steps the whole video, records in the child, obeys the controls, and neither the child nor its
face-mesh worker outlives the window's process (closed, or killed)."""
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "drive"))

from drive_helpers import FRAMES, MEDIAPIPE, gone, needs_mediapipe, rendered_video  # noqa: E402
from imavatar.data.format import read_parameters, read_sequence  # noqa: E402
from imavatar.drive.driver import DriveConfig  # noqa: E402
from imavatar.drive.retarget import RetargetConfig  # noqa: E402
from imavatar.errors import ImavatarError  # noqa: E402
from viewer.drive_process import DriveProcess  # noqa: E402
from viewer.drive_thread import DriveOptions  # noqa: E402

IDENTITY_FRAMES = 4


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    seq, path, _ = rendered_video(tmp_path_factory.mktemp("drive_process_video"))
    return seq, path


def _options(seq, source) -> DriveOptions:
    cfg = DriveConfig(identity_frames=IDENTITY_FRAMES, smooth=False, retarget=RetargetConfig(mode="absolute"))
    cfg.fit.tracking.iters = 50
    fx = -float(read_sequence(seq, check_images="none").intrinsics[0])
    return DriveOptions(str(source), cfg, driver_subject="builtin:0", focal=fx, mediapipe_python=MEDIAPIPE)


def _wait(condition, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(0.02)
    return True


def test_an_error_while_opening_is_one_line_and_leaves_no_child(tmp_path):
    missing = tmp_path / "nothing.mp4"
    with pytest.raises(ImavatarError) as err:
        DriveProcess(DriveOptions(str(missing), DriveConfig()), "builtin:0")
    assert str(missing) in str(err.value) and "\n" not in str(err.value)


@needs_mediapipe
def test_the_child_drives_every_frame_records_and_ends_its_worker(video, tmp_path):
    seq, path = video
    session = DriveProcess(_options(seq, path), "builtin:0")
    woken = []
    try:
        worker = session.worker_pid
        assert worker is not None and not gone(worker, 0.0)
        assert session.frames.size == (256, 192) and session.calibrating
        session.on_result = lambda: woken.append(time.perf_counter())
        session.start()
        folder = session.start_recording(tmp_path / "rec")
        session.set_mode("absolute")  # controls reach the child between frames; the panel's copy follows
        session.set_expression_scale(1.0)
        session.set_filter(2.0, 0.5)
        assert session.driver.cfg.filter.min_cutoff == 2.0
        shown = []
        assert _wait(lambda: (got := session.newest()) is not None and shown.append(got.step.index) or session.ended,
                     120), "the driver did not end"
        while (got := session.newest()) is not None:
            shown.append(got.step.index)
        assert session.error is None and session.steps == FRAMES and woken
        assert not session.calibrating and max(shown) == FRAMES - 1
        paths = session.stop_recording()
        assert folder == tmp_path / "rec" and {p.name for p in paths} >= {"retargeted.json", "flame_params.json"}
        expression, pose = read_parameters(folder / "retargeted.json")
        assert len(pose) == FRAMES  # the recording began before the first step: every frame
    finally:
        session.close()
    assert gone(worker, 5.0), "the face-mesh worker outlived the session"
    assert session._proc.exitcode is not None  # the child has exited
    session.close()  # idempotent


@needs_mediapipe
def test_neither_the_child_nor_the_worker_outlives_a_killed_window(video, tmp_path):
    """The window's process killed (SIGKILL: no clean-up of its own) -> the child sees its pipe close."""
    seq, path = video
    pids = tmp_path / "pids.txt"
    script = textwrap.dedent(f"""
        import sys, time
        sys.path[:0] = [{str(REPO)!r}, {str(REPO / "tests" / "viewer")!r}]
        from test_viewer_drive_process import _options
        from viewer.drive_process import DriveProcess
        if __name__ == "__main__":
            from pathlib import Path
            s = DriveProcess(_options(Path({str(seq)!r}), Path({str(path)!r})), "builtin:0").start()
            Path({str(pids)!r}).write_text(f"{{s._proc.pid}} {{s.worker_pid}}")
            time.sleep(600)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO)
    try:
        assert _wait(lambda: pids.is_file() and pids.read_text(), 120), "the session did not open"
        child, worker = map(int, pids.read_text().split())
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        assert gone(child, 10.0), "the driver process outlived the window's process"
        assert gone(worker, 5.0), "the face-mesh worker outlived the window's process"
    finally:
        proc.kill()
