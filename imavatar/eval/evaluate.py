"""Evaluate a trained avatar on a split: image, normal, keypoint and mesh metrics per frame.

Metrics follow the paper (Sec. 4.3): image similarity on the face interior (convex hull of
the 68 GT keypoints) and on the whole GT mask, the angular error of deformed-space normals
against GT normal maps, the keypoint error of the avatar's own geometry (the morphable
head's canonical landmarks carried through the learned deformation, projected), the
silhouette IoU of the model's mask against the GT mask, and, where GT meshes exist, chamfer
distance of the posed extracted mesh (the frame's own level set for avatars whose geometry is
extracted per condition). Avatars without a correspondence to the
template's landmarks (a `keypoint_note` saying why) get no keypoint error.
Where the data has semantic maps (data/semantics.py), PSNR and normal error are also measured per
class (skin, hair, ...): the template has no hair or clothing, so the classes say where an avatar
gains on it and where it does not.
Any model that gives a FramePrediction per frame is scored by the same code (template.py:
the morphable head itself, the floor an avatar must beat).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import trimesh
from PIL import Image
from tqdm import tqdm

from ..data import semantics as sem
from ..data.camera import keypoints_to_pixels, project
from ..data.dataset import FrameDataset
from ..data.locate import open_split
from ..extract.avatar_mesh import AvatarGeometry
from ..render.renderer import render_image
from ..methods import make_renderer
from . import image_metrics as im
from .binning import bin_metrics, frame_scalars, mean_metrics
from .geometry_metrics import compare_meshes, keypoint_error_px
from .regions import class_regions, face_interior_mask, normal_angular_error_deg, silhouette_iou

IMAGE_METRICS = ("l1", "psnr", "ssim", "lpips")
MIN_CLASS_PIXELS = 20  # a class with fewer GT pixels in a frame is left out of it: a handful of pixels is noise


def _image_metrics(pred: np.ndarray, gt: np.ndarray, region: np.ndarray, where: str) -> dict:
    if not region.any():
        return {k: None for k in IMAGE_METRICS}
    return {"l1": im.l1(pred, gt, region, context=where), "psnr": im.psnr(pred, gt, region, context=where),
            "ssim": im.ssim(pred, gt, region, context=where), "lpips": im.lpips_or_none(pred, gt, region)}


def keypoint_note(avatar) -> str | None:
    """Why an avatar gets no keypoint error (a method without landmark correspondence, a head
    without a landmark embedding), or None when it gets one."""
    note = getattr(avatar, "keypoint_note", None)
    if note is None and not avatar.head.spec.has_landmarks:
        note = avatar.head.spec.missing_landmarks("the keypoint error")
    return note


@torch.no_grad()
def avatar_keypoints(avatar, cond, world_mat: torch.Tensor, K: torch.Tensor) -> torch.Tensor | None:
    """The head's 68 canonical landmarks moved by the learned deformation and projected: [68, 2] pixels;
    None for avatars without such a correspondence (see their keypoint_note)."""
    if keypoint_note(avatar) is not None:
        return None
    head = avatar.head
    lmk_c = head.landmarks(head.canonical_mesh()[None])  # [1, 68, 3]
    lmk_d = avatar.deformer.forward_map(lmk_c.to(avatar.dtype), cond)
    return project(lmk_d, world_mat[None].to(lmk_d), K[None].to(lmk_d))[0]


@dataclass
class FramePrediction:
    """What a model shows of one frame; every evaluated model (avatar, template) gives one."""

    rgb: np.ndarray  # [H, W, 3] float in [0, 1]
    normal: np.ndarray  # [H, W, 3] unit deformed-space normals, camera frame
    mask: np.ndarray  # [H, W] bool, where the model has a surface
    keypoints: np.ndarray | None  # [68, 2] pixels; None when the model has no landmark correspondence
    mesh: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None  # -> posed (verts [V, 3], faces [F, 3])


def open_eval_split(data_dir: str | Path, split: str, resolution: int | None, max_frames: int | None,
                    progress: bool) -> tuple:
    """The split (every frame, or at most max_frames evenly spaced) and its dataset."""
    sp = open_split(data_dir, split)
    if max_frames is not None and len(sp.items) > max_frames:
        step = int(np.ceil(len(sp.items) / max_frames))
        sp.items = sp.items[::step]
    ds = FrameDataset(sp, resolution=resolution, cache=False, progress=progress)  # one pass: nothing to cache
    return sp, ds


def frame_metrics(pred: FramePrediction, item: dict, where: str, mesh_path: Path | None) -> dict:
    """Every per-frame metric of one prediction against the frame's ground truth."""
    H, W = item["mask"].shape
    gt = item["image"].numpy()
    kp_px = keypoints_to_pixels(item["keypoints"][:68], H, W).numpy()
    face = face_interior_mask(kp_px, H, W, context=where)
    row = {f"face_{k}": v for k, v in _image_metrics(pred.rgb, gt, face, where).items()}
    row.update({f"mask_{k}": v for k, v in _image_metrics(pred.rgb, gt, item["mask"].numpy(), where).items()})
    if "normal" in item:
        region = face & item["normal_mask"].numpy() & pred.mask
        row["normal_error_deg"] = (normal_angular_error_deg(pred.normal, item["normal"].numpy(), region,
                                                            context=where) if region.any() else None)
    row["keypoint_error_px"] = (None if pred.keypoints is None else
                                keypoint_error_px(pred.keypoints, kp_px, context=where))
    row["silhouette_iou"] = silhouette_iou(pred.mask, item["mask"].numpy(), context=where)
    if "semantic" in item:
        row.update(class_metrics(pred, item, where))
    if pred.mesh is not None and mesh_path is not None and mesh_path.is_file():
        gt_mesh = trimesh.load(mesh_path, process=False)
        verts, faces = pred.mesh()
        geo = compare_meshes(verts, faces, gt_mesh.vertices, gt_mesh.faces, n_samples=20000, context=where)
        row["chamfer"], row["normal_consistency"] = geo["chamfer"], geo["normal_consistency"]
    return row


