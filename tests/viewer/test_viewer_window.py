"""A real GLFW window under Xvfb, driven with xdotool.

The viewer runs in a subprocess with DISPLAY set (this process keeps only EGL contexts:
EGL and GLX in one process with a display conflict). It writes its widget rectangles
and values to a status file (--status-file), which tells the test where to click.
"""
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

from viewer.camera import OrbitCamera, framing_focal
from viewer.headless import HeadlessViewer
from viewer.params import AvatarState
from viewer.ui import PANEL_WIDTH

REPO = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.gl,
              pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool") and shutil.which("import")),
                                 reason="needs Xvfb, xdotool and imagemagick's import")]


@pytest.fixture
def display():
    """A private Xvfb server; it picks a free display number and reports it on a pipe."""
    from viewer.xvfb import start_xvfb

    proc, display = start_xvfb(1280, 800)
    try:
        assert display, "Xvfb did not start"
        yield display
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _status(path: Path, until, timeout: float = 60.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            data = json.loads(path.read_text())
            if until(data):
                return data
        except (FileNotFoundError, json.JSONDecodeError):
            pass
        time.sleep(0.1)
    last = json.loads(path.read_text()) if path.exists() else {}
    last = {k: last.get(k) for k in ("frame", "fps", "implicit", "last_screenshot", "view_crc32", "pointer")}
    raise AssertionError(f"viewer status never satisfied the condition; last: {last}")


def _frames_pass(path: Path, n: int = 10) -> None:
    """Wait until the viewer has drawn n more frames (the status file's counter): on a loaded machine a
    fixed sleep can fall within one frame, and a press and release in the same frame is no click."""
    start = json.loads(path.read_text())["frame"]
    _status(path, lambda d: d["frame"] >= start + n, timeout=30.0)


def _hovered(path: Path, name: str) -> dict:
    """Wait until imgui itself reports the pointer over widget `name` (the status's pointer)."""
    return _status(path, lambda d: d["pointer"].get("hovered") == name, timeout=30.0)


def _click(env, wid: str, path: Path, name: str) -> None:
    """A person's click on widget `name`, in step with what the viewer sees rather than with the clock: point at
    it (its rectangle as last drawn), wait until imgui reports it hovered, press, wait until it is active, release.
    On a loaded machine a fixed sleep can put the press before the pointer's move or the release in the press's
    own frame; waiting on the viewer's own report cannot."""
    x0, y0, x1, y1 = json.loads(path.read_text())["rects"][name]
    _xdo(env, "mousemove", "--window", wid, int((x0 + x1) / 2), int((y0 + y1) / 2))
    _hovered(path, name)
    _xdo(env, "mousedown", "1")
    try:
        _status(path, lambda d: d["pointer"].get("active") == name, timeout=30.0)
    finally:
        _xdo(env, "mouseup", "1")


def _screen(env) -> np.ndarray:
    png = subprocess.run(["import", "-window", "root", "png:-"], env=env, capture_output=True, check=True).stdout
    from io import BytesIO

    return np.asarray(Image.open(BytesIO(png)).convert("RGB"))


def _xdo(env, *args):
    subprocess.run(["xdotool", *map(str, args)], env=env, check=True, timeout=10)


def test_window_slider_screenshot_and_headless_parity(display, tmp_path, spec_file, test_source, gl_ctx):
    env = {**os.environ, "DISPLAY": display}
    status = tmp_path / "status.json"
    proc = subprocess.Popen([sys.executable, "-m", "viewer.app", str(spec_file), "--view", "side", "--size", "1000x600",
                             "--implicit-res", "64", "--implicit-max", "64", "--out-dir", str(tmp_path), "--status-file", str(status)],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        first = _status(status, lambda d: "expr0" in d["rects"] and d["implicit"].startswith("ready"))
        wid = subprocess.run(["xdotool", "search", "--sync", "--name", "imavatar-view"], env=env, capture_output=True,
                             text=True, timeout=20).stdout.split()[0]
        before = _screen(env)
        x0, y0, x1, y1 = first["rects"]["expr0"]
        y = (y0 + y1) / 2
        _xdo(env, "mousemove", "--window", wid, int(x0 + 60), int(y))
        _hovered(status, "expr0")
        _xdo(env, "mousedown", "1")
        _status(status, lambda d: d["pointer"].get("active") == "expr0")
        for x in (x0 + 90, x0 + 120, x0 + 150):  # a drag across frames
            _frames_pass(status, 2)
            _xdo(env, "mousemove", "--window", wid, int(x), int(y))
        _frames_pass(status, 2)
        _xdo(env, "mouseup", "1")
        moved = _status(status, lambda d: d["values"]["expr0"] > 1.0 and d["implicit"].startswith("ready")
                        and d["frame"] > first["frame"])
        assert moved["view_crc32"] != first["view_crc32"]
        after = _screen(env)
        H, W = moved["view_size"][1], PANEL_WIDTH + moved["view_size"][0]
        changed = np.any(before[:H, PANEL_WIDTH:W] != after[:H, PANEL_WIDTH:W], -1)
        assert changed.sum() > 100  # the framebuffer on screen changed

        # screenshot button -> PNG of the view, equal to what the window shows
        _click(env, wid, status, "screenshot")
        shot_status = _status(status, lambda d: d["last_screenshot"] is not None)
        shot = np.asarray(Image.open(shot_status["last_screenshot"]).convert("RGB"))
        assert shot.shape == (H, moved["view_size"][0], 3)
        np.testing.assert_array_equal(_screen(env)[:H, PANEL_WIDTH:W], shot)

        # one render path: the headless mode draws the same pixels for the reported state
        state = AvatarState()
        for name, value in shot_status["values"].items():
            state.set(name, value)
        cam = OrbitCamera(*shot_status["camera"], focal=framing_focal(test_source.mesh().vertices))
        headless = HeadlessViewer(test_source, tuple(moved["view_size"]), ctx=gl_ctx, implicit_resolution=64)
        np.testing.assert_array_equal(headless.render(state, cam, "side"), shot)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
        print(out.decode(errors="replace")[-3000:])  # pytest shows it when the test fails
    assert proc.returncode == 0, out.decode(errors="replace")[-2000:]
    assert json.loads(status.read_text())["closed"]
