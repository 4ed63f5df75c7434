"""The template-only floor: the morphable head itself, posed with each frame's parameters, scored
with exactly the metrics of a trained avatar (evaluate.py).

The head is rasterised with its procedural colours under the synthetic data's lights (or, where the
data carries the subject's albedo on a finer mesh, `synth --texture photo`'s albedo.npz, with those), its
landmarks projected for the keypoint error and its posed mesh compared for the chamfer
distance. On data rendered from the same head (`synth --detail none`) every error is ~0,
which checks the metrics themselves; on data with detail the head lacks, these are the
numbers any avatar trained from this template must beat.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..data.albedo import DenseAlbedo, read_albedo
from ..data.camera import project
from ..data.gt_render import MeshRasterizer
from ..morphable.head import MorphableHead
from ..morphable.spec import HeadSpec
from .evaluate import FramePrediction, evaluate_predictions, keypoint_note, open_eval_split

SUPERSAMPLE = 3  # as the synthetic generator renders: the same head gives the same pixels


class TemplatePredictor:
    """item (a FrameDataset frame) -> FramePrediction of the posed head."""

    def __init__(self, spec: HeadSpec, albedo: DenseAlbedo | None = None):
        self.head = MorphableHead(spec).float()
        self.faces = self.head.faces.numpy()
        self.colors = self.head.colors.numpy()
        self.albedo = albedo
        self._rasterizers: dict[tuple[int, int], MeshRasterizer] = {}

    def _rasterizer(self, H: int, W: int) -> MeshRasterizer:
        if (H, W) not in self._rasterizers:
            self._rasterizers[(H, W)] = MeshRasterizer((H, W), supersample=SUPERSAMPLE)
        return self._rasterizers[(H, W)]

    @torch.no_grad()
    def __call__(self, item: dict) -> FramePrediction:
        H, W = item["mask"].shape
        out = self.head(item["expression"][None].float(), item["pose"][None].float())
        verts = out.vertices[0].numpy()
        world_mat, K = item["world_mat"].float(), item["K"].float()
        if self.albedo is None:
            r = self._rasterizer(H, W).render(verts, self.faces, self.colors, world_mat.numpy(), K.numpy())
        else:
            r = self._rasterizer(H, W).render(self.albedo.vertices(verts), self.albedo.faces,
                                              self.albedo.render_colors, world_mat.numpy(), K.numpy())
        kp = None if out.landmarks is None else project(out.landmarks, world_mat[None], K[None])[0].numpy()
        return FramePrediction(rgb=r.rgb, normal=r.normal, mask=r.mask, keypoints=kp,
                               mesh=lambda: (verts, self.faces))

    def close(self) -> None:
        for r in self._rasterizers.values():
            r.close()
        self._rasterizers.clear()


def evaluate_template(spec: HeadSpec, data_dir: str | Path, split: str = "test", resolution: int | None = None,
                      max_frames: int | None = None, image_dir: str | Path | None = None, progress: bool = True,
                      n_bins: int = 5) -> dict:
    """-> the metrics dict of evaluate.evaluate for the head itself."""
    sp, ds = open_eval_split(data_dir, split, resolution, max_frames, progress)
    predictor = TemplatePredictor(spec, read_albedo(sp.sequences[0].root, spec.faces, spec.num_vertices))
    try:
        return evaluate_predictions(predictor, sp, ds, split, image_dir, progress, n_bins,
                                    keypoint_note=keypoint_note(predictor))
    finally:
        predictor.close()
