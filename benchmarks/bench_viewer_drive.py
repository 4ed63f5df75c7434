"""The viewer's window driven live by a video: mesh-view frame rate and capture-to-photon latency.

    python benchmarks/bench_viewer_drive.py [--avatar builtin:0] [--driver builtin:1] [--frames 100]
                                            [--size 1280x720] [--work DIR] [--shot benchmarks/viewer_drive.png]

A synthetic driver (bench_drive.py's `moderate` motion: `imavatar synth --subject DRIVER`, 480 px renders in
640x480 frames, 25 fps) plays into `imavatar-view AVATAR --drive it.mp4` in a real GLFW window under a private
Xvfb server (Mesa llvmpipe: the CPU draws). The video plays at its own rate, like a camera. The window's status
file, read while the driver runs (after its identity's batch fit, before the video ends), gives:

  window_fps   the render loop's rate (mesh view + panel + camera texture), median of the samples; it draws
               when the driver has a new step (or the mouse moves), so it is at most driver_fps
  frame_ms     the loop's own time per frame (update, panel, mesh view, texture upload; not the wait for the
               next step); loop_capacity_fps = 1000 / frame_ms, the rate it could draw at
  driver_fps   steps of the driver thread per second (capture, face mesh, fit, retarget)
  <stage>_ms   the driver thread's per-frame milliseconds (moving averages)
  latency_ms   capture (the frame's due time on the video's clock) to the swap of the first window frame drawn
               with its parameters, mean of the last 120 frames; a camera adds its own exposure and transfer
               (not measured here)

and a screenshot of the whole window halfway through goes to --shot. The face mesh, the fit and the window share
the machine's cores: the figures move with its load (printed).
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

TARGETS = {"window_fps": (">=", 25.0), "latency_ms": ("<=", 50.0)}  # the issue's: capture to photon <= 50 ms mean


def xvfb():
    """A private Xvfb server -> (process, ':N')."""
    from viewer.xvfb import start_xvfb

    proc, display = start_xvfb(1600, 900)
    if display is None:
        proc.kill()
        raise SystemExit("Xvfb did not start")
    return proc, display


def window_samples(args, extra: list[str], display: str, work: Path, sample, seconds: float) -> list[dict]:
    """Run the window with `extra` arguments; sample(status) -> 'keep', 'stop' or None (skip) decides what
    is kept, for at most `seconds` -> the kept status samples."""
    status = work / "status.json"
    status.unlink(missing_ok=True)
    env = {**os.environ, "DISPLAY": display}
    cmd = [sys.executable, "-m", "viewer.app", args.avatar, "--size", args.size, "--status-file", str(status),
           "--out-dir", str(work), *extra]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    samples = []
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end and proc.poll() is None:
            time.sleep(0.1)
            try:
                last = json.loads(status.read_text())
            except (FileNotFoundError, json.JSONDecodeError):
                continue
            verdict = sample(last, env)
            if verdict == "stop":
                break
            if verdict == "keep":
                samples.append(last)
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
    if not samples:
        raise SystemExit(f"the window gave no samples:\n{out.decode(errors='replace')[-2000:]}")
    return samples


def drive_window(args, video: Path, focal: float, display: str, work: Path) -> list[dict]:
    """The window driven until the video has played -> its status samples while driving; a screenshot
    of the whole window halfway."""
    shot = {"taken": False}

    def sample(status, env):
        drive = status["drive"]
        if drive["ended"]:
            return "stop"
        if drive["calibrating"] or drive["shown_index"] is None:
            return None
        if not shot["taken"] and drive["shown_index"] >= args.frames // 2:
            png = subprocess.run(["import", "-window", "root", "png:-"], env=env, capture_output=True, check=True)
            save_window(png.stdout, status["window_size"], Path(args.shot))
            shot["taken"] = True
        return "keep"

    extra = ["--drive", str(video), "--focal", f"{focal}", "--driver-subject", args.driver_subject]
    return window_samples(args, extra, display, work, sample, args.timeout)


def save_window(png: bytes, size, path: Path) -> None:
    """The root window's screenshot, cropped to the viewer's window (at the top left) -> path."""
    from io import BytesIO

    from PIL import Image

    W, H = size
    Image.open(BytesIO(png)).convert("RGB").crop((0, 0, W, H)).save(path)


def summarise(samples: list[dict]) -> dict:
    late = samples[len(samples) // 4:]  # the moving averages have settled
    drive = late[-1]["drive"]
    out = {"window_fps": float(np.median([s["fps"] for s in late])),
           "frame_ms": float(np.median([s["frame_ms"] for s in late])),
           "driver_fps": float(np.median([s["drive"]["fps"] for s in late])),
           "latency_ms": drive["latency_ms"], "latency_samples": drive["latency_samples"]}
    out["loop_capacity_fps"] = 1000.0 / out["frame_ms"]
    out.update({f"{k}_ms": v for k, v in drive["ms"].items()})
    return out


def report(summary: dict, args, load: tuple) -> None:
    print(f"imavatar-view {args.avatar} --drive (a {args.frames}-frame 640x480 25 fps video of {args.driver}), "
          f"window {args.size} under Xvfb, load average before {load[0]:.2f}")
    print(f"{'figure':<16}{'value':>10}  target")
    for k, v in summary.items():
        target = TARGETS.get(k)
        mark = ""
        if target is not None:
            op, t = target
            ok = v >= t if op == ">=" else v <= t
            mark = f"{op} {t:g}  {'met' if ok else 'NOT met'} (ratio {v / t:.2f})"
        print(f"{k:<16}{v:>10.1f}  {mark}" if isinstance(v, float) else f"{k:<16}{v:>10}  {mark}")


def main() -> int:
    from bench_drive import driver_video, synthesise

    from imavatar.data.format import read_sequence

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--avatar", default="builtin:0")
    p.add_argument("--driver", default="builtin:1", help="the synthetic subject in the video")
    p.add_argument("--driver-subject", default="builtin:space", help="the head the driver is fitted with")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--size", default="1280x720")
    p.add_argument("--timeout", type=float, default=300.0)
    p.add_argument("--work", default=None, help="folder for the video (kept: a second run skips the render)")
    p.add_argument("--shot", default=str(ROOT / "benchmarks" / "viewer_drive.png"))
    p.add_argument("--json", default=None)
    args = p.parse_args()
    work = Path(args.work or Path(tempfile.gettempdir()) / "imavatar_bench_viewer_drive")
    work.mkdir(parents=True, exist_ok=True)
    seq = synthesise(args.driver, args.seed, args.frames, "moderate", work / "synth")
    video = work / "driver.mp4"
    if not video.is_file():
        driver_video(seq, video)
    focal = -float(read_sequence(seq, check_images="none").intrinsics[0])
    load = os.getloadavg()
    server, display = xvfb()
    try:
        samples = drive_window(args, video, focal, display, work)
    finally:
        server.terminate()
        server.wait(timeout=10)
    summary = summarise(samples)
    report(summary, args, load)
    print(f"screenshot: {args.shot}")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(summary, load_average=list(load)), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
