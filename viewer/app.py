"""`imavatar-view`: command line of the viewer (window by default, --headless for scripts)."""
from __future__ import annotations

import argparse
import sys

from imavatar.errors import ImavatarError

DESCRIPTION = """View and drive a head avatar: a checkpoint from `imavatar train`, or the ground-truth
morphable head itself (builtin:K, a FLAME model with --flame, or a head spec .npz).
Parameter names for --set: {names}
(radians, axis-angle components about x/y/z). --camera yaw,pitch,dist is in degrees, degrees, units."""


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT like 512x512, got '{text}'") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"width and height must be positive, got '{text}'")
    return w, h


def build_parser() -> argparse.ArgumentParser:
    from imavatar.commands._options import add_trust_option
    from imavatar.morphable.named import NAMES_SUMMARY

    from .checkpoint import MESH_FACES, MESH_RESOLUTION, TEXTURE_SIZE
    from .drive_options import add_drive_arguments
    from .gpu_renderer import IMPLICIT_CHANNELS, VIEWS

    p = argparse.ArgumentParser(prog="imavatar-view", description=DESCRIPTION.format(names=NAMES_SUMMARY),
                                formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)
    p.add_argument("src", nargs="?", default=None,
                   help="checkpoint path, builtin:K, FLAME .pkl/.npz or head spec .npz (default builtin:0)")
    p.add_argument("--flame", metavar="PKL", help="view the ground-truth head of this FLAME model")
    p.add_argument("--headless", action="store_true", help="render to files without a window (EGL)")
    p.add_argument("--view", choices=VIEWS, default="mesh",
                   help="what to show (default mesh): the lit mesh, the implicit render, the mesh's normals or "
                        "its albedo unlit, or implicit and mesh side by side")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="set a slider (repeatable)")
    p.add_argument("--camera", metavar="YAW,PITCH,DIST", help="orbit camera (default 0,0,4: the data's camera)")
    p.add_argument("--size", type=_size, default=None, metavar="WxH",
                   help="image size (headless default 512x512) or window size (default 1280x720)")
    p.add_argument("--out", help="headless: output .png (one state), or folder / .mp4 (--script, --sequence)")
    p.add_argument("--script", metavar="JSON", help="headless: render a list of slider states")
    p.add_argument("--sequence", metavar="JSON", help="a flame_params.json (or its folder) to play / render")
    p.add_argument("--distribution", metavar="JSON",
                   help="a flame_params.json whose frames give the slider histograms (when the source has none)")
    p.add_argument("--fps", type=float, default=25.0, help="sequence playback and recording rate (default 25)")
    p.add_argument("--samples", type=int, default=0, help="multisampling of the mesh view (default 0, off)")
    p.add_argument("--implicit-res", type=int, default=128,
                   help="longer side of the implicit view: headless renders, and the window's first full level, "
                        "after which it refines on to the view's size while the input is still (default 128)")
    p.add_argument("--implicit-max", type=int, default=0, metavar="PX",
                   help="window: the longest side the implicit view refines to (default 0: the view's size)")
    p.add_argument("--mesh-res", type=int, default=MESH_RESOLUTION,
                   help=f"checkpoints: marching-cubes grid of the viewer's mesh (default {MESH_RESOLUTION})")
    p.add_argument("--mesh-faces", type=int, default=MESH_FACES, metavar="N",
                   help=f"checkpoints: the mesh is decimated to about N faces, more where the surface curves "
                        f"(default {MESH_FACES}; 0: every face of the marching cubes)")
    p.add_argument("--texture-size", type=int, default=None, metavar="PX",
                   help=f"checkpoints: albedo and normal maps of the mesh view, baked from the implicit surface "
                        f"once per checkpoint and cached (default: 8 texels a grid cell of --mesh-res, at most "
                        f"{TEXTURE_SIZE}; 0: per-vertex colours)")
    p.add_argument("--implicit-channel", choices=IMPLICIT_CHANNELS, default="rgb", help="implicit view shows rgb or normals")
    p.add_argument("--out-dir", default=".", help="window: folder for screenshots, recordings and exported meshes")
    add_trust_option(p)
    add_drive_arguments(p)
    p.add_argument("--status-file", help=argparse.SUPPRESS)  # window: JSON of widget values and rects (tests)
    return p


