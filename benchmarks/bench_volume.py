"""Geometry beyond the template: hair, beards, shoulders and clothing, on synthetic volume subjects and
on a real photograph.

    python benchmarks/bench_volume.py synth   --subjects 1 7 --minutes 12 --out bench_volume   [--res 128]
    python benchmarks/bench_volume.py photo   --minutes 10 --out bench_volume/astronaut        [--res 256]
    python benchmarks/bench_volume.py clip    --out astronaut.mp4

`synth`: for each subject, `imavatar synth --detail volume` (hair a bob, a bun or to the shoulders,
sometimes a beard, a torso with a collar; true semantic classes), `imavatar train` for --minutes with
the default recipe (and with `--recipe` extra flags, e.g. the recipe before semantic priors:
`--no-semantic-priors --no-fit-bounds`), then `imavatar eval --floor` on the extrapolation test split:
silhouette IoU, whole-mask and face PSNR, chamfer and per-class PSNR / normal error, each beside the
template-only floor. `photo`: scikit-image's astronaut portrait panned and zoomed as a 3-second clip
(`clip`), `imavatar preprocess --res 256`, training, eval with the floor, and front and 35-degree side
renders of the avatar (`imavatar-view --headless`). Every step is a command line a user can run; each is
printed before it runs and skipped when its output exists (the script resumes).
"""
from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

PY = sys.executable


def run(cmd: list[str], done: Path | None = None) -> None:
    """Run one command line (printed first), unless `done` exists."""
    if done is not None and done.exists():
        print(f"# exists: {done}")
        return
    print("$ " + " ".join(shlex.quote(c) for c in cmd), flush=True)
    subprocess.run(cmd, check=True)


def astronaut_clip(path: Path, seconds: float = 3.0, fps: int = 25, size: int = 512) -> Path:
    """The astronaut portrait panned left to right and zoomed in a little: a 'video' with a real face, hair,
    shoulders and a spacesuit, no licence to worry about (skimage.data ships it)."""
    import imageio_ffmpeg
    import skimage.data
    from PIL import Image

    img = skimage.data.astronaut()  # [512, 512, 3]
    n = int(round(seconds * fps))
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio_ffmpeg.write_frames(str(path), (size, size), fps=fps, macro_block_size=16, quality=9)
    writer.send(None)
    for i in range(n):
        t = 0.5 - 0.5 * np.cos(np.pi * i / max(n - 1, 1))  # ease in and out
        s = int(400 - 40 * t)  # crop side: a slow zoom
        x0, y0 = int(10 + 90 * t), int(0 + 20 * t)
        crop = Image.fromarray(img[y0:y0 + s, x0:x0 + s]).resize((size, size), Image.BICUBIC)
        writer.send(np.ascontiguousarray(np.asarray(crop)))
    writer.close()
    return path


def evaluate(ckpt: Path, data: Path, out: Path, extra: list[str] = ()) -> dict:
    run([PY, "-m", "imavatar", "eval", str(ckpt), "--data", str(data), "--split", "test", "--floor",
         "--out", str(out), *extra], done=out)
    return json.loads(out.read_text())


def synth(args) -> None:
    root = Path(args.out)
    for k in args.subjects:
        data = root / f"volume{k}"
        run([PY, "-m", "imavatar", "synth", "--out", str(data), "--subject", f"builtin:{k}", "--res", str(args.res),
             "--detail", "volume", "--quiet"], done=data / "test" / "flame_params.json")
        tag = args.tag or "default"
        run_dir = root / f"run{k}_{tag}"
        run([PY, "-m", "imavatar", "train", "--data", str(data), "--out", str(run_dir), "--minutes", str(args.minutes),
             *shlex.split(args.recipe)], done=run_dir / "done")
        (run_dir / "done").touch()
        evaluate(run_dir / "ckpt.pt", data, root / f"eval{k}_{tag}.json")


def photo(args) -> None:
    root = Path(args.out)
    clip = astronaut_clip(root / "astronaut.mp4") if not (root / "astronaut.mp4").exists() else root / "astronaut.mp4"
    data = root / "data"
    run([PY, "-m", "imavatar", "preprocess", str(clip), "--out", str(data), "--res", str(args.res),
         "--preview", "png"], done=data / "test" / "flame_params.json")
    tag = args.tag or "default"
    run_dir = root / f"run_{tag}"
    run([PY, "-m", "imavatar", "train", "--data", str(data), "--out", str(run_dir), "--minutes", str(args.minutes),
         *shlex.split(args.recipe)], done=run_dir / "done")
    (run_dir / "done").touch()
    evaluate(run_dir / "ckpt.pt", data, root / f"eval_{tag}.json")
    shots = root / f"views_{tag}"
    for view in ("implicit", "normals"):
        for yaw in (0, 35):
            out = shots / f"{view}_{yaw}.png"
            run([PY, "-m", "viewer", str(run_dir / "ckpt.pt"), "--headless", "--view", view, "--camera", f"{yaw},0,4",
                 "--size", "384x384", "--out", str(out)], done=out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("synth")
    s.add_argument("--subjects", type=int, nargs="+", default=[1, 7])
    s.add_argument("--res", type=int, default=128)
    for q in (s, sub.add_parser("photo")):
        q.add_argument("--minutes", type=float, default=12.0)
        q.add_argument("--out", required=True)
        q.add_argument("--recipe", default="", help="extra train flags, e.g. '--no-semantic-priors'")
        q.add_argument("--tag", default="", help="names the run (default: 'default')")
    sub.choices["photo"].add_argument("--res", type=int, default=256)
    c = sub.add_parser("clip")
    c.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.what == "clip":
        print(astronaut_clip(Path(args.out)))
    elif args.what == "synth":
        synth(args)
    else:
        photo(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
