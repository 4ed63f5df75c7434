"""`imavatar avatar`: your own video to an avatar in one command, resumable.

OUT/data (preprocess) -> OUT/run (train, a time budget over all calls) -> OUT/metrics.json (eval beside the
template-only floor) -> OUT/mesh_*.ply -> OUT/viewer.png, then the viewer when a display exists. A second call
with the same OUT reuses what is done and trains on until the budget is spent.
"""
from __future__ import annotations

import shlex
import time
from pathlib import Path

HELP = "your own video -> avatar in one command: preprocess, train, evaluate, meshes, viewer screenshot (resumable)"
DONE = "preprocess.json"  # written into OUT/data when preprocessing finished: the stage is not redone
TRAIN_SKIP = ("resolution", "tracing.mesh_resolution")  # TrainConfig fields set by this command's own flags
STATE = "avatar.json"  # OUT/avatar.json: the checkpoint step each later stage last ran at
# Measured on the 2-core CPU, one core for the job, on the 75-frame astronaut clip at 256 px: face mesh and
# tracking 26 s; after training, eval of its 7 test frames beside the floor 36 s, meshes 13 s, screenshot 46 s.
PREPROCESS_S_PER_FRAME = 0.4
AFTER_TRAINING_S = 120.0


def add_arguments(parser) -> None:
    parser.add_argument("video", metavar="VIDEO_OR_IMAGE_DIR", help="your video (mp4, mov, ...) or a folder of images")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="working folder: data/, run/, metrics.json, meshes, viewer.png (default runs/<video name>)")
    parser.add_argument("--minutes", type=float, default=20.0,
                        help="training time budget over all calls with this --out (default 20)")
    parser.add_argument("--iters", type=int, help="train until this many steps in total instead of a time budget")
    parser.add_argument("--res", type=int, default=256, help="image size of the face crops, for training and "
                        "evaluation (default 256)")
    parser.add_argument("--flame", metavar="generic_model.pkl",
                        help="your FLAME model: its shape is fitted to the video (default: the built-in identity space)")
    parser.add_argument("--preview", default="png", choices=["png", "mp4", "both"],
                        help="tracking preview of preprocessing (default png)")
    parser.add_argument("--eval-frames", type=int, default=20, help="test frames evaluated (default 20)")
    parser.add_argument("--mesh-res", type=int, default=128, help="marching-cubes grid of the meshes (default 128)")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda[:N]")
    parser.add_argument("--no-viewer", action="store_true", help="do not open the viewer even with a display")
    from imavatar.train.config import TrainConfig

    from ._options import add_config_arguments
    # every training flag of `imavatar train` too, but the image size (--res above) and the tracer's grid
    add_config_arguments(parser, TrainConfig(), skip=TRAIN_SKIP)


def run(args) -> int:
    from imavatar.errors import ImavatarError
    from imavatar.train.model_io import load_trained_avatar, resolve_device

    from ._next_steps import print_next_commands, program
    from ._stages import open_viewer

    if args.iters is None and not args.minutes > 0:
        raise ImavatarError(f"--minutes: expected a positive training budget, got {args.minutes}")
    video = Path(args.video)
    if not video.exists():
        raise ImavatarError(f"{video}: not found (expected your video file or a folder of images)")
    out = Path(args.out) if args.out else Path("runs") / video.stem
    device = resolve_device(args.device)
    _print_plan(args, out)
    data = _preprocess(args, video, out / "data")
    ckpt = _train(args, data, out / "run", device)
    if ckpt is None:
        return 130
    trained = load_trained_avatar(ckpt, device)
    stages = _Stages(out / STATE, trained.step)
    test_frame = _test_frame(data)  # the meshes and the screenshot show it
    stages.once("evaluate", lambda: _evaluate(args, ckpt, data, out), "[3/5] evaluation", [out / "metrics.json"])
    stages.once("meshes", lambda: _meshes(args, trained, test_frame, out, device), "[4/5] meshes",
                [out / "mesh_canonical.ply", out / "mesh_test_frame.ply"])
    shot = stages.once("screenshot", lambda: _screenshot(ckpt, test_frame, out, args), "[5/5] viewer screenshot",
                       [out / "viewer.png"])
    more = f"--iters {2 * args.iters}" if args.iters else f"--minutes {args.minutes + 10:g}"
    print_next_commands(out / "run", data, f"{program('imavatar')} avatar {shlex.quote(args.video)} --out "
                                           f"{shlex.quote(str(out))} {more}  (the same call, a larger budget)")
    open_viewer(ckpt, not args.no_viewer)
    return 0 if shot else 1


def _print_plan(args, out: Path) -> None:
    train = f"until step {args.iters}" if args.iters else f"{args.minutes:g} min of training in all"
    done = (out / "data" / DONE).is_file()
    print(f"avatar of {args.video} in {out}: {train}; preprocessing "
          + ("already done" if done else f"about {PREPROCESS_S_PER_FRAME:g} s per video frame")
          + f"; evaluation, meshes and screenshot about {AFTER_TRAINING_S / 60:.0f} min")
    if (out / "run" / "ckpt.pt").is_file():
        print(f"      continuing the run in {out / 'run'}: what is left of the budget is printed when training starts")
    elif not args.iters:
        print(f"      finished around {_finish_time(args)} plus preprocessing "
              "(the time after it is printed once it is done); Ctrl-C stops, the same command continues")