def _check_numbers(args) -> None:
    if args.samples < 0 or args.samples > 16:
        raise ImavatarError(f"--samples: expected 0..16, got {args.samples}")
    if args.implicit_res < 8 or args.implicit_res > 2048:
        raise ImavatarError(f"--implicit-res: expected 8..2048, got {args.implicit_res}")
    if args.implicit_max != 0 and (args.implicit_max < 8 or args.implicit_max > 8192):
        raise ImavatarError(f"--implicit-max: expected 0 (the view's size) or 8..8192, got {args.implicit_max}")
    if args.texture_size != 0 and (args.texture_size < 64 or args.texture_size > 8192):
        raise ImavatarError(f"--texture-size: expected 0 (per-vertex colours) or 64..8192, got {args.texture_size}")
    if args.mesh_faces != 0 and args.mesh_faces < 100:
        raise ImavatarError(f"--mesh-faces: expected 0 (no decimation) or at least 100, got {args.mesh_faces}")
    if args.mesh_res < 16 or args.mesh_res > 512:
        raise ImavatarError(f"--mesh-res: expected 16..512, got {args.mesh_res}")
    if not args.fps > 0:
        raise ImavatarError(f"--fps: expected a positive rate, got {args.fps}")


def limit_torch_threads() -> None:
    """The viewer's own torch work is tiny (bone transforms of a 5-joint proxy, the reference
    raster); a thread pool only adds latency there (12 ms instead of 1 ms per state on a busy
    2-core machine). Heavy implicit renders run in their own process with their own setting."""
    import torch

    torch.set_num_threads(1)


def run(args) -> int:
    from .camera import framing_focal, parse_camera
    from .distribution import distribution_from_sequence
    from .params import AvatarState, apply_sets, parse_sets
    from .checkpoint import default_texture_size, open_source

    if args.texture_size is None:  # a coarse mesh gains nothing from a fine texture, and its bake is the slow part
        args.texture_size = default_texture_size(args.mesh_res)
    _check_numbers(args)
    limit_torch_threads()
    sets = parse_sets(args.set)  # before loading anything: a typo fails fast
    camera = parse_camera(args.camera)
    drive = _open_drive(args)  # a missing camera or face mesh fails before the avatar loads
    try:
        source = open_source(args.src, args.flame, args.mesh_res, trust=args.trust_checkpoint,
                             texture_size=args.texture_size, mesh_faces=args.mesh_faces)
    except BaseException:
        if drive is not None:
            drive.close()
        raise
    try:
        camera.focal = framing_focal(source.mesh().vertices)
        base = apply_sets(AvatarState(), sets)
        distribution = distribution_from_sequence(args.distribution) if args.distribution else source.training_distribution()
        if args.headless and drive is not None:
            from .drive_headless import run_drive_headless

            args.size = args.size or (512, 512)
            return run_drive_headless(args, source, camera, sets, drive)
        if args.headless:
            from .headless import run_headless

            args.size = args.size or (512, 512)
            return run_headless(args, source, base, camera, sets)
        from .window import run_window

        args.size = args.size or (1280, 720)
        return run_window(args, source, base, camera, distribution, drive)
    finally:
        source.close()
        if drive is not None:
            drive.close()  # the thread and the mediapipe process end with the viewer, Ctrl-C included


def _open_drive(args):
    """--drive SOURCE -> None, or opened, not started: for --headless a DriveSession stepped in this thread
    (every frame in order), for the window a DriveProcess (the driver never waits for the render loop)."""
    from .drive_options import drive_options

    options = drive_options(args)
    if options is None:
        return None
    if args.headless:
        from .drive_thread import open_drive

        return open_drive(options, args.src)
    from .drive_process import DriveProcess

    return DriveProcess(options, args.src)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(run(args) or 0)
    except ImavatarError as err:
        print(f"imavatar-view: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("imavatar-view: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
