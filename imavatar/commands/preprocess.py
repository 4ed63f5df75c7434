"""`imavatar preprocess`: turn a video of a person (or a folder of frames) into a training dataset."""
from __future__ import annotations

import os

from ._options import add_config_arguments, config_from_args

OPTIONS = ("fps", "resolution", "test_from", "max_frames", "preview", "dense", "tracking.iters")  # PreprocessConfig's flags
HELP = "make a training dataset from your own video: crop, masks, landmarks, head tracking"


def add_arguments(parser) -> None:
    parser.add_argument("input", metavar="VIDEO_OR_IMAGE_DIR", help="video file or folder of images")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="dataset folder (DIR/train, DIR/test, DIR/preview.png or .mp4)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--subject", default=None, metavar="builtin:K",
                       help="builtin:space (default): the built-in identity space, its shape fitted to the video; "
                            "builtin:K: the fixed built-in person K, no identity fitted")
    group.add_argument("--flame", default=None, metavar="generic_model.pkl",
                       help="your own FLAME model file: its shape is fitted to the video (train with the same --flame)")
    parser.add_argument("--shape-dims", type=int, default=None, metavar="N",
                        help="shape components fitted: FLAME's 0..300 (default 100), the built-in space's 0..30 "
                             "(default all); 0 keeps the mean shape")
    add_config_arguments(parser, defaults(), rename={"resolution": "res"}, only=OPTIONS)
    cam = parser.add_mutually_exclusive_group()
    cam.add_argument("--focal", type=float, default=None, help="focal length / crop size (default 2.4)")
    cam.add_argument("--intrinsics", default=None, metavar="fx,fy,cx,cy",
                     help="camera of the crop as fractions of its size")
    parser.add_argument("--mediapipe-python", default=None, metavar="PATH",
                        help="interpreter with mediapipe==0.10.21 (default: this one or .venv-preprocess)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier output of this command")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def defaults():
    from ..preprocess.pipeline import PreprocessConfig
    return PreprocessConfig()


def _intrinsics(text: str):
    from ..errors import ImavatarError

    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 4:
        raise ImavatarError(f"--intrinsics: expected four numbers fx,fy,cx,cy (fractions of the crop size), got '{text}'")
    return values


def run(args) -> int:
    from ..errors import ImavatarError
    from ..morphable.builtin.shape_space import FIT_PRIOR, builtin_shape_space
    from ..morphable.flame import load_flame_shape_space
    from ..morphable.subject import SPACE_SUBJECT, resolve_subject
    from ..preprocess.pipeline import DEFAULT_FOCAL, preprocess

    cfg = config_from_args(args, defaults())
    cfg.focal, cfg.intrinsics = args.focal or DEFAULT_FOCAL, _intrinsics(args.intrinsics) if args.intrinsics else None
    shape_dirs = None
    subject = args.subject or SPACE_SUBJECT
    if args.flame:
        spec, shape_dirs = load_flame_shape_space(args.flame, 100 if args.shape_dims is None else args.shape_dims)
        subject = f"flame:{os.path.abspath(args.flame)}"  # absolute, so `imavatar train` finds it from anywhere
    elif subject == SPACE_SUBJECT:
        space = builtin_shape_space()
        dims = space.n_shape if args.shape_dims is None else args.shape_dims
        if not 0 <= dims <= space.n_shape:
            raise ImavatarError(f"--shape-dims: the built-in space has {space.n_shape} components, got {dims}")
        spec, shape_dirs = space.head, space.shape_dirs[:, :dims]
        cfg.tracking.shape_prior = FIT_PRIOR
    else:
        if args.shape_dims is not None:
            raise ImavatarError(f"--shape-dims: {subject} is a fixed person; only {SPACE_SUBJECT} (the default) "
                                "and a FLAME model (--flame) have a shape space to fit")
        spec = resolve_subject(subject, None)
    s = preprocess(args.input, args.out, spec, cfg, mediapipe_python=args.mediapipe_python,
                   overwrite=args.overwrite, progress=not args.quiet, subject=subject, shape_dirs=shape_dirs)
    print(f"{s['kept']} of {s['frames']} frames have a face ({s['second_pass']} landmarked on the crop, "
          f"{s['searched']} found by the small-face search); {s['seconds']:.1f} s")
    print(f"  fit: landmark reprojection error mean {s['fit_error_px']:.2f} px, 95th percentile "
          f"{s['fit_error_px_p95']:.2f} px, max {s['fit_error_px_max']:.2f} px "
          f"(per-frame RMS, {cfg.resolution} px crops)")
    print(f"  shape: {s['shape_note']}")
    if s["dropped"]:
        shown = ", ".join(str(i) for i in s["dropped"][:20]) + (" ..." if len(s["dropped"]) > 20 else "")
        print(f"  dropped {len(s['dropped'])} frame(s) without a face: {shown}")
    else:
        print("  dropped frames: none")
    for name, sp in s["splits"].items():
        print(f"  {name:5s} {sp['frames']:5d} frames ({sp['seconds'][0]:.2f}..{sp['seconds'][1]:.2f} s) -> {sp['path']}")
    for path in s["previews"]:
        print(f"  preview: {path}")
    if args.flame:
        print(f"  train with: imavatar train --data {args.out} --out RUN --minutes 20 --flame {args.flame}  "
              "(applies the fitted shape_params)")
    elif subject == SPACE_SUBJECT:
        print(f"  fitted head: imavatar head --data {args.out} --out head.ply; train with: imavatar train --data "
              f"{args.out} --out RUN --minutes 20  (the dataset records {SPACE_SUBJECT} and its shape_params)")
    return 0
