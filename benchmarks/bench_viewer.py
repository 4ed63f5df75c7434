"""Viewer speed: mesh view frame rate at 1280x720 while a slider moves, implicit view latency.

    python benchmarks/bench_viewer.py [--src builtin:0] [--seconds 3] [--json out.json]

mesh_fps_720p: the headless Renderer (the same path the window draws) at 1280x720, one
expression slider changing every frame, so every frame re-skins the mesh (Eq. 5 on the
GPU), recomputes normals and draws; GPU work is waited for each frame. The window adds
the widget drawing and the buffer swap on top.
implicit_first_image_s / implicit_full_s: after a slider change (renderer warmed up), time
until the progressive implicit renderer has its first coarse (32 px) image / the full
128 px image (levels 32 -> 64 -> 128 on the long side, 1280x720 aspect). They
are null for a source without an implicit render (the ground-truth head: its
"implicit" slot is a CPU reference raster, timed separately as reference_*).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def mesh_fps(renderer, state, camera, size, seconds: float, change) -> float:
    ctx = renderer.ctx
    frames, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds or frames < 5:
        change(state, frames)
        renderer.render("mesh", state, camera, size)
        ctx.finish()
        frames += 1
    return frames / (time.perf_counter() - start)


def _progressive_latency(source, camera, levels) -> tuple[float, float]:
    from viewer.implicit import ProgressiveImplicit
    from viewer.params import AvatarState

    prog = ProgressiveImplicit(source, levels=levels, idle_delay=0.0)
    try:
        view = camera.view((1280, 720))
        source.render_implicit(np.zeros(50, np.float32), np.zeros(15, np.float32), view.resized((32, 18)))  # warm up
        state = AvatarState()
        state.set("expr0", 1.5)  # the slider change
        t0 = time.perf_counter()
        first = full = None
        while full is None and time.perf_counter() - t0 < 600:
            prog.update(state, view, moving=False)
            res = prog.latest()
            if res is not None and first is None:
                first = time.perf_counter() - t0
            if res is not None and res.level == len(levels) - 1:
                full = time.perf_counter() - t0
            time.sleep(0.002)
        return first, full
    finally:
        prog.close()


def _measure(source, seconds: float) -> tuple[dict, str]:
    from viewer.camera import framing_focal, parse_camera
    from imavatar.gl import egl_context
    from viewer.params import AvatarState
    from viewer.gpu_renderer import Renderer
    from viewer.source import GroundTruthSource

    camera = parse_camera(None, framing_focal(source.mesh().vertices))
    renderer = Renderer(egl_context("bench_viewer"), source, samples=0)
    size = (1280, 720)
    rng = np.random.default_rng(0)

    def one(s, i):  # one slider dragged
        s.set("expr0", float(np.sin(0.1 * i)) * 2)

    def all50(s, i):  # every coefficient active
        s.expression[:] = rng.normal(size=50)

    def still(s, i):  # camera-only redraws
        pass

    state = AvatarState()
    renderer.render("mesh", state, camera, size)
    results = {
        "mesh_fps_720p": mesh_fps(renderer, state, camera, size, seconds, one),
        "mesh_fps_720p_all_50_expressions": mesh_fps(renderer, AvatarState(), camera, size, seconds, all50),
        "mesh_fps_720p_camera_only": mesh_fps(renderer, AvatarState(), camera, size, seconds, still),
        "implicit_first_image_s": None,
        "implicit_full_s": None,
        "vertices": renderer.num_vertices,
        "faces": renderer.num_faces,
        "renderer": renderer.ctx.info["GL_RENDERER"],
    }
    first, full = _progressive_latency(source, camera, levels=(32, 64, 128))
    note = ""
    if isinstance(source, GroundTruthSource):  # its implicit slot is not an implicit render
        results["reference_first_image_s"], results["reference_full_s"] = first, full
        note = "implicit_* need a trained checkpoint; reference_* time the ground-truth CPU raster in the same slot"
    else:
        results["implicit_first_image_s"], results["implicit_full_s"] = first, full
    return results, note


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--src", default="builtin:0", help="avatar source: builtin:K, a head spec or a checkpoint (default builtin:0)")
    p.add_argument("--seconds", type=float, default=3.0, help="per measurement (default 3)")
    p.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    args = p.parse_args(argv)

    from viewer.app import limit_torch_threads
    from viewer.checkpoint import open_source

    limit_torch_threads()  # as the viewer does
    source = open_source(args.src)
    try:
        results, note = _measure(source, args.seconds)
    finally:
        source.close()
    print(f"viewer benchmark: {args.src}, {results['vertices']} vertices, {results['renderer']}")
    for key, value in results.items():
        if key in ("vertices", "faces", "renderer"):
            continue
        text = "null" if value is None else f"{value:.4g}"
        print(f"  {key:36s} {text}")
    if note:
        print(f"  ({note})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({**results, "src": args.src, "note": note}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
