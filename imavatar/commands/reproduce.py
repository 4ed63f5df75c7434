"""imavatar reproduce: the paper's synthetic comparison (Table 1, Fig. 3, Fig. 4)."""
from __future__ import annotations

import argparse

HELP = "train every method on synthetic subjects with one budget; write the paper's table, plot and grid"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--subjects", default="builtin:0..2", help="builtin:A..B (inclusive) or a comma list")
    parser.add_argument("--minutes-per-run", type=float, help="training budget of every run (minutes)")
    parser.add_argument("--iters-per-run", type=int, help="or a step budget of every run")
    parser.add_argument("--out", required=True, help="output folder (resumable: finished runs are skipped)")
    parser.add_argument("--methods", help="comma list (default: imavatar,imavatar-unsup,cnet,fwdskin,bmorph,dnet,nerface)")
    parser.add_argument("--res", type=int, default=64, help="image resolution of the synthetic subjects")
    parser.add_argument("--train-frames", type=int, default=120, help="training frames per subject")
    parser.add_argument("--test-frames", type=int, default=30, help="test frames per subject")
    parser.add_argument("--eval-frames", type=int, help="evaluate at most this many test frames")
    parser.add_argument("--rays", type=int, help="rays per training step (TrainConfig default otherwise)")
    parser.add_argument("--mesh-resolution", type=int, help="fast-path coarse mesh grid")
    parser.add_argument("--init", choices=("template", "sphere"), help="start of every surface method "
                        "(TrainConfig default otherwise: the template)")
    parser.add_argument("--detail", choices=("full", "none"), default="full",
                        help="the synthetic subjects' geometry beyond the morphable head (see imavatar synth)")
    parser.add_argument("--eval-mesh-res", type=int, default=128, help="marching-cubes grid of the chamfer meshes")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda[:N]")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from imavatar.eval.reproduce import ReproduceConfig, parse_subjects, reproduce
    from imavatar.methods import METHODS
    from imavatar.errors import ImavatarError
    from imavatar.train.model_io import resolve_device

    if args.minutes_per_run is None and args.iters_per_run is None:
        raise ImavatarError("reproduce: give --minutes-per-run T or --iters-per-run N")
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip()) if args.methods else tuple(METHODS)
    overrides = {k: v for k, v in (("rays", args.rays), ("mesh_resolution", args.mesh_resolution), ("init", args.init))
                 if v is not None}
    cfg = ReproduceConfig(subjects=parse_subjects(args.subjects), methods=methods, minutes=args.minutes_per_run,
                          iters=args.iters_per_run, resolution=args.res, train_frames=args.train_frames,
                          test_frames=args.test_frames, eval_frames=args.eval_frames,
                          eval_mesh_resolution=args.eval_mesh_res, detail=args.detail,
                          device=str(resolve_device(args.device)), train_overrides=overrides)
    res = reproduce(args.out, cfg, progress=not args.quiet)
    print(res["table"].read_text())
    print(f"wrote {res['table']}, {res['json']}, {res['plot']}, {res['grid']}")
    return 0
