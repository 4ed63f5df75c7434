"""imavatar train: learn an avatar from a dataset folder."""
from __future__ import annotations

import argparse

from ._next_steps import print_next_commands
from ._options import (GRID_WHY, RES_WHY, TRAIN_RENAME, add_config_arguments, add_deprecated_alias,
                       add_trust_option, config_from_args)

HELP = "train an implicit morphable avatar on a dataset (DIR/train)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder (with train/ and test/ sequences)")
    parser.add_argument("--out", required=True, help="run folder (ckpt.pt, val/, scalars.csv)")
    parser.add_argument("--iters", type=int, help="train until this many steps in total")
    parser.add_argument("--minutes", type=float, help="train for this many minutes")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument("--subject", help="morphable head: builtin:K (default: what the dataset records)")
    parser.add_argument("--flame", help="your FLAME generic_model.pkl (shape_params of the dataset are applied)")
    parser.add_argument("--no-flame-loss", action="store_true", help="train without the FLAME loss ('Ours-')")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda[:N]")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_trust_option(parser)
    from imavatar.train.config import TrainConfig
    add_config_arguments(parser, TrainConfig(), rename=TRAIN_RENAME)
    add_deprecated_alias(parser, "--resolution", "--res", RES_WHY)
    add_deprecated_alias(parser, "--mesh-resolution", "--mesh-res", GRID_WHY)


def run(args) -> int:
    from imavatar.errors import ImavatarError
    from imavatar.train.config import TrainConfig
    from imavatar.train.model_io import resolve_device
    from imavatar.train.trainer import Trainer

    if args.iters is None and args.minutes is None:
        raise ImavatarError("train: give --iters N or --minutes T")
    cfg = config_from_args(args, TrainConfig())
    if args.no_flame_loss:
        cfg.flame_weight = 0.0
        cfg.flame_distance_weight = 0.0
    trainer = Trainer(args.data, args.out, cfg, subject=args.subject, flame=args.flame,
                      device=resolve_device(args.device), resume=args.resume, progress=not args.quiet,
                      trust_checkpoint=args.trust_checkpoint)
    try:
        scalars = trainer.run(iters=args.iters, minutes=args.minutes)
    except KeyboardInterrupt:
        print(f"saved {trainer.ckpt_path} at step {trainer.step}; continue with --resume")
        return 130
    finally:
        trainer.close()
    print(f"step {trainer.step}: loss {scalars.get('total', float('nan')):.4f}, "
          f"psnr {scalars.get('psnr', float('nan')):.2f} dB (batch), {trainer.val_psnr:.2f} dB on the validation "
          f"frame; checkpoint {trainer.ckpt_path}")
    if trainer.dist.is_main:
        print_next_commands(args.out, args.data)
    return 0
