"""Validation renders: RGB | normals | GT side by side."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ..models.losses import psnr
from ..render.renderer import render_image


def normals_to_rgb(normal: torch.Tensor, mask: torch.Tensor) -> np.ndarray:
    """Camera-frame unit normals [H, W, 3] -> uint8 image, white background."""
    img = (normal * 0.5 + 0.5).clamp(0, 1)
    img = torch.where(mask[..., None], img, torch.ones_like(img))
    return (img.cpu().numpy() * 255).round().astype(np.uint8)


def to_uint8(rgb: torch.Tensor) -> np.ndarray:
    return (rgb.clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)


def masked_psnr(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> float:
    """PSNR (dB) of pred [H, W, 3] against gt over the pixels of mask [H, W] (nan when it is empty)."""
    if not mask.any():
        return float("nan")
    mask = mask.to(pred.device)
    return float(psnr(pred.clamp(0, 1)[mask], gt.to(pred.device)[mask]))


def save_validation_image(avatar, renderer, cond, world_mat: torch.Tensor, item: dict, path: Path) -> float:
    """Writes prediction | normals | GT of one frame to `path`; returns the PSNR over the frame's mask."""
    H, W = item["mask"].shape
    out = render_image(avatar, cond, world_mat, item["K"], H, W, renderer=renderer)
    row = np.concatenate([to_uint8(out["rgb"]), normals_to_rgb(out["normal"], out["mask"]),
                          to_uint8(item["image"])], 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(row).save(path)
    return masked_psnr(out["rgb"], item["image"], item["mask"])