def class_metrics(pred: FramePrediction, item: dict, where: str) -> dict:
    """Per foreground class with at least MIN_CLASS_PIXELS GT pixels in the frame: class_<name>_pixels,
    class_<name>_psnr over those pixels and, with GT normals, class_<name>_normal_error_deg where the model
    has a surface too. item["semantic"]: [H, W] classes of data/semantics.py."""
    gt = item["image"].numpy()  # [H, W, 3]
    regions = class_regions(item["semantic"].numpy(), item["mask"].numpy(), MIN_CLASS_PIXELS, context=where)
    row = {}
    for name, region in regions.items():  # region: [H, W] bool
        row[f"class_{name}_pixels"] = int(region.sum())
        row[f"class_{name}_psnr"] = im.psnr(pred.rgb, gt, region, context=where)
        if "normal" in item:
            both = region & item["normal_mask"].numpy() & pred.mask
            row[f"class_{name}_normal_error_deg"] = (normal_angular_error_deg(
                pred.normal, item["normal"].numpy(), both, context=where) if both.any() else None)
    return row


def class_summary(rows: list[dict], means: dict) -> dict:
    """Per foreground class {psnr, normal_error_deg, frames}: means over the frames that show the class
    (None and 0 frames where none does). rows: the per-frame metric dicts; means: their mean_metrics."""
    return {name: {"psnr": means.get(f"class_{name}_psnr"),
                   "normal_error_deg": means.get(f"class_{name}_normal_error_deg"),
                   "frames": sum(1 for r in rows if f"class_{name}_pixels" in r)} for name in sem.FOREGROUND}


def has_semantic(ds: FrameDataset) -> bool:
    """Whether any sequence of the dataset has semantic maps (and its items a "semantic" class map)."""
    return any(sem.FOLDER in folders for folders in ds.extras)


def evaluate_predictions(predict: Callable[[dict], FramePrediction], sp, ds, split: str = "test",
                         image_dir: str | Path | None = None, progress: bool = True, n_bins: int = 5,
                         keypoint_note: str | None = None) -> dict:
    """Run `predict(item)` on every frame of the split, score it, summarise (see summarize)."""
    per_frame = []
    for i in tqdm(range(len(ds)), desc=f"eval {split}", disable=not progress):
        item = ds[i]
        seq, f = sp.frame(i)
        where = seq.where(f)
        pred = predict(item)
        row = {"index": i, "frame": where}
        row.update(frame_metrics(pred, item, where, seq.extra_path(f, "mesh", ".ply")))
        per_frame.append(row)
        if image_dir is not None:
            _save_pair(Path(image_dir) / f"{i:05d}.png", pred, item["image"].numpy())
    return summarize(per_frame, sp, ds, n_bins, keypoint_note=keypoint_note)


def evaluate(trained, data_dir: str | Path, split: str = "test", resolution: int | None = None,
             method: str = "fast", mesh_resolution: int = 128, max_frames: int | None = None,
             image_dir: str | Path | None = None, progress: bool = True, n_bins: int = 5) -> dict:
    """-> {face, mask, normal_error_deg, keypoint_error_px, silhouette_iou, chamfer, classes, frames, per_frame,
    bins} (see summarize)"""
    avatar = trained.avatar
    dev = avatar.device
    sp, ds = open_eval_split(data_dir, split, resolution, max_frames, progress)
    renderer = make_renderer(avatar, method, trained.tracer)
    has_meshes = any(seq.has_folder("mesh") for seq in sp.sequences)
    geometry = AvatarGeometry(avatar, mesh_resolution) if has_meshes else None

    def predict(item: dict) -> FramePrediction:
        H, W = item["mask"].shape
        expr, pose = item["expression"][None].to(dev), item["pose"][None].to(dev)
        cond = avatar.condition(expr, pose)
        out = render_image(avatar, cond, item["world_mat"], item["K"], H, W, renderer=renderer)
        kp = avatar_keypoints(avatar, cond, item["world_mat"].to(dev), item["K"].to(dev))

        def mesh() -> tuple[np.ndarray, np.ndarray]:
            posed = geometry.posed(cond)
            return posed.vertices, posed.faces

        return FramePrediction(rgb=out["rgb"].clamp(0, 1).cpu().numpy(), normal=out["normal"].cpu().numpy(),
                               mask=out["mask"].cpu().numpy(), keypoints=None if kp is None else kp.cpu().numpy(),
                               mesh=mesh if geometry is not None else None)

    return evaluate_predictions(predict, sp, ds, split, image_dir, progress, n_bins, keypoint_note=keypoint_note(avatar))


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
        "silhouette_iou": means.get("silhouette_iou"),
        "chamfer": means.get("chamfer"),
        "normal_consistency": means.get("normal_consistency"),
        "classes": class_summary(numeric, means) if has_semantic(ds) else {},  # {} where the data has no semantic maps
        "frames": len(per_frame),
        "resolution": list(ds.output_size(0)),
        "lpips_note": im.lpips_unavailable_reason(),
        "bins": bins,
        "per_frame": [dict(r, frame=p["frame"]) for r, p in zip(numeric, per_frame)],
    }


def _save_pair(path: Path, pred: FramePrediction, gt: np.ndarray) -> None:
    normal = np.where(pred.mask[..., None], pred.normal * 0.5 + 0.5, 1.0)
    row = np.concatenate([pred.rgb, np.clip(normal, 0, 1), gt], 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray((row * 255).round().astype(np.uint8)).save(path)
