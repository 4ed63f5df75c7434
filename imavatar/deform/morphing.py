"""IMAvatar's deformer: forward morphing with learned E, P, W fields (Eq. 5)."""
from __future__ import annotations

import torch
from torch import Tensor

from ..fields.deformation import DeformationField, DeformationOutputs
from ..fields.presets import DeformationConfig
from .base import Deformer
from .condition import Condition
from .search import SearchConfig, blended_rotation_inverse, seeds_from_bones, solve_correspondences


def skin_pointwise(x: Tensor, W: Tensor, transforms: Tensor, frame: Tensor) -> Tensor:
    """Linear blend skinning of points that may belong to different frames.

    x: [M, 3], W: [M, J], transforms: [B, J, 4, 4], frame: [M] -> [M, 3]
    Same value as lbs.skin_points, written as one dense product (no per-point 4x4
    gather or tiny matmuls), which is what makes the search affordable on a CPU.
    """
    B, J = transforms.shape[:2]
    M = x.shape[0]
    A = transforms[:, :, :3, :].reshape(B * J, 12)
    if B == 1:
        T = W @ A  # [M, 12]
    else:
        # scatter the weights into the point's frame block, so one product blends all frames' bones
        cols = frame[:, None] * J + torch.arange(J, device=W.device)
        T = W.new_zeros(M, B * J).scatter(1, cols, W) @ A
    T = T.reshape(M, 3, 4)
    return (T[..., :3] * x[:, None, :]).sum(-1) + T[..., 3]


def morph_pointwise(x_c: Tensor, bases: Tensor, W: Tensor, coeffs: Tensor, transforms: Tensor,
                    frame: Tensor) -> Tensor:
    """Eq. 5 for points that may belong to different frames; same value as lbs.morph_points.

    x_c: [M, 3], bases: [M, 86, 3] (E then P), W: [M, J], coeffs: [B, 86] (expression then
    pose feature), transforms: [B, J, 4, 4], frame: [M] -> x_d [M, 3]
    """
    c = coeffs[0].expand(x_c.shape[0], -1) if coeffs.shape[0] == 1 else coeffs[frame]
    return skin_pointwise(x_c + (bases * c[:, :, None]).sum(1), W, transforms, frame)


class MorphingDeformer(Deformer):
    """x_d = LBS(x_c + B_P(theta; P(x_c)) + B_E(psi; E(x_c)), J(psi), theta, W(x_c))."""

    def __init__(self, field: DeformationField | None = None, search: SearchConfig | None = None,
                 cfg: DeformationConfig | None = None):
        super().__init__()
        self.field = field if field is not None else DeformationField(cfg)
        self.search_cfg = search or SearchConfig()

    def forward_with_fields(self, x_c: Tensor, frame: Tensor, cond: Condition) -> tuple[Tensor, DeformationOutputs]:
        """x_c: [M, 3], frame: [M] -> x_d [M, 3] and the fields at x_c"""
        out = self.field(x_c)
        coeffs = torch.cat([cond.expression, cond.pose_feature], -1).to(x_c.dtype)
        return morph_pointwise(x_c, out.bases, out.W, coeffs, cond.transforms.to(x_c.dtype), frame), out

    def forward_points(self, x_c: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        coeffs = torch.cat([cond.expression, cond.pose_feature], -1).to(x_c.dtype)
        offset, W = self.field.blended(x_c, coeffs, frame)
        return skin_pointwise(x_c + offset, W, cond.transforms.to(x_c.dtype), frame)

    def point_fields(self, x_c: Tensor) -> dict:
        out = self.field(x_c)
        return {"E": out.E, "P": out.P, "W": out.W}

    @torch.no_grad()
    def bake(self, x_c: Tensor) -> dict:
        out = self.field(x_c)
        return {"x_c": x_c.detach(), "bases": out.bases, "W": out.W}

    def forward_baked(self, baked: dict, frame: Tensor, cond: Condition) -> Tensor:
        coeffs = torch.cat([cond.expression, cond.pose_feature], -1).to(baked["x_c"].dtype)
        return morph_pointwise(baked["x_c"], baked["bases"], baked["W"], coeffs,
                               cond.transforms.to(baked["x_c"].dtype), frame)

    @torch.no_grad()
    def search_points(self, x_d: Tensor, frame: Tensor, cond: Condition,
                      init: Tensor | None = None) -> tuple[Tensor, Tensor]:
        x0 = seeds_from_bones(x_d, cond.init_transforms[frame]) if init is None else init
        transforms = cond.transforms.detach()

        def jinv(x: Tensor, frm: Tensor) -> Tensor:
            return blended_rotation_inverse(self.field.skinning_weights(x), transforms[frm])

        return solve_correspondences(lambda x, frm: self.forward_points(x, frm, cond), jinv, x_d, frame, x0,
                                     self.search_cfg)