def _finish_time(args) -> str:
    """Wall-clock time (HH:MM) when a fresh run's training budget and the stages after it are done."""
    return time.strftime("%H:%M", time.localtime(time.time() + args.minutes * 60 + AFTER_TRAINING_S))


def _preprocess(args, video: Path, data: Path) -> Path:
    import json

    from . import preprocess as preprocess_command
    from ._stages import run_command

    print(f"[1/5] preprocess {video} -> {data}")
    if (data / DONE).is_file():
        print(f"      (done before: {data / DONE}; delete {data} to redo it)")
        return data
    t0 = time.perf_counter()
    argv = [video, "--out", data, "--res", args.res, "--preview", args.preview, "--overwrite"]
    argv += ["--flame", args.flame] if args.flame else []
    run_command(preprocess_command, argv)
    seconds = time.perf_counter() - t0
    (data / DONE).write_text(json.dumps({"source": str(video), "res": args.res, "seconds": round(seconds, 1)}) + "\n")
    if not args.iters:
        print(f"      preprocessing took {seconds / 60:.1f} min; finished around {_finish_time(args)}")
    return data


def _train(args, data: Path, run_dir: Path, device) -> Path | None:
    """Trains on until the budget over all calls is spent; None when interrupted (the checkpoint is saved)."""
    from imavatar.train.config import TrainConfig
    from imavatar.train.trainer import Trainer

    from ._options import config_from_args

    print(f"[2/5] training -> {run_dir}")
    resume = (run_dir / "ckpt.pt").is_file()  # a resumed run keeps the configuration it started with
    cfg = config_from_args(args, TrainConfig())
    trainer = Trainer(data, run_dir, cfg, flame=args.flame, device=device, resume=resume)
    try:
        if args.iters:
            left = args.iters - trainer.step
            print(f"      {max(left, 0)} more steps (step {trainer.step} of {args.iters})")
            if left > 0:
                trainer.run(iters=args.iters)
        else:
            left = args.minutes - trainer.elapsed / 60
            print(f"      {max(left, 0):.1f} more min ({trainer.elapsed / 60:.1f} of {args.minutes:g} done, "
                  f"step {trainer.step})")
            if left > 0:
                trainer.run(minutes=left)
    except KeyboardInterrupt:
        print(f"      stopped at step {trainer.step}, saved {trainer.ckpt_path}; run the same command to continue")
        return None
    finally:
        trainer.close()
    print(f"      step {trainer.step}: {trainer.val_psnr:.2f} dB PSNR on the validation frame; {trainer.ckpt_path}")
    return trainer.ckpt_path


class _Stages:
    """Runs each later stage once per checkpoint step: a call that trained nothing new redoes none of them."""

    def __init__(self, path: Path, step: int):
        import json

        self.path, self.step = path, step
        self.done = json.loads(path.read_text()) if path.is_file() else {}

    def once(self, name: str, stage, title: str, outputs: list[Path]):
        """stage() unless it ran at this step and its outputs are still there; False from it: failed."""
        import json

        if self.done.get(name) == self.step and all(p.exists() for p in outputs):
            print(f"{title} (done before at step {self.step})")
            return True
        print(title)
        t0 = time.perf_counter()
        result = stage()
        if result is not False:
            self.done[name] = self.step
            self.path.write_text(json.dumps(self.done, indent=1) + "\n")
        print(f"      ({time.perf_counter() - t0:.0f} s)")
        return result


def _evaluate(args, ckpt: Path, data: Path, out: Path) -> None:
    from . import eval as eval_command
    from ._stages import run_command

    print(f"      on the test split beside the template-only floor -> {out / 'metrics.json'}")
    run_command(eval_command, [ckpt, "--data", data, "--out", out / "metrics.json", "--floor",
                               "--max-frames", args.eval_frames, "--device", args.device, "--quiet"])


def _test_frame(data: Path):
    """Expression [50] and pose [15] of the middle test frame: a face the video really made."""
    import torch

    from imavatar.data.locate import open_split

    split = open_split(data, "test")
    seq, f = split.frame(len(split) // 2)
    frame = seq.frames[f]
    return torch.as_tensor(frame.expression, dtype=torch.float32), torch.as_tensor(frame.pose, dtype=torch.float32)


def _meshes(args, trained, test_frame: tuple, out: Path, device) -> None:
    from ._stages import write_meshes

    avatar = trained.avatar
    expression, pose = test_frame
    test = avatar.condition(expression[None].to(device), pose[None].to(device))
    write_meshes(avatar, out, {"canonical": avatar.canonical_condition(), "test_frame": test}, args.mesh_res)


def _screenshot(ckpt: Path, test_frame: tuple, out: Path, args) -> bool:
    import json
    import shutil

    from ._stages import screenshot

    expression, pose = test_frame
    script = out / "viewer_state.json"
    script.write_text(json.dumps([{"expression": expression.tolist(), "pose": pose.tolist()}]) + "\n")
    frames = out / "viewer_frames"
    if not screenshot(ckpt, frames, ["--script", str(script), "--implicit-res", str(args.res),
                                      "--mesh-res", str(args.mesh_res)]):
        return False
    shutil.move(next(frames.glob("*.png")), out / "viewer.png")  # the one state of the script
    shutil.rmtree(frames, ignore_errors=True)
    print(f"      {out / 'viewer.png'} (mesh view | implicit render at the middle test frame's expression and pose)")
    return True
