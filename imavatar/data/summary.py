"""A readable summary of a loaded sequence (what `imavatar check` prints)."""
from __future__ import annotations

import numpy as np

from ..morphable.spec import JOINT_NAMES
from . import images as io
from . import semantics as sem
from .format import EXTRA_FOLDERS, Sequence


def summarize(seq: Sequence, mask_stats: bool = True) -> dict:
    """Frames, resolution, intrinsics, expression-norm and per-joint pose ranges, notes."""
    expr = np.stack([f.expression for f in seq.frames]).astype(np.float64)
    pose = np.stack([f.pose for f in seq.frames]).astype(np.float64).reshape(len(seq), len(JOINT_NAMES), 3)
    norms = np.linalg.norm(expr, axis=1)
    mags = np.linalg.norm(pose, axis=2)
    notes = list(seq.notes)
    out = {
        "name": seq.name,
        "path": str(seq.root),
        "frames": len(seq),
        "resolution": seq.resolution,
        "intrinsics": seq.intrinsics.tolist(),
        "intrinsics_variant": seq.intrinsics_variant,
        "keypoints": sorted({f.flame_keypoints.shape[0] for f in seq.frames}),
        "expression_norm": [float(norms.min()), float(norms.mean()), float(norms.max())],
        "pose": {name: {"magnitude": [float(mags[:, j].min()), float(mags[:, j].max())],
                        "min": pose[:, j].min(0).tolist(), "max": pose[:, j].max(0).tolist()}
                 for j, name in enumerate(JOINT_NAMES)},
        "extras": [d for d in (*EXTRA_FOLDERS, "mesh", sem.FOLDER) if seq.has_folder(d)],
        "image_numbers": [min(f.image_number for f in seq.frames), max(f.image_number for f in seq.frames)],
    }
    if mask_stats:
        cover = np.array([(io.read_mask(seq.mask_path(i), seq.where(i)) > io.MASK_THRESHOLD).mean()
                          for i in range(len(seq))])
        out["mask_coverage"] = [float(cover.min()), float(cover.mean()), float(cover.max())]
        empty = np.where(cover == 0)[0]
        if len(empty):
            notes.append(f"{len(empty)} frame(s) have an empty mask (first: frame {int(empty[0])})")
        full = np.where(cover == 1)[0]
        if len(full):
            notes.append(f"{len(full)} frame(s) have a mask covering the whole image (first: frame {int(full[0])})")
    if mask_stats and seq.has_folder(sem.FOLDER):  # a few frames tell what the classes cover
        picks = np.unique(np.linspace(0, len(seq) - 1, min(len(seq), 8)).round().astype(int))
        maps = np.concatenate([sem.read_semantic(seq.extra_path(int(i), sem.FOLDER, sem.SUFFIX), seq.where(int(i))).ravel()
                               for i in picks])
        out["classes"] = sem.class_fractions(maps)
    out["notes"] = notes
    return out


def format_summary(s: dict) -> str:
    """The summary as aligned text lines."""
    res = s["resolution"]
    lines = [
        f"sequence {s['name']}  ({s['path']})",
        f"  frames       {s['frames']} (image numbers {s['image_numbers'][0]}..{s['image_numbers'][1]})",
        f"  resolution   {f'{res[1]}x{res[0]}' if res else 'not checked'}",
        "  intrinsics   -fx/S={:.4f} fy/S={:.4f} cx/S={:.4f} cy/S={:.4f} ({})".format(
            *s["intrinsics"], s["intrinsics_variant"]),
        f"  keypoints    {'/'.join(map(str, s['keypoints']))} per frame",
        "  expression   |psi| min {:.3f}  mean {:.3f}  max {:.3f}".format(*s["expression_norm"]),
        "  pose (rad)   joint    |theta| range      per-axis min .. max",
    ]
    for name, p in s["pose"].items():
        lo = ", ".join(f"{v:+.3f}" for v in p["min"])
        hi = ", ".join(f"{v:+.3f}" for v in p["max"])
        lines.append(f"               {name:7s}  {p['magnitude'][0]:.3f}..{p['magnitude'][1]:.3f}   "
                     f"({lo}) .. ({hi})")
    if "mask_coverage" in s:
        lines.append("  mask         foreground fraction min {:.3f}  mean {:.3f}  max {:.3f}".format(*s["mask_coverage"]))
    lines.append(f"  extras       {', '.join(s['extras']) if s['extras'] else 'none'}")
    if s.get("classes"):
        lines.append("  classes      " + "  ".join(f"{k} {v:.1%}" for k, v in s["classes"].items() if v > 0)
                     + " of the foreground")
    if s["notes"]:
        lines.append("  problems found:")
        lines.extend(f"    - {n}" for n in s["notes"])
    else:
        lines.append("  problems found: none")
    return "\n".join(lines)
