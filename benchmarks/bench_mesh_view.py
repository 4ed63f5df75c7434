"""Mesh view against the implicit render: PSNR at one state, start-up time and frame rate, before and after.

    python benchmarks/bench_mesh_view.py CKPT [--json out.json] [--image mesh_view.png] [--analyse]

before: the viewer's mesh view until the texture, per-vertex colours under the fixed lights on the
64^3 marching-cubes mesh (--mesh-res 64 --mesh-faces 0 --texture-size 0); texture_on_64_grid: the
baked albedo and normal maps lit by the avatar's learned SH light on that same mesh; after: the
default, the maps on the 128^3 mesh decimated to about as many faces as the 64^3 one has.
psnr_*: the headless mesh view against the headless implicit render at the same state (smile
expr0 = 1.5, jaw 0.2 rad) and camera, 512x512, over the pixels inside both silhouettes
(psnr_*_interior: both silhouettes eroded by 3 px first: what the silhouettes' one-pixel
disagreements cost). start_*: opening the source (checkpoint load, marching cubes, bakes; a fresh
cache first, then the warm cache) plus the GL set-up. fps_*: the mesh view at 1280x720 with all 50
expression coefficients changing every frame (bench_viewer.py's measurement; the variants in
interleaved rounds, the median of ROUNDS), Mesa llvmpipe through headless EGL.
--analyse adds what bounds the PSNR from the texture field itself: the implicit render's colours
against the same render with the albedo read at the canonical condition (what the bake can hold),
from an in-process render at 512x512.
--image writes implicit | before | texture_on_64_grid | after | |after - implicit| x 4 side by side.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIZE = (512, 512)
STATE = {"expr0": 1.5, "jaw_pitch": 0.2}  # the smile and the jaw of the comparison
ERODE = 3  # pixels, for the interior figure
ROUNDS = 5  # of frame-rate measurements


def _state():
    from viewer.params import AvatarState

    s = AvatarState()
    for name, value in STATE.items():
        s.set(name, value)
    return s


def _open(ckpt: str, mesh_resolution: int, mesh_faces: int, texture_size: int):
    from viewer.checkpoint import load_checkpoint_source

    t0 = time.perf_counter()
    source = load_checkpoint_source(ckpt, mesh_resolution, texture_size=texture_size, mesh_faces=mesh_faces)
    return source, time.perf_counter() - t0


def _headless(source, ctx):
    from viewer.headless import HeadlessViewer

    t0 = time.perf_counter()
    viewer = HeadlessViewer(source, SIZE, ctx=ctx, implicit_resolution=max(SIZE))
    return viewer, time.perf_counter() - t0


def _mesh_mask(pixels: np.ndarray) -> np.ndarray:
    from viewer.shading import BACKGROUND

    bg = np.round(np.asarray(BACKGROUND) * 255).astype(np.uint8)
    return np.any(pixels != bg, -1)


def _compare(mesh: np.ndarray, implicit: np.ndarray, implicit_mask: np.ndarray) -> tuple[float, float]:
    from scipy import ndimage

    from imavatar.eval.image_metrics import psnr

    both = _mesh_mask(mesh) & implicit_mask
    inner = ndimage.binary_erosion(_mesh_mask(mesh), iterations=ERODE) & ndimage.binary_erosion(
        implicit_mask, iterations=ERODE)
    a, b = mesh / 255.0, implicit / 255.0
    return psnr(a, b, both), psnr(a, b, inner)


def _albedo_bound(ckpt: str, camera) -> float:
    """PSNR of the implicit render against itself with the albedo at the canonical condition."""
    import torch

    from imavatar.eval.image_metrics import psnr
    from imavatar.render.renderer import render_image
    from imavatar.train.model_io import load_trained_avatar

    torch.set_num_threads(os.cpu_count() or 1)
    avatar = load_trained_avatar(ckpt).avatar
    state = _state()
    cond = avatar.condition(torch.as_tensor(state.expression)[None], torch.as_tensor(state.pose)[None])
    view = camera.view(SIZE)
    wm = torch.as_tensor(view.world_mat, dtype=torch.float32)
    out = render_image(avatar, cond, wm, torch.as_tensor(view.K(), dtype=torch.float32), SIZE[1], SIZE[0],
                       background=(0.0, 0.0, 0.0))
    mask = out["mask"]
    x_c = out["x_c"][mask]
    normal = out["normal"][mask] @ wm[:3, :3]  # camera -> world frame
    frame = torch.zeros(x_c.shape[0], dtype=torch.long)
    with torch.no_grad():
        canonical = avatar.albedo_points(x_c, frame, avatar.canonical_condition()) * avatar.texture.shading(normal)
    rgb = out["rgb"][mask].clamp(0, 1)
    return psnr(canonical.clamp(0, 1).numpy()[None], rgb.numpy()[None])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt", help="a checkpoint of `imavatar train` (e.g. the demo's)")
    p.add_argument("--seconds", type=float, default=5.0, help="per variant's frame rate, all rounds (default 5)")
    p.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    p.add_argument("--image", metavar="PNG", help="write the side-by-side comparison here")
    p.add_argument("--analyse", action="store_true", help="also bound the PSNR by the albedo's condition")
    args = p.parse_args(argv)

    from bench_viewer import mesh_fps

    from imavatar.gl import egl_context
    from viewer.app import limit_torch_threads
    from viewer.camera import OrbitCamera, framing_focal
    from viewer.checkpoint import MESH_FACES, MESH_RESOLUTION, TEXTURE_SIZE
    from viewer.gpu_renderer import implicit_display
    from viewer.params import AvatarState

    limit_torch_threads()  # as the viewer does
    os.environ["IMAVATAR_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench_mesh_view_")  # cold starts, then warm
    ctx = egl_context("bench_mesh_view")
    results: dict = {"texture_size": TEXTURE_SIZE, "mesh_res": MESH_RESOLUTION, "mesh_faces": MESH_FACES,
                     "state": STATE, "size": list(SIZE), "load_average_at_start": os.getloadavg()[0]}
    variants = {"before": (64, 0, 0), "texture_on_64_grid": (64, 0, TEXTURE_SIZE),
                "after": (MESH_RESOLUTION, MESH_FACES, TEXTURE_SIZE)}
    pictures = {}
    rng = np.random.default_rng(0)
    camera = None  # the data's camera framing the first mesh, then the same for every variant

    def all50(s, i):
        s.expression[:] = rng.normal(size=50)

    viewers, sources = {}, []
    try:
        for label, variant in variants.items():
            source, opened = _open(args.ckpt, *variant)
            sources.append(source)
            viewer, set_up = _headless(source, ctx)
            viewers[label] = viewer
            results[f"start_{label}_cold_s"] = opened + set_up
            camera = camera or OrbitCamera(focal=framing_focal(source.mesh().vertices))
            pictures[label] = viewer.render(_state(), camera, "mesh")
            if label == "before":
                implicit = source.render_implicit(_state().expression, _state().pose, camera.view(SIZE))
                pictures["implicit"] = implicit_display(implicit, "rgb")  # what --view implicit shows, 1:1
            results[f"psnr_{label}"], results[f"psnr_{label}_interior"] = _compare(
                pictures[label], pictures["implicit"], implicit.mask)
            results[f"vertices_{label}"], results["renderer"] = viewer.renderer.num_vertices, ctx.info["GL_RENDERER"]
        # frame rates in interleaved rounds (median): other work on the machine hits every variant alike
        rounds = {label: [] for label in viewers}
        for _ in range(ROUNDS):
            for label, viewer in viewers.items():
                rounds[label].append(mesh_fps(viewer.renderer, AvatarState(), camera, (1280, 720),
                                              args.seconds / ROUNDS, all50))
        for label, values in rounds.items():
            results[f"fps_{label}_720p_all_50"] = float(np.median(values))
    finally:
        for source in sources:
            source.close()
    source, opened = _open(args.ckpt, *variants["after"])  # the cache is warm now
    try:
        results["start_after_warm_s"] = opened + _headless(source, ctx)[1]
    finally:
        source.close()
    if args.analyse:
        results["psnr_bound_albedo_condition"] = _albedo_bound(args.ckpt, camera)
    results["load_average_at_end"] = os.getloadavg()[0]  # the machine's other work: timings depend on it

    print(f"mesh view benchmark: {args.ckpt}, mesh {MESH_RESOLUTION}^3 to ~{MESH_FACES} faces, texture "
          f"{TEXTURE_SIZE} px, {results['renderer']}")
    for key, value in results.items():
        if isinstance(value, (float, int)) and not isinstance(value, bool):
            print(f"  {key:32s} {value:.4g}")
    print(f"  {'psnr gain (dB)':32s} {results['psnr_after'] - results['psnr_before']:.4g}")
    if args.image:
        from PIL import Image

        err = np.abs(pictures["after"].astype(int) - pictures["implicit"].astype(int)) * 4
        row = [pictures["implicit"], pictures["before"], pictures["texture_on_64_grid"], pictures["after"],
               np.clip(err, 0, 255).astype(np.uint8)]
        Path(args.image).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(np.concatenate(row, 1)).save(args.image)
        print(f"  wrote {args.image}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({**results, "ckpt": args.ckpt}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_viewer beside this file
    sys.exit(main())
