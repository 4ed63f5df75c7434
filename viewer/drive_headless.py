"""`imavatar-view CKPT --headless --drive VIDEO --out DIR|video.mp4 [--script states.json] [--drive-record DIR]`:
every frame of a video file, in order, drives the avatar, and each driven state is rendered as the window
would show it. The same driver as the window's (viewer/drive_thread.py), stepped in this thread: the
result does not depend on timing. Script entry k (the last one for later frames) sets the camera, the
view and named parameters on top of frame k's driven state; --set values apply to every frame.
"""
from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from imavatar.errors import ImavatarError

from .camera import OrbitCamera
from .drive_thread import DriveSession, drive_steps
from .headless import HeadlessViewer, _script_entries, script_frames
from .params import AvatarState, apply_sets, state_from_entry
from .source import AvatarSource


def driven_state(step, sets, entry: dict | None, where: str) -> AvatarState:
    """A driver step's expression and pose, then --set values, then a script entry's named values."""
    state = apply_sets(AvatarState(step.expression, step.pose), sets)
    return state if entry is None else state_from_entry(entry, state, where)


def run_drive_headless(args, source: AvatarSource, camera: OrbitCamera, sets, session: DriveSession) -> int:
    """The headless command line with --drive (args from viewer.app; `session` opened, not started: this
    thread steps it). The caller closes the session."""
    from .output import Recorder

    if args.out is None or Path(args.out).suffix.lower() == ".png":
        raise ImavatarError("--headless --drive needs --out DIR (one PNG per video frame) or --out video.mp4")
    out = Path(args.out)
    entries, views = [None], [(camera, args.view)]
    if args.script:  # validated as a script of its own first: cameras and views
        views = [(cam, view) for _, cam, view in script_frames(args.script, AvatarState(), camera, args.view)]
        entries = _script_entries(Path(args.script))
    if args.drive_record:
        session.start_recording(Path(args.drive_record))
    viewer = HeadlessViewer(source, args.size, samples=args.samples, implicit_resolution=args.implicit_res,
                            implicit_channel=args.implicit_channel)
    recorder = Recorder(out, fps=session.frames.fps)
    try:
        bar = tqdm(drive_steps(session.frames, session.driver), total=session.frames.frame_count,
                   desc="driving", unit="frame")
        for k, (step, cap) in enumerate(bar):
            session.publish(step, cap)
            i = min(k, len(entries) - 1)
            state = driven_state(step, sets, entries[i], f"{args.script}: state {i}")
            recorder.add(viewer.render(state, *views[i]))
    finally:
        recorder.close()
    if recorder.count == 0:
        raise ImavatarError(f"--drive {session.frames.name}: the video has no frames")
    paths = session.stop_recording()
    print(f"wrote {recorder.count} frames to {out} (driver {session.fps:.1f} fps)")
    for p in paths:
        print(f"  {p}")
    return 0
