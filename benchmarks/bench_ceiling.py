"""What the geometry targets ask of an avatar: the floor, the untrained start and the ceilings by layer.

    python benchmarks/bench_ceiling.py [--subjects builtin:0,builtin:1001,builtin:1002] [--eval-frames 12]

For each subject (synthesised at 128 px with `--detail full`, cached in --data-dir) it scores, on the
extrapolation test split, with no training at all:
  - the template only (the morphable head posed with each frame's parameters: the floor);
  - the untrained avatar of the default recipe (the template's sdf and E, P, W on their grids);
  - the ceilings (eval/ceiling.py): that avatar with its canonical sdf replaced by the subject's surface
    with none of its layers (the dense base head), only the identity layer, only relief and hair, all;
  - the gap between the ground truth's own normals and any smooth surface's: the renderer shades and
    writes the normals of the posed mesh interpolated over each triangle (data/gt_render.py), which no
    smooth surface has; the angle to the normals of the mesh's Loop-smoothed surface (2 levels, at the
    closest point; eval/geometry_metrics.py: shading_normal_gap) over the face's triangles (those of the vertices the identity layer moves), mean and median.
The normal target of the geometry issue (0.7x the floor) is printed beside: the layers whose ceiling
lies above it are the ones an avatar that learned only them would still miss it with.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def posed_gap(subject, expression, pose) -> dict:
    """subject (DetailedHead), one frame's expression [50] and pose [15] -> the shading-normal gap of its
    posed mesh over the face's triangles (those of the vertices the identity layer moves)."""
    import torch

    from imavatar.eval.geometry_metrics import shading_normal_gap

    with torch.no_grad():
        verts = subject(torch.as_tensor(expression, dtype=torch.float32)[None],
                        torch.as_tensor(pose, dtype=torch.float32)[None]).vertices[0]
    faces = subject.faces.numpy()
    return shading_normal_gap(verts.double().numpy(), faces, (subject.layers.identity != 0)[faces].all(1))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--subjects", default="builtin:0,builtin:1001,builtin:1002")
    p.add_argument("--eval-frames", type=int, default=12)
    p.add_argument("--gap-frames", type=int, default=3, help="test frames the shading-normal gap is measured on")
    p.add_argument("--data-dir", default="benchmarks/_data/ceiling")
    p.add_argument("--json")
    args = p.parse_args()

    from imavatar.data.locate import open_split
    from imavatar.data.synth import SynthConfig, generate
    from imavatar.eval.ceiling import LAYER_SETS, layer_ceilings
    from imavatar.eval.detail_fit import detailed_subject
    from imavatar.eval.evaluate import evaluate
    from imavatar.eval.template import evaluate_template
    from imavatar.morphable.subject import resolve_subject
    from imavatar.train.config import TrainConfig
    from imavatar.train.model_io import load_trained_avatar
    from imavatar.train.trainer import Trainer

    results = {}
    for name in [s.strip() for s in args.subjects.split(",") if s.strip()]:
        data = Path(args.data_dir) / name.replace(":", "_")
        if not (data / "test" / "flame_params.json").is_file():
            generate(data, resolve_subject(name), SynthConfig(resolution=128, detail="full"), overwrite=True,
                     progress=False)
        split = open_split(data, "test")
        subject = detailed_subject(split)
        spec = resolve_subject(name)
        row = {"template only": evaluate_template(spec, data, "test", max_frames=args.eval_frames,
                                                  progress=False)["normal_error_deg"]}
        trainer = Trainer(data, data / "untrained", TrainConfig(val_every=10**9, ckpt_every=10**9), progress=False)
        trainer.save()
        trained = load_trained_avatar(trainer.ckpt_path)
        trainer.close()
        row["untrained avatar"] = evaluate(trained, data, "test", max_frames=args.eval_frames,
                                           progress=False)["normal_error_deg"]
        for layers, avatar in layer_ceilings(trained, subject, tuple(LAYER_SETS)).items():
            row[f"ceiling: {layers}"] = evaluate(avatar, data, "test", max_frames=args.eval_frames,
                                                 progress=False)["normal_error_deg"]
        frames = [split.frame(i) for i in np.linspace(0, len(split) - 1, args.gap_frames).round().astype(int)]
        gaps = [posed_gap(subject, seq.frames[f].expression, seq.frames[f].pose) for seq, f in frames]
        row["shading gap mean"] = float(np.mean([g["mean_deg"] for g in gaps]))
        row["shading gap median"] = float(np.mean([g["median_deg"] for g in gaps]))
        row["target (0.7x floor)"] = 0.7 * row["template only"]
        results[name] = row
        print(f"{name}: " + json.dumps(row), file=sys.stderr)

    columns = list(next(iter(results.values())))
    print("face normal error on the test split, deg (no training)")
    print(f"{'':>22} " + " ".join(f"{s:>14}" for s in results))
    for c in columns:
        print(f"{c:>22} " + " ".join(f"{results[s][c]:>14.2f}" for s in results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
