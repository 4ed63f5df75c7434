"""imavatar demo: the main job on the built-in subject, end to end."""
from __future__ import annotations

from ._options import add_config_arguments, config_from_args
from .synth import defaults as synth_defaults

SYNTH_OPTIONS = ("resolution", "detail", "train_frames", "test_frames")
HELP = "synthesise the built-in subject, train a small avatar, evaluate, export a mesh, save a viewer screenshot"


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="demo_out", help="working folder (data/, run/, metrics, mesh, screenshot)")
    parser.add_argument("--subject", default="builtin:0")
    parser.add_argument("--minutes", type=float, default=10.0, help="training time budget")
    parser.add_argument("--iters", type=int, help="train this many steps instead of a time budget")
    add_config_arguments(parser, synth_defaults(), rename={"resolution": "synth_res"}, only=SYNTH_OPTIONS)
    parser.add_argument("--res", type=int, default=128, help="training (and evaluation) resolution")
    parser.add_argument("--eval-frames", type=int, default=20, help="test frames evaluated")
    parser.add_argument("--mesh-res", type=int, default=128,
                        help="marching-cubes grid of the meshes and of the viewer's mesh (default 128)")
    parser.add_argument("--no-viewer", action="store_true", help="do not open the viewer even with a display")
    parser.add_argument("--device", default="auto")


def run(args) -> int:
    from pathlib import Path

    from imavatar.train.model_io import resolve_device

    out = Path(args.out)
    device = resolve_device(args.device)
    data = _synthesise(args, out / "data")
    ckpt = _train(args, data, out / "run", device)
    trained = _evaluate(args, ckpt, data, out, device)
    _meshes(trained.avatar, device, out, args.mesh_res)
    return _viewer(args, ckpt, out)


def _synthesise(args, data):
    from imavatar.data.synth import generate
    from imavatar.morphable.subject import resolve_subject

    print(f"[1/5] synthetic subject {args.subject} -> {data}")
    if (data / "test" / "flame_params.json").is_file():
        print("      (already there, reused)")
    else:
        cfg = config_from_args(args, synth_defaults())
        summary = generate(data, resolve_subject(args.subject), cfg, overwrite=True)
        print(f"      {summary['splits']['train']['frames']} train + {summary['splits']['test']['frames']} test frames "
              f"in {summary['seconds']:.1f} s")
    return data


def _train(args, data, run_dir, device):
    from imavatar.train.config import TrainConfig
    from imavatar.train.trainer import Trainer

    print(f"[2/5] training ({args.iters} steps)" if args.iters else f"[2/5] training ({args.minutes:g} min)")
    resume = (run_dir / "ckpt.pt").is_file()
    trainer = Trainer(data, run_dir, TrainConfig(resolution=args.res), device=device, resume=resume)
    trainer.run(iters=args.iters, minutes=None if args.iters else args.minutes)
    return run_dir / "ckpt.pt"


def _evaluate(args, ckpt, data, out, device):
    from imavatar.eval.evaluate import evaluate
    from imavatar.eval.report import format_value, write_markdown, write_metrics_json
    from imavatar.eval.template import evaluate_template
    from imavatar.train.model_io import load_trained_avatar

    from .eval import metrics_markdown

    print("[3/5] evaluation on the extrapolation test split")
    trained = load_trained_avatar(ckpt, device)
    metrics = evaluate(trained, data, "test", args.res, max_frames=args.eval_frames)
    write_metrics_json(out / "metrics.json", metrics)
    write_markdown(out / "metrics.md", metrics_markdown(metrics, f"demo: {args.subject}, step {trained.step}"))
    floor = evaluate_template(trained.avatar.head.spec, data, "test", args.res, max_frames=args.eval_frames,
                              progress=False)
    write_metrics_json(out / "metrics_template.json", floor)
    for name, m in (("avatar", metrics), ("template only", floor)):
        print(f"      {name:>13}: face PSNR {format_value(m['face']['psnr'])} dB, SSIM {format_value(m['face']['ssim'])}, "
              f"normal error {format_value(m['normal_error_deg'])} deg, keypoints {format_value(m['keypoint_error_px'])} px")
    print(f"      -> {out / 'metrics.json'} ({out / 'metrics_template.json'}: the morphable head alone, the floor)")
    return trained


def _meshes(avatar, device, out, res: int) -> None:
    from imavatar.morphable.params import parse_expression, parse_pose

    from ._stages import write_meshes

    print("[4/5] meshes")
    smile = avatar.condition(parse_expression(["0=2.0", "1=1.5"])[None].to(device),
                             parse_pose(["jaw=0.3,0,0"])[None].to(device))
    write_meshes(avatar, out, {"canonical": avatar.canonical_condition(), "expression": smile}, res)


def _viewer(args, ckpt, out) -> int:
    from ._stages import open_viewer, screenshot

    print("[5/5] viewer screenshot")
    if not screenshot(ckpt, out / "viewer.png", ["--set", "expr0=2.0", "--set", "jaw_pitch=0.3",
                                                 "--mesh-res", str(args.mesh_res)]):
        return 1
    print(f"      {out / 'viewer.png'}")
    open_viewer(ckpt, not args.no_viewer)
    return 0
