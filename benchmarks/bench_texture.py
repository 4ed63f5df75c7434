"""Texture on photo-textured synthetic subjects: does the avatar hold a real face's detail?

    python benchmarks/bench_texture.py --subjects 5 6 --minutes 10 --out bench_texture   [--res 256] [--photo me.jpg]

For each subject: `imavatar synth --texture photo` (scikit-image's astronaut, or --photo, projected onto
builtin:K through a landmark fit; `--detail full`, so the template lacks the subject's identity offsets and
hair cap), `imavatar train` for --minutes with the default recipe (plus --recipe flags), `imavatar eval
--floor` on the extrapolation test split (the floor: the template painted with the subject's own albedo),
also on held-out frames like the training ones (the same subject and photo, another seed's training trajectory),
and a picture of two held-out and two test frames up close: avatar | ground truth | floor. Every step is a command line a user can
run, printed before it runs and skipped when its output exists (the script resumes).
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np

from bench_volume import PY, evaluate, run


def crop_rows(images: Path, floor_images: Path, frames) -> list[np.ndarray]:
    """Rows of [avatar | ground truth | floor] around the face, from eval --images (avatar | normals | GT)."""
    from PIL import Image

    rows = []
    for i in frames:
        a, f = images / f"{i:05d}.png", floor_images / f"{i:05d}.png"
        if not (a.is_file() and f.is_file()):
            break
        av, fl = np.asarray(Image.open(a).convert("RGB")), np.asarray(Image.open(f).convert("RGB"))
        S = av.shape[0]
        r0, r1, c0, c1 = int(0.2 * S), int(0.76 * S), int(0.22 * S), int(0.78 * S)  # the face, up close
        cells = [av[:, :S], av[:, -S:], fl[:, :S]]
        rows.append(np.concatenate([c[r0:r1, c0:c1] for c in cells], 1))
    return rows


def score(ckpt: Path, k: int, data: Path, split: str, name: Path, frames: int) -> dict:
    """eval --floor of the avatar on a split, with images, and the floor's own images for the picture."""
    m = evaluate(ckpt, data, name.with_suffix(".json"), ["--split", split, "--max-frames", str(frames),
                                                          "--images", str(name.with_name(name.name + "_img"))])
    run([PY, "-m", "imavatar", "eval", f"builtin:{k}", "--data", str(data), "--split", split, "--max-frames",
         str(frames), "--out", str(name.with_name(name.name + "_floor.json")), "--images",
         str(name.with_name(name.name + "_floor_img")), "--quiet"], done=name.with_name(name.name + "_floor.json"))
    return m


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
    photo = ["--photo", args.photo] if args.photo else []
    rows = []
    for k in args.subjects:
        data, held = root / f"photo{k}", root / f"photo{k}_heldout"
        synth = [PY, "-m", "imavatar", "synth", "--subject", f"builtin:{k}", "--res", str(args.res), "--texture",
                 "photo", "--quiet", *photo]
        run(synth + ["--out", str(data)], done=data / "test" / "flame_params.json")
        # frames like the training ones that training never saw: another seed's training trajectory
        run(synth + ["--out", str(held), "--seed", "1", "--train-frames", "40", "--test-frames", "1"],
            done=held / "test" / "flame_params.json")
        run_dir = root / f"run{k}_{tag}"
        run([PY, "-m", "imavatar", "train", "--data", str(data), "--out", str(run_dir), "--minutes", str(args.minutes),
             *shlex.split(args.recipe)], done=run_dir / "done")
        (run_dir / "done").touch()
        ckpt = run_dir / "ckpt.pt"
        m_held = score(ckpt, k, held, "train", root / f"heldout{k}_{tag}", 20)
        m_test = score(ckpt, k, data, "test", root / f"test{k}_{tag}", 60)
        cells = crop_rows(root / f"heldout{k}_{tag}_img", root / f"heldout{k}_{tag}_floor_img", (0, 10)) + \
            crop_rows(root / f"test{k}_{tag}_img", root / f"test{k}_{tag}_floor_img", (0, 30))
        if cells:
            from PIL import Image

            img = Image.fromarray(np.concatenate(cells, 0))
            img.resize((2 * img.width, 2 * img.height), Image.NEAREST).save(root / f"texture{k}_{tag}.png")
        log = run_dir / "scalars.csv"
        steps = int(log.read_text().strip().splitlines()[-1].split(",")[0]) if log.is_file() else None
        rows += [(k, steps, "held-out (training-like)", m_held), (k, steps, "test (extrapolation)", m_test)]
    print("| subject | steps | frames | face PSNR / SSIM | floor face PSNR / SSIM | vs floor (dB) | whole mask PSNR |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for k, steps, what, m in rows:
        f = m.get("floor", {}).get("face", {})
        print(f"| builtin:{k} | {steps if steps is not None else '-'} | {what} | {m['face']['psnr']:.2f} / "
              f"{m['face']['ssim']:.3f} | {f.get('psnr', float('nan')):.2f} / {f.get('ssim', float('nan')):.3f} | "
              f"{m['face']['psnr'] - f.get('psnr', float('nan')):+.2f} | {m['mask']['psnr']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
