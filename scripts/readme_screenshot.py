"""docs/viewer.png: the viewer window on a trained avatar at an extrapolated test frame, beside the ground truth.

    .venv/bin/python scripts/readme_screenshot.py [demo_out/run/ckpt.pt] [demo_out/data] [--frame K]

Starts a private Xvfb, opens `imavatar-view CKPT --view side` with every slider set to test frame K's
parameters (expression and pose round-trip exactly through the sliders), waits until its status file
says the implicit view is rendered, screenshots the whole window (panel included) with ImageMagick's
`import`, and puts the subject's ground-truth image and normals of that frame beside it. Needs Xvfb and
imagemagick (scripts/setup.sh installs both).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

SIZE = (1280, 720)
AXES = ("pitch", "yaw", "roll")
JOINTS = ("head", "neck", "jaw", "eye_l", "eye_r")


def slider_sets(frame: dict) -> list[str]:
    expr = [f"expr{k}={v:.6f}" for k, v in enumerate(frame["expression"])]
    pose = [f"{j}_{a}={frame['pose'][3 * i + n]:.6f}" for i, j in enumerate(JOINTS) for n, a in enumerate(AXES)]
    return [arg for s in expr + pose for arg in ("--set", s)]


def start_xvfb() -> tuple[subprocess.Popen, str]:
    """A private Xvfb server the size of the window plus its title bar."""
    from viewer.xvfb import start_xvfb as private_xvfb

    proc, display = private_xvfb(SIZE[0], SIZE[1] + 80)
    if display is None:
        proc.kill()
        raise SystemExit("Xvfb did not start")
    return proc, display


def wait_until_ready(viewer: subprocess.Popen, status: Path, timeout_s: float) -> None:
    """Until the viewer's status file says the implicit view is rendered at full size and ten more
    frames were drawn (a fixed sleep captured a black window on a loaded machine)."""
    end, ready_frame, last = time.monotonic() + timeout_s, None, {}
    while time.monotonic() < end:
        if viewer.poll() is not None:
            raise SystemExit(f"the viewer exited early (code {viewer.returncode})")
        try:
            last = json.loads(status.read_text())
        except (FileNotFoundError, json.JSONDecodeError):  # not written yet, or mid-replace
            pass
        if str(last.get("implicit", "")).startswith("ready"):
            ready_frame = last["frame"] if ready_frame is None else ready_frame
            if last["frame"] >= ready_frame + 10:
                return
        time.sleep(0.2)
    raise SystemExit(f"the viewer's implicit view was not ready within {timeout_s:g} s "
                     f"(last status: {last.get('implicit', 'none')})")


def window_shot(ckpt: str, frame: dict, timeout_s: float) -> Image.Image:
    xvfb, display = start_xvfb()
    env = dict(os.environ, DISPLAY=display)
    with tempfile.TemporaryDirectory() as tmp:
        status = Path(tmp) / "status.json"
        viewer = subprocess.Popen([sys.executable, "-m", "viewer", ckpt, "--view", "side",
                                   "--size", f"{SIZE[0]}x{SIZE[1]}", "--status-file", str(status),
                                   *slider_sets(frame)], env=env)
        try:
            wait_until_ready(viewer, status, timeout_s)  # mesh extraction, the render process, the progressive view
            path = Path(tmp) / "window.png"
            subprocess.run(["import", "-display", display, "-window", "root", str(path)], check=True)
            return Image.open(path).convert("RGB").crop((0, 0, SIZE[0], SIZE[1]))
        finally:
            viewer.terminate()
            viewer.wait(timeout=30)
            xvfb.terminate()


def ground_truth_column(seq: Path, k: int, height: int) -> Image.Image:
    side = height // 2
    col = Image.new("RGB", (side, height), (255, 255, 255))
    for row, folder in enumerate(("image", "normal")):
        im = Image.open(seq / folder / f"{k}.png").convert("RGB").resize((side, side), Image.LANCZOS)
        col.paste(im, (0, row * side))
    draw = ImageDraw.Draw(col)
    draw.text((8, 6), "ground truth (test frame)", fill=(20, 20, 20))
    draw.text((8, side + 6), "ground-truth normals", fill=(230, 230, 230))
    return col


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", nargs="?", default="demo_out/run/ckpt.pt")
    p.add_argument("data", nargs="?", default="demo_out/data")
    p.add_argument("--frame", type=int, help="test frame (1-indexed; default: the strongest expression)")
    p.add_argument("--wait", type=float, default=600.0,
                   help="at most this many seconds for the viewer's implicit view to be ready")
    p.add_argument("--out", default="docs/viewer.png")
    args = p.parse_args()
    seq = Path(args.data) / "test"
    frames = json.loads((seq / "flame_params.json").read_text())["frames"]
    k = args.frame or 1 + int(np.argmax([np.linalg.norm(f["expression"]) for f in frames]))
    shot = window_shot(args.checkpoint, frames[k - 1], args.wait)
    gt = ground_truth_column(seq, k, shot.height)
    out = Image.new("RGB", (shot.width + gt.width, shot.height), (255, 255, 255))
    out.paste(shot, (0, 0))
    out.paste(gt, (shot.width, 0))
    out.save(args.out)
    print(f"wrote {args.out} (test frame {k})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
