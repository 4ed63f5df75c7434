"""Headless surface: the Renderer on an EGL context, frames read back to PNG/mp4.

  one state          --set ... [--camera y,p,d] --view V --out shot.png
  a script           --script states.json --out DIR    (DIR/00001.png, ...)
  a sequence         --sequence flame_params.json --out DIR | video.mp4
A script is a JSON list of objects; each entry starts from the command line's state
and sets named parameters (expr0, jaw_pitch, ...), optionally "expression" [50],
"pose" [15], "camera" [yaw, pitch, dist] and "view".
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from imavatar.errors import ImavatarError
from imavatar.gl import egl_context

from .camera import OrbitCamera, parse_camera
from .params import AvatarState, apply_sets, state_from_entry
from .gpu_renderer import VIEWS, Renderer, implicit_display, implicit_size, view_layout
from .source import AvatarSource


class HeadlessViewer:
    """Renders (state, camera, view) to pixels exactly as the window shows them."""

    def __init__(self, source: AvatarSource, size: tuple[int, int], samples: int = 0,
                 implicit_resolution: int = 128, implicit_channel: str = "rgb", ctx=None, shader_folder=None):
        self.source, self.size = source, (int(size[0]), int(size[1]))
        self.implicit_resolution, self.implicit_channel = int(implicit_resolution), implicit_channel
        self.ctx = ctx or egl_context("viewer")
        self.renderer = Renderer(self.ctx, source, samples=samples, shader_folder=shader_folder)

    def implicit_picture(self, state: AvatarState, camera: OrbitCamera, view: str) -> np.ndarray | None:
        cells = [vp for what, vp in view_layout(view, self.size) if what == "implicit"]
        if not cells:
            return None
        vp = cells[0][2:]
        if self.source.implicit_label is None:
            raise ImavatarError(f"{self.source.name}: no implicit view for this source (it needs a trained checkpoint); "
                                "use --view mesh or normals")
        cam = camera.view(vp).resized(implicit_size(vp, self.implicit_resolution))
        image = self.source.render_implicit(state.expression, state.pose, cam)
        if image is None:
            raise ImavatarError(f"{self.source.name}: the implicit render returned no image")
        return implicit_display(image, self.implicit_channel)

    def render(self, state: AvatarState, camera: OrbitCamera, view: str = "mesh") -> np.ndarray:
        """-> [H, W, 3] uint8"""
        picture = self.implicit_picture(state, camera, view)
        self.renderer.render(view, state, camera, self.size, picture)
        return self.renderer.read_pixels()


def _script_entries(path: Path) -> list:
    if not path.is_file():
        raise ImavatarError(f"{path}: script not found")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ImavatarError(f"{path}: not valid JSON ({err.msg} at line {err.lineno})") from None
    if isinstance(data, dict) and "states" in data:
        data = data["states"]
    if not isinstance(data, list) or not data or not all(isinstance(e, dict) for e in data):
        raise ImavatarError(f"{path}: expected a non-empty JSON list of objects like {{\"expr0\": 2.5, \"jaw_pitch\": 0.3}}")
    return data


def script_frames(path, base: AvatarState, camera: OrbitCamera, view: str) -> list[tuple[AvatarState, OrbitCamera, str]]:
    path = Path(path)
    frames = []
    for i, entry in enumerate(_script_entries(path)):
        where = f"{path}: state {i}"
        state = state_from_entry(entry, base, where)
        cam = camera
        if "camera" in entry:
            cam_value = entry["camera"]
            text = ",".join(str(v) for v in cam_value) if isinstance(cam_value, list) else str(cam_value)
            try:
                cam = parse_camera(text, camera.focal)
            except ImavatarError as err:
                raise ImavatarError(f"{where}: {err}") from None
        v = entry.get("view", view)
        if v not in VIEWS:
            raise ImavatarError(f"{where}: unknown view '{v}', expected one of {list(VIEWS)}")
        frames.append((state, cam, v))
    return frames


def run_headless(args, source: AvatarSource, base: AvatarState, camera: OrbitCamera, sets) -> int:
    """The headless command line (args from viewer.app)."""
    from .output import Recorder, save_png
    from .sequence import load_sequence

    if args.out is None:
        raise ImavatarError("--headless needs --out (a .png for one state, a folder for --script/--sequence)")
    out = Path(args.out)
    if args.script and args.sequence:
        raise ImavatarError("--script and --sequence are exclusive; pass one")
    if args.script:
        frames = script_frames(args.script, base, camera, args.view)
    elif args.sequence:
        seq = load_sequence(args.sequence)
        frames = [(apply_sets(seq.state(i), sets), camera, args.view) for i in range(len(seq))]
    else:
        frames = None
    viewer = HeadlessViewer(source, args.size, samples=args.samples, implicit_resolution=args.implicit_res,
                            implicit_channel=args.implicit_channel)
    views = {args.view} if frames is None else {v for _, _, v in frames}
    if source.mesh_label and views - {"implicit"}:
        print(f"note: mesh view of {source.name}: {source.mesh_label}")
    if frames is None:
        if out.suffix.lower() != ".png":
            raise ImavatarError(f"--out {out}: one state is written as a .png file")
        save_png(out, viewer.render(base, camera, args.view))
        print(f"wrote {out}")
        return 0
    if out.suffix.lower() == ".png":
        raise ImavatarError(f"--out {out}: a script or sequence writes a folder of PNGs (or an .mp4), not one .png")
    recorder = Recorder(out, fps=args.fps)
    try:
        for state, cam, view in tqdm(frames, desc="rendering", unit="frame"):
            recorder.add(viewer.render(state, cam, view))
    finally:
        recorder.close()
    print(f"wrote {recorder.count} frames to {out}")
    return 0
