"""Quality against wall-clock training time on the default synthetic subject.

    python benchmarks/bench_quality.py [--minutes 20] [--every 2] [--res 128] [--json out.json]

Synthesises builtin:0 (128 px, 300 train + 60 test frames; cached in --data-dir), trains the
`cpu` preset and, every --every minutes of training (evaluation time excluded), evaluates on
--eval-frames evenly spaced frames of the extrapolation test split. Prints a table, writes the
curve as PNG (--plot) and the rows as JSON. Targets: face-interior PSNR >= 26 dB and normal
error <= 10 degrees within 20 minutes (the paper: 28.75 dB, 5.9 degrees after ~2 GPU-days).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=20.0)
    p.add_argument("--every", type=float, default=2.0)
    p.add_argument("--res", type=int, default=128, help="training and evaluation resolution")
    p.add_argument("--eval-frames", type=int, default=12)
    p.add_argument("--data-dir", default="benchmarks/_data/quality")
    p.add_argument("--run-dir", default="benchmarks/_data/quality_run")
    p.add_argument("--plot", default="benchmarks/quality_curve.png")
    p.add_argument("--json")
    args = p.parse_args()

    from imavatar.data.synth import SynthConfig, generate
    from imavatar.eval.evaluate import evaluate
    from imavatar.morphable.subject import resolve_subject
    from imavatar.train.config import TrainConfig
    from imavatar.train.model_io import load_trained_avatar
    from imavatar.train.trainer import Trainer

    data = Path(args.data_dir)
    if not (data / "test" / "flame_params.json").is_file():
        generate(data, resolve_subject("builtin:0"), SynthConfig(resolution=128), overwrite=True)
    shutil.rmtree(args.run_dir, ignore_errors=True)
    trainer = Trainer(data, args.run_dir, TrainConfig(resolution=args.res, val_every=10**9, ckpt_every=10**9))
    rows, trained_s = [], 0.0
    while trained_s < args.minutes * 60 - 1:
        t0 = time.perf_counter()
        trainer.run(minutes=min(args.every, args.minutes - trained_s / 60))
        trained_s += time.perf_counter() - t0
        m = evaluate(load_trained_avatar(trainer.ckpt_path), data, "test", args.res, max_frames=args.eval_frames,
                     progress=False)
        row = {"minutes": trained_s / 60, "step": trainer.step, "face_psnr": m["face"]["psnr"],
               "face_ssim": m["face"]["ssim"], "mask_psnr": m["mask"]["psnr"],
               "normal_error_deg": m["normal_error_deg"], "keypoint_error_px": m["keypoint_error_px"],
               "chamfer": m["chamfer"]}
        rows.append(row)
        print(json.dumps(row), file=sys.stderr)
    print(f"{'min':>6} {'step':>6} {'face PSNR':>10} {'SSIM':>6} {'normal deg':>11} {'kp px':>7} {'chamfer':>8}")
    for r in rows:
        print(f"{r['minutes']:>6.1f} {r['step']:>6} {r['face_psnr']:>10.2f} {r['face_ssim']:>6.3f} "
              f"{r['normal_error_deg']:>11.2f} {r['keypoint_error_px']:>7.2f} {r['chamfer']:>8.4f}")
    _plot(rows, args.plot)
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "res": args.res}, indent=2))
    return 0


def _plot(rows: list, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [r["minutes"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(t, [r["face_psnr"] for r in rows], "o-")
    ax[0].axhline(26, ls="--", c="gray")
    ax[0].set(xlabel="training minutes (2-core CPU)", ylabel="face PSNR (dB)", title="test split (extrapolation)")
    ax[1].plot(t, [r["normal_error_deg"] for r in rows], "o-", c="C1")
    ax[1].axhline(10, ls="--", c="gray")
    ax[1].set(xlabel="training minutes (2-core CPU)", ylabel="normal error (deg)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
