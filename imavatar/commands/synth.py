"""`imavatar synth`: render the synthetic train/test benchmark of a morphable head."""
from __future__ import annotations

HELP = "render a synthetic benchmark (train: speech-like, test: stronger expressions and poses)"


def add_arguments(parser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (DIR/train, DIR/test)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--subject", default=None, metavar="builtin:K",
                       help="built-in head K or a head file (default builtin:0)")
    group.add_argument("--flame", default=None, metavar="generic_model.pkl", help="your own FLAME model file")
    parser.add_argument("--res", type=int, default=128, help="image size in pixels (square)")
    parser.add_argument("--train-frames", type=int, default=300)
    parser.add_argument("--test-frames", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--supersample", type=int, default=3, help="odd number of samples per pixel side")
    parser.add_argument("--train-expr-norm", type=float, default=None,
                        help="largest expression norm in training (test: 2-4x this)")
    parser.add_argument("--detail", default="full", choices=["full", "none"],
                        help="full: the subject has identity, skin relief and hair the head lacks (the data still "
                             "names the head as its subject); none: render the head itself (default full)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier synthetic output")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    from ..morphable.subject import resolve_subject
    from ..data.synth import SynthConfig, generate
    from ..data.trajectory import MotionConfig

    spec = resolve_subject(args.subject, args.flame)
    motion = MotionConfig() if args.train_expr_norm is None else MotionConfig(train_expr_norm=args.train_expr_norm)
    cfg = SynthConfig(resolution=args.res, train_frames=args.train_frames, test_frames=args.test_frames,
                      seed=args.seed, supersample=args.supersample, motion=motion,
                      detail=args.detail)
    summary = generate(args.out, spec, cfg, overwrite=args.overwrite, progress=not args.quiet)
    print(f"subject {summary['subject']} (detail {summary['detail']}), {args.res}x{args.res} px, "
          f"{summary['seconds']:.1f} s")
    for name, s in summary["splits"].items():
        print(f"  {name:5s} {s['frames']:5d} frames  -> {s['path']}")
        print(f"        expression norm {s['expression_norm'][0]:.2f}..{s['expression_norm'][1]:.2f}  "
              f"jaw {s['jaw_magnitude'][0]:.3f}..{s['jaw_magnitude'][1]:.3f} rad  "
              f"neck {s['neck_magnitude'][0]:.3f}..{s['neck_magnitude'][1]:.3f} rad")
    return 0
