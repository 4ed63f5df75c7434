"""Texture on photo-textured synthetic subjects: does the avatar hold a real face's detail?

    python benchmarks/bench_texture.py --subjects 5 6 --minutes 10 --out bench_texture   [--res 256] [--photo me.jpg]

For each subject: `imavatar synth --texture photo` (scikit-image's astronaut, or --photo, projected onto
builtin:K through a landmark fit; `--detail full`, so the template lacks the subject's identity offsets and
hair cap), `imavatar train` for --minutes with the default recipe (plus --recipe flags), `imavatar eval
--floor` on the extrapolation test split (the floor: the template painted with the subject's own albedo),
and a picture of three test frames: avatar | ground truth | floor. Every step is a command line a user can
run, printed before it runs and skipped when its output exists (the script resumes).
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np

from bench_volume import PY, evaluate, run


def picture(images: Path, data: Path, floor_images: Path, out: Path, frames=(0, 1, 2)) -> None:
    """Rows of [avatar | ground truth | floor] of the first eval frames (eval --images writes avatar | GT ...)."""
    from PIL import Image

    rows = []
    for i in frames:
        a, f = images / f"{i:05d}.png", floor_images / f"{i:05d}.png"
        if not (a.is_file() and f.is_file()):
            break
        av, fl = np.asarray(Image.open(a).convert("RGB")), np.asarray(Image.open(f).convert("RGB"))
        S = av.shape[0]
        r0, r1, c0, c1 = int(0.2 * S), int(0.76 * S), int(0.22 * S), int(0.78 * S)  # the face, up close
        cells = [av[:, :S], av[:, -S:], fl[:, :S]]  # avatar, its ground truth, the floor's render
        rows.append(np.concatenate([c[r0:r1, c0:c1] for c in cells], 1))
    if rows:
        img = Image.fromarray(np.concatenate(rows, 0))
        Image.Image.resize(img, (2 * img.width, 2 * img.height), Image.NEAREST).save(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--subjects", type=int, nargs="+", default=[5, 6])
    p.add_argument("--res", type=int, default=256)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--photo", default="", help="a portrait (default: scikit-image's astronaut)")
    p.add_argument("--out", required=True)
    p.add_argument("--recipe", default="", help="extra train flags, e.g. '--preset cpu'")
    p.add_argument("--tag", default="", help="names the run (default: 'default')")
    args = p.parse_args(argv)
    root, tag = Path(args.out), args.tag or "default"
    rows = []
    for k in args.subjects:
        data = root / f"photo{k}"
        run([PY, "-m", "imavatar", "synth", "--out", str(data), "--subject", f"builtin:{k}", "--res", str(args.res),
             "--texture", "photo", "--quiet"] + (["--photo", args.photo] if args.photo else []),
            done=data / "test" / "flame_params.json")
        run_dir = root / f"run{k}_{tag}"
        run([PY, "-m", "imavatar", "train", "--data", str(data), "--out", str(run_dir), "--minutes", str(args.minutes),
             *shlex.split(args.recipe)], done=run_dir / "done")
        (run_dir / "done").touch()
        images = root / f"images{k}_{tag}"
        m = evaluate(run_dir / "ckpt.pt", data, root / f"eval{k}_{tag}.json", ["--images", str(images)])
        floor_images = root / f"images{k}_floor"
        run([PY, "-m", "imavatar", "eval", f"builtin:{k}", "--data", str(data), "--split", "test", "--out",
             str(root / f"floor{k}.json"), "--images", str(floor_images), "--quiet"], done=root / f"floor{k}.json")
        picture(images, data, floor_images, root / f"texture{k}_{tag}.png")
        log = run_dir / "scalars.csv"
        steps = int(log.read_text().strip().splitlines()[-1].split(",")[0]) if log.is_file() else None
        rows.append((k, steps, m))
    print("| subject | steps | face PSNR / SSIM | floor face PSNR / SSIM | vs floor (dB) | whole mask PSNR |")
    print("| --- | --- | --- | --- | --- | --- |")
    for k, steps, m in rows:
        f = m.get("floor", {})
        print(f"| builtin:{k} | {steps if steps is not None else '-'} | {m['face']['psnr']:.2f} / "
              f"{m['face']['ssim']:.3f} | {f.get('face', {}).get('psnr', float('nan')):.2f} / "
              f"{f.get('face', {}).get('ssim', float('nan')):.3f} | "
              f"{m['face']['psnr'] - f.get('face', {}).get('psnr', float('nan')):+.2f} | {m['mask']['psnr']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
