"""Quality against wall-clock training time on the detailed default synthetic subject, per recipe.

    python benchmarks/bench_quality.py [--minutes 20] [--every 2] [--recipes default,sphere] [--json out.json]

Synthesises builtin:0 with detail the morphable head lacks (`synth --detail full`; 128 px, 300 train
+ 60 test frames; cached in --data-dir). For each recipe it trains from scratch and, every --every
minutes of training (evaluation time excluded), evaluates --eval-frames evenly spaced frames of the
extrapolation test split and --train-eval-frames training frames. The template-only floor (the
morphable head itself posed with each frame's parameters, `imavatar eval builtin:0`) is printed
beside, and drawn as a line: an avatar that does not beat it has learned nothing the template did
not already know. For recipes with a template sdf start, the ceiling is printed too: the final
avatar with the subject's own detailed surface baked on its grids in place of its learned sdf
(eval/ceiling.py), what a perfectly learned geometry would score with that deformation. Each row also
has the detail fit (eval/detail_fit.py): the rms error (mm) and correlation of the canonical surface's
learned height against the subject's identity offsets; the template scores the offsets' own rms, 0.
Recipes: `default` (TrainConfig as shipped: the template's sdf grid and E, P, W
under learned residuals), `fit` (the sdf network fitted to the template instead of the grid),
`distill` (`fit`, and the deformation field distilled from the template instead of carrying the
template prior: the recipe before either prior), `sphere` (the paper's start:
sphere init, no FLAME distance term), `frozen` (default with the residual off: the template's surface
as baked, the reference a learned surface must beat), `hash` (default with the cpu-hash preset),
`sphere-hash`.
Targets within 20 minutes: test face PSNR >= 26 dB, face normal error <= 10 deg and <= 0.7x the
template's, keypoint error <= 0.3 px, training-frame PSNR >= 30 dB.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

RECIPES = {
    "default": {},
    "fit": {"geometry_init": "fit"},
    "distill": {"deformation_init": "distill", "geometry_init": "fit"},
    "sphere": {"init": "sphere", "flame_distance_weight": 0.0},
    "frozen": {"sdf_residual_scale": 0.0},
    "hash": {"preset": "cpu-hash"},
    "sphere-hash": {"preset": "cpu-hash", "init": "sphere", "flame_distance_weight": 0.0},
}
COLUMNS = ("face_psnr", "face_ssim", "normal_error_deg", "keypoint_error_px", "chamfer", "train_face_psnr")


def _row(m: dict, train: dict | None, fit: dict | None = None) -> dict:
    """Metrics of the test split, of the training frames, the detail fit (None: the template, or no sdf)."""
    identity = fit["identity"] if fit else {}
    return {"face_psnr": m["face"]["psnr"], "face_ssim": m["face"]["ssim"], "normal_error_deg": m["normal_error_deg"],
            "keypoint_error_px": m["keypoint_error_px"], "chamfer": m["chamfer"],
            "train_face_psnr": train["face"]["psnr"] if train else None,
            "identity_error_mm": identity.get("rms_error_mm"), "identity_corr": identity.get("correlation")}


def _targets(rows: list[dict], floor: dict) -> list[str]:
    """The issue's targets, each 'met' or 'NOT met' with the best value any evaluation reached."""
    def best(key, low):
        vals = [r[key] for r in rows if r[key] is not None]
        return (min(vals) if low else max(vals)) if vals else float("nan")

    normal_limit = min(10.0, 0.7 * floor["normal_error_deg"])
    checks = [("test face PSNR >= 26 dB", best("face_psnr", False), lambda v: v >= 26),
              (f"normal error <= {normal_limit:.2f} deg (10 and 0.7x template)", best("normal_error_deg", True),
               lambda v: v <= normal_limit),
              ("keypoint error <= 0.3 px", best("keypoint_error_px", True), lambda v: v <= 0.3),
              ("train-frame PSNR >= 30 dB", best("train_face_psnr", False), lambda v: v >= 30)]
    return [f"{what}: {'met' if ok(v) else 'NOT met'} ({v:.2f})" for what, v, ok in checks]


