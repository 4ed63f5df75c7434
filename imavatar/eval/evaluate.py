"""Evaluate a trained avatar on a split: image, normal, keypoint and mesh metrics per frame.

Metrics follow the paper (Sec. 4.3): image similarity on the face interior (convex hull of
the 68 GT keypoints) and on the whole GT mask, the angular error of deformed-space normals
against GT normal maps, the keypoint error of the avatar's own geometry (the morphable
head's canonical landmarks carried through the learned deformation, projected), and,
where GT meshes exist, chamfer distance of the posed extracted mesh (the frame's own level set
for avatars whose geometry is extracted per condition). Avatars without a correspondence to the
template's landmarks (a `keypoint_note` saying why) get no keypoint error.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh
from PIL import Image
from tqdm import tqdm

from ..data.camera import keypoints_to_pixels, project
from ..data.dataset import FrameDataset
from ..data.locate import open_split
from ..extract.avatar_mesh import AvatarGeometry
from ..render.renderer import render_image
from ..train.model_io import make_renderer
from . import image_metrics as im
from .binning import bin_metrics, frame_scalars, mean_metrics
from .geometry_metrics import compare_meshes, keypoint_error_px
from .regions import face_interior_mask, normal_angular_error_deg

IMAGE_METRICS = ("l1", "psnr", "ssim", "lpips")


def _image_metrics(pred: np.ndarray, gt: np.ndarray, region: np.ndarray, where: str) -> dict:
    if not region.any():
        return {k: None for k in IMAGE_METRICS}
    return {"l1": im.l1(pred, gt, region, context=where), "psnr": im.psnr(pred, gt, region, context=where),
            "ssim": im.ssim(pred, gt, region, context=where), "lpips": im.lpips_or_none(pred, gt, region)}


@torch.no_grad()
def avatar_keypoints(avatar, cond, world_mat: torch.Tensor, K: torch.Tensor) -> torch.Tensor | None:
    """The head's 68 canonical landmarks moved by the learned deformation and projected: [68, 2] pixels;
    None for avatars without such a correspondence (see their keypoint_note)."""
    if getattr(avatar, "keypoint_note", None) is not None:
        return None
    head = avatar.head
    lmk_c = head.landmarks(head.canonical_mesh()[None])  # [1, 68, 3]
    lmk_d = avatar.deformer.forward_map(lmk_c.to(avatar.dtype), cond)
    return project(lmk_d, world_mat[None].to(lmk_d), K[None].to(lmk_d))[0]


def evaluate(trained, data_dir: str | Path, split: str = "test", resolution: int | None = None,
             method: str = "fast", mesh_resolution: int = 128, max_frames: int | None = None,
             image_dir: str | Path | None = None, progress: bool = True, n_bins: int = 5) -> dict:
    """-> {face, mask, normal_error_deg, keypoint_error_px, chamfer, frames, per_frame, bins}"""
    avatar = trained.avatar
    dev = avatar.device
    sp = open_split(data_dir, split)
    if max_frames is not None and len(sp.items) > max_frames:
        step = int(np.ceil(len(sp.items) / max_frames))
        sp.items = sp.items[::step]
    ds = FrameDataset(sp, resolution=resolution, cache=False, progress=progress)  # one pass: nothing to cache
    renderer = make_renderer(avatar, method, trained.tracer)
    has_meshes = any(seq.has_folder("mesh") for seq in sp.sequences)
    geometry = AvatarGeometry(avatar, mesh_resolution) if has_meshes else None
    per_frame = []
    for i in tqdm(range(len(ds)), desc=f"eval {split}", disable=not progress):
        item = ds[i]
        seq, f = sp.frame(i)
        where = seq.where(f)
        H, W = item["mask"].shape
        expr, pose = item["expression"][None].to(dev), item["pose"][None].to(dev)
        cond = avatar.condition(expr, pose)
        out = render_image(avatar, cond, item["world_mat"], item["K"], H, W, renderer=renderer)
        pred = out["rgb"].clamp(0, 1).cpu().numpy()
        gt = item["image"].numpy()
        kp_px = keypoints_to_pixels(item["keypoints"][:68], H, W)
        face = face_interior_mask(kp_px.numpy(), H, W, context=where)
        row = {"index": i, "frame": where}
        row.update({f"face_{k}": v for k, v in _image_metrics(pred, gt, face, where).items()})
        row.update({f"mask_{k}": v for k, v in _image_metrics(pred, gt, item["mask"].numpy(), where).items()})
        if "normal" in item:
            region = face & item["normal_mask"].numpy() & out["mask"].cpu().numpy()
            row["normal_error_deg"] = (normal_angular_error_deg(out["normal"].cpu().numpy(), item["normal"].numpy(),
                                                                region, context=where) if region.any() else None)
        pred_kp = avatar_keypoints(avatar, cond, item["world_mat"].to(dev), item["K"].to(dev))
        row["keypoint_error_px"] = (None if pred_kp is None else
                                    keypoint_error_px(pred_kp.cpu().numpy(), kp_px.numpy(), context=where))
        mesh_path = seq.extra_path(f, "mesh", ".ply")
        if geometry is not None and mesh_path.is_file():
            gt_mesh = trimesh.load(mesh_path, process=False)
            posed = geometry.posed(cond)
            geo = compare_meshes(posed.vertices, posed.faces, gt_mesh.vertices, gt_mesh.faces, n_samples=20000,
                                 context=where)
            row["chamfer"], row["normal_consistency"] = geo["chamfer"], geo["normal_consistency"]
        per_frame.append(row)
        if image_dir is not None:
            _save_pair(Path(image_dir) / f"{i:05d}.png", pred, gt, out)
    return summarize(per_frame, sp, ds, n_bins, keypoint_note=getattr(avatar, "keypoint_note", None))


def summarize(per_frame: list[dict], sp, ds, n_bins: int = 5, keypoint_note: str | None = None) -> dict:
    numeric = [{k: v for k, v in r.items() if k not in ("index", "frame")} for r in per_frame]
    means = mean_metrics(numeric)
    frames = [sp.frame(i) for i in range(len(sp))]
    expr = np.stack([s.frames[f].expression for s, f in frames])
    pose = np.stack([s.frames[f].pose for s, f in frames])
    scalars = frame_scalars(expr, pose)
    for r, i in zip(numeric, range(len(numeric))):
        r.update({k: float(v[i]) for k, v in scalars.items()})
    bins = {name: bin_metrics(numeric, values, n_bins) for name, values in scalars.items()}
    return {
        "face": {k: means.get(f"face_{k}") for k in IMAGE_METRICS},
        "mask": {k: means.get(f"mask_{k}") for k in IMAGE_METRICS},
        "normal_error_deg": means.get("normal_error_deg"),
        "keypoint_error_px": means.get("keypoint_error_px"),
        "keypoint_note": keypoint_note,  # why keypoint_error_px is missing, when it is
        "chamfer": means.get("chamfer"),
        "normal_consistency": means.get("normal_consistency"),
        "frames": len(per_frame),
        "resolution": list(ds.output_size(0)),
        "lpips_note": im.lpips_unavailable_reason(),
        "bins": bins,
        "per_frame": [dict(r, frame=p["frame"]) for r, p in zip(numeric, per_frame)],
    }


def _save_pair(path: Path, pred: np.ndarray, gt: np.ndarray, out: dict) -> None:
    normal = torch.where(out["mask"][..., None], out["normal"] * 0.5 + 0.5, torch.ones_like(out["normal"]))
    row = np.concatenate([pred, normal.clamp(0, 1).cpu().numpy(), gt], 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray((row * 255).round().astype(np.uint8)).save(path)
