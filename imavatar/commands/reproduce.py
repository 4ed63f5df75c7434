"""imavatar reproduce: the paper's synthetic comparison (Table 1, Fig. 3, Fig. 4)."""
from __future__ import annotations

import argparse

from ._options import GRID_WHY, add_config_arguments, add_deprecated_alias, config_from_args

RENAME = {"minutes": "minutes_per_run", "iters": "iters_per_run", "resolution": "res",
          "eval_mesh_resolution": "eval_mesh_res", "train.tracing.mesh_resolution": "mesh_res"}
HELP = "train every method on synthetic subjects with one budget; write the paper's table, plot and grid"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--subjects", default="builtin:0..2", help="builtin:A..B (inclusive) or a comma list")
    parser.add_argument("--out", required=True, help="output folder (resumable: finished runs are skipped)")
    parser.add_argument("--methods", help="comma list (default: imavatar,imavatar-unsup,cnet,fwdskin,bmorph,dnet,nerface)")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda[:N]")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_config_arguments(parser, defaults(), RENAME, skip=("subjects", "methods", "device", "train.method",
                                                            "train.resolution"))
    add_deprecated_alias(parser, "--mesh-resolution", "--mesh-res", GRID_WHY)


def defaults():
    from imavatar.eval.reproduce import ReproduceConfig
    return ReproduceConfig(subjects=[], minutes=None)  # the command asks for a budget


def run(args) -> int:
    from dataclasses import replace

    from imavatar.eval.reproduce import parse_subjects, reproduce
    from imavatar.methods import METHODS
    from imavatar.errors import ImavatarError
    from imavatar.train.model_io import resolve_device

    cfg = config_from_args(args, defaults())
    if cfg.minutes is None and cfg.iters is None:
        raise ImavatarError("reproduce: give --minutes-per-run T or --iters-per-run N")
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip()) if args.methods else tuple(METHODS)
    cfg = replace(cfg, subjects=parse_subjects(args.subjects), methods=methods, device=str(resolve_device(args.device)))
    res = reproduce(args.out, cfg, progress=not args.quiet)
    print(res["table"].read_text())
    print(f"wrote {res['table']}, {res['json']}, {res['plot']}, {res['grid']}")
    return 0
