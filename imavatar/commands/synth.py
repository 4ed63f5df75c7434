"""`imavatar synth`: render the synthetic train/test benchmark of a morphable head."""
from __future__ import annotations

from ._options import add_config_arguments, config_from_args

HELP = "render a synthetic benchmark (train: speech-like, test: stronger expressions and poses)"
RENAME = {"resolution": "res"}


def defaults():
    """SynthConfig as the command's defaults: a subject with detail (the library's default is none)."""
    from ..data.synth import SynthConfig
    return SynthConfig(detail="full")


def add_arguments(parser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (DIR/train, DIR/test)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--subject", default=None, metavar="builtin:K",
                       help="built-in head K or a head file (default builtin:0)")
    group.add_argument("--flame", default=None, metavar="generic_model.pkl", help="your own FLAME model file")
    add_config_arguments(parser, defaults(), rename=RENAME)
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier synthetic output")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    from ..morphable.subject import resolve_subject
    from ..data.synth import generate

    spec = resolve_subject(args.subject, args.flame)
    cfg = config_from_args(args, defaults())
    paint = None
    if cfg.texture == "photo":  # the face mesh that fits the photo is preprocess's
        from ..preprocess.photo_texture import painter
        paint = painter(cfg.photo, progress=not args.quiet)
    summary = generate(args.out, spec, cfg, overwrite=args.overwrite, progress=not args.quiet, painter=paint)
    print(f"subject {summary['subject']} (detail {summary['detail']}), {cfg.resolution}x{cfg.resolution} px, "
          f"{summary['seconds']:.1f} s")
    if "texture" in summary:
        t = summary["texture"]
        print(f"photo texture from {t['photo']}: landmarks fitted to {t['fit_error_px']:.2f} px of a {t['crop_px']} px "
              f"crop, {100 * t['painted']:.0f}% of the head painted from it -> {summary['out']}/photo_fit.png")
    for name, s in summary["splits"].items():
        print(f"  {name:5s} {s['frames']:5d} frames  -> {s['path']}")
        print(f"        expression norm {s['expression_norm'][0]:.2f}..{s['expression_norm'][1]:.2f}  "
              f"jaw {s['jaw_magnitude'][0]:.3f}..{s['jaw_magnitude'][1]:.3f} rad  "
              f"neck {s['neck_magnitude'][0]:.3f}..{s['neck_magnitude'][1]:.3f} rad")
    return 0
