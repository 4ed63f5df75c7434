"""Forward deformers of the baselines: a rigid head transform (C-Net) and skinning only (Fwd-Skin)."""
from __future__ import annotations

import torch
from torch import Tensor

from ..deform.base import Deformer
from ..deform.condition import Condition
from ..deform.morphing import MorphingDeformer
from ..deform.search import SearchConfig
from ..fields.deformation import DeformationField
from ..fields.presets import DeformationConfig

HEAD_BONE = 1  # the neck bone carries the whole head (global rotation included)


def rigid_pointwise(x: Tensor, transforms: Tensor, frame: Tensor) -> Tensor:
    """x: [M, 3], transforms: [B, 4, 4], frame: [M] -> T_frame x [M, 3]"""
    T = transforms[0].expand(x.shape[0], 4, 4) if transforms.shape[0] == 1 else transforms[frame]
    return (T[:, :3, :3] @ x[..., None])[..., 0] + T[:, :3, 3]


class RigidHeadDeformer(Deformer):
    """C-Net's deformation: the head bone's rigid transform only; everything non-rigid is left
    to the conditioned geometry and texture. Its inverse is exact, so the search has one candidate."""

    def forward_points(self, x_c: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        return rigid_pointwise(x_c, cond.transforms[:, HEAD_BONE].to(x_c.dtype), frame)

    @torch.no_grad()
    def search_points(self, x_d: Tensor, frame: Tensor, cond: Condition,
                      init: Tensor | None = None) -> tuple[Tensor, Tensor]:
        inv = torch.linalg.inv(cond.transforms[:, HEAD_BONE].detach().to(x_d.dtype))
        x_c = rigid_pointwise(x_d, inv, frame)
        return x_c[:, None], torch.ones(x_d.shape[0], 1, dtype=torch.bool, device=x_d.device)


class SkinningOnlyDeformer(MorphingDeformer):
    """Fwd-Skin (SNARF): x_d = LBS(x_c, W(x_c)); the blendshape fields are held at zero.

    It is the morphing deformer with E = P = 0 frozen, so the correspondence search, baking and
    the fast path are shared; expression and pose correctives come from the conditioned geometry.
    """

    def __init__(self, search: SearchConfig | None = None, cfg: DeformationConfig | None = None):
        field = DeformationField(cfg)
        for p in field.blendshapes.parameters():
            p.requires_grad_(False)
        super().__init__(field=field, search=search)