def _fmt(v, spec: str) -> str:
    return format(v, spec) if isinstance(v, (int, float)) else "-"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=20.0)
    p.add_argument("--every", type=float, default=2.0)
    p.add_argument("--recipes", default="default,sphere", help=f"comma list of {list(RECIPES)}")
    p.add_argument("--subject", default="builtin:0")
    p.add_argument("--eval-frames", type=int, default=12)
    p.add_argument("--train-eval-frames", type=int, default=4)
    p.add_argument("--data-dir", default="benchmarks/_data/quality_detail")
    p.add_argument("--run-dir", default="benchmarks/_data/quality_run")
    p.add_argument("--plot", default="benchmarks/quality_curve.png")
    p.add_argument("--json")
    args = p.parse_args()
    recipes = [r.strip() for r in args.recipes.split(",") if r.strip()]
    unknown = [r for r in recipes if r not in RECIPES]
    if unknown:
        p.error(f"unknown recipe(s) {unknown}; expected some of {list(RECIPES)}")

    from imavatar.data.synth import SynthConfig, generate
    from imavatar.eval.ceiling import with_subject_surface
    from imavatar.eval.detail_fit import detail_fit, subject_heights
    from imavatar.eval.evaluate import evaluate
    from imavatar.eval.template import evaluate_template
    from imavatar.morphable.detail import DetailedHead
    from imavatar.morphable.subject import resolve_subject
    from imavatar.train.config import TrainConfig
    from imavatar.train.model_io import load_trained_avatar
    from imavatar.train.trainer import Trainer

    data = Path(args.data_dir)
    if not (data / "test" / "flame_params.json").is_file():
        generate(data, resolve_subject(args.subject), SynthConfig(resolution=128, detail="full"), overwrite=True)
    spec = resolve_subject(args.subject)
    subject = DetailedHead(spec).float()
    floor = _row(evaluate_template(spec, data, "test", max_frames=args.eval_frames, progress=False),
                 evaluate_template(spec, data, "train", max_frames=args.train_eval_frames, progress=False))
    identity = subject_heights(subject)[1]["identity"]  # the template's detail fit: the offsets' own rms, 0
    floor["identity_error_mm"], floor["identity_corr"] = float((identity ** 2).mean() ** 0.5), 0.0
    print("template only: " + json.dumps(floor), file=sys.stderr)

    curves = {}
    for name in recipes:
        run_dir = Path(args.run_dir) / name
        shutil.rmtree(run_dir, ignore_errors=True)
        t_start = time.perf_counter()
        trainer = Trainer(data, run_dir, TrainConfig(val_every=10**9, ckpt_every=10**9, **RECIPES[name]))
        init_s = time.perf_counter() - t_start  # template fit and distillation (the template recipes)
        rows, trained_s = [], 0.0
        while trained_s < args.minutes * 60 - 1:
            t0, s0 = time.perf_counter(), trainer.step
            trainer.run(minutes=min(args.every, args.minutes - trained_s / 60))
            dt = time.perf_counter() - t0
            trained_s += dt
            trained = load_trained_avatar(trainer.ckpt_path)
            m = evaluate(trained, data, "test", max_frames=args.eval_frames, progress=False)
            mt = evaluate(trained, data, "train", max_frames=args.train_eval_frames, progress=False)
            row = {"minutes": (trained_s + init_s) / 60, "step": trainer.step,
                   "steps_per_s": (trainer.step - s0) / dt, **_row(m, mt, detail_fit(trained.avatar, subject))}
            rows.append(row)
            print(f"{name}: " + json.dumps(row), file=sys.stderr)
        curves[name] = {"init_s": init_s, "config": RECIPES[name], "rows": rows}
        if getattr(getattr(trained.avatar, "geometry", None), "prior", None) is not None:
            ceiling = with_subject_surface(trained, subject)
            m = evaluate(ceiling, data, "test", max_frames=args.eval_frames, progress=False)
            curves[name]["ceiling"] = {"normal_error_deg": m["normal_error_deg"], "face_psnr": m["face"]["psnr"]}
            print(f"{name} ceiling: " + json.dumps(curves[name]["ceiling"]), file=sys.stderr)

    print(f"{'recipe':>12} {'min':>5} {'step':>6} {'steps/s':>7} {'face PSNR':>9} {'SSIM':>6} {'normal deg':>10} "
          f"{'kp px':>6} {'chamfer':>8} {'train PSNR':>10} {'id err mm':>9} {'id corr':>7}")
    print(f"{'template':>12} {'-':>5} {'-':>6} {'-':>7} {_fmt(floor['face_psnr'], '9.2f')} "
          f"{_fmt(floor['face_ssim'], '6.3f')} {_fmt(floor['normal_error_deg'], '10.2f')} "
          f"{_fmt(floor['keypoint_error_px'], '6.2f')} {_fmt(floor['chamfer'], '8.4f')} "
          f"{_fmt(floor['train_face_psnr'], '10.2f')} {_fmt(floor['identity_error_mm'], '9.2f')} "
          f"{_fmt(floor['identity_corr'], '7.2f')}")
    for name, c in curves.items():
        for r in c["rows"]:
            print(f"{name:>12} {r['minutes']:>5.1f} {r['step']:>6} {r['steps_per_s']:>7.2f} {_fmt(r['face_psnr'], '9.2f')} "
                  f"{_fmt(r['face_ssim'], '6.3f')} {_fmt(r['normal_error_deg'], '10.2f')} "
                  f"{_fmt(r['keypoint_error_px'], '6.2f')} {_fmt(r['chamfer'], '8.4f')} "
                  f"{_fmt(r['train_face_psnr'], '10.2f')} {_fmt(r.get('identity_error_mm'), '9.2f')} "
                  f"{_fmt(r.get('identity_corr'), '7.2f')}")
    for name, c in curves.items():
        if "ceiling" in c:
            print(f"{name}: with the subject's own surface on its grids (the ceiling) at the last point: normal "
                  f"{c['ceiling']['normal_error_deg']:.2f} deg, face PSNR {c['ceiling']['face_psnr']:.2f} dB")
        print(f"{name}: " + "; ".join(_targets(c["rows"], floor)))
    _plot(curves, floor, args.plot)
    if args.json:
        Path(args.json).write_text(json.dumps({"template": floor, "recipes": curves, "subject": args.subject},
                                              indent=2))
    return 0


def _plot(curves: dict, floor: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    normal_target = 10.0 if floor["normal_error_deg"] is None else min(10.0, 0.7 * floor["normal_error_deg"])
    for key, axis, target, label in (("face_psnr", ax[0], 26, "face PSNR (dB)"),
                                     ("normal_error_deg", ax[1], normal_target, "face normal error (deg)")):
        for name, c in curves.items():
            line, = axis.plot([r["minutes"] for r in c["rows"]], [r[key] for r in c["rows"]], "o-", label=name)
            if key == "normal_error_deg" and "ceiling" in c:
                axis.axhline(c["ceiling"][key], ls="-.", c=line.get_color(), lw=0.8, label=f"{name}: subject's surface")
        if floor[key] is not None:
            axis.axhline(floor[key], ls=":", c="k", label="template only")
        axis.axhline(target, ls="--", c="gray", label="target")
        axis.set(xlabel="training minutes (init included)", ylabel=label)
    ax[0].set_title("test split (extrapolation)")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
