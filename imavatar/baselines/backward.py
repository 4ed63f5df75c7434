"""Backward deformers (B-Morph, D-Net): the network maps deformed points to canonical space.

Tracing needs no root finding: a deformed point's only correspondence is b(x_d). The
forward direction that the fast path, the mesh views and the keypoints need is the
inverse of b, found by Broyden from a rigid guess; where autograd is on it carries
the exact implicit derivative, d x_d = -(db/dx_d)^-1 (db/dparams dparams - dx_c), so the
tracer's surface gradients (Eq. 10) equal differentiating through the backward warp.
"""
from __future__ import annotations

from abc import abstractmethod

import torch
from torch import Tensor

from ..deform.base import Deformer
from ..deform.broyden import broyden
from ..deform.condition import Condition
from ..fields.presets import DeformationConfig
from ..morphable.spec import N_EXPR, N_JOINTS, N_POSE_FEATURES
from ..render.implicit_grad import implicit_step
from .conditioning import ConditionedMLP, frame_code
from .forward import HEAD_BONE, rigid_pointwise

N_BASES = N_EXPR + N_POSE_FEATURES


def per_point(t: Tensor, frame: Tensor, n: int) -> Tensor:
    """Row of each point's frame: t [B, ...], frame [n] -> [n, ...]"""
    return t[0].expand(n, *t.shape[1:]) if t.shape[0] == 1 else t[frame]


def blended_transforms(W: Tensor, transforms: Tensor, frame: Tensor) -> Tensor:
    """sum_j W_j T_j per point: W [M, J], transforms [B, J, 4, 4], frame [M] -> [M, 3, 4]"""
    T = per_point(transforms[:, :, :3, :], frame, W.shape[0])  # [M, J, 3, 4]
    return torch.einsum("mj,mjrc->mrc", W, T)


def inverse_skin(x_d: Tensor, T: Tensor) -> Tensor:
    """Inverse of a blended bone transform: x_d [M, 3], T [M, 3, 4] -> R^-1 (x_d - t) [M, 3]"""
    return torch.linalg.solve(T[:, :, :3], (x_d - T[:, :, 3])[..., None])[..., 0]


class BackwardDeformer(Deformer):
    forward_steps = 15
    forward_tol = 1e-5

    @abstractmethod
    def backward_points(self, x_d: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        """b: x_d [M, 3] -> x_c [M, 3], differentiable"""

    def forward_guess(self, x_c: Tensor, frame: Tensor, cond: Condition) -> tuple[Tensor, Tensor]:
        """Start of the forward solve: the head bone's rigid motion, x_d0 [M, 3], and its
        rotation as the initial inverse Jacobian of b [M, 3, 3] (b ~ R^-1 (x - t))."""
        T = cond.transforms[:, HEAD_BONE].detach().to(x_c.dtype)
        return rigid_pointwise(x_c, T, frame), per_point(T[:, :3, :3], frame, x_c.shape[0]).clone()

    @torch.no_grad()
    def search_points(self, x_d: Tensor, frame: Tensor, cond: Condition,
                      init: Tensor | None = None) -> tuple[Tensor, Tensor]:
        x_c = self.backward_points(x_d, frame, cond.detach())
        return x_c[:, None], torch.isfinite(x_c).all(-1)[:, None]

    def forward_points(self, x_c: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        with torch.no_grad():
            xc = x_c.detach()
            c = cond.detach()
            x0, J0 = self.forward_guess(xc, frame, c)
            res = broyden(lambda x, i: self.backward_points(x, frame[i], c) - xc[i], x0, J0,
                          self.forward_steps, self.forward_tol, dvg_thresh=10.0)
        if not torch.is_grad_enabled():
            return res.x
        x = res.x.detach().requires_grad_(True)
        F = self.backward_points(x, frame, cond) - x_c
        J = torch.stack([torch.autograd.grad(F[:, i].sum(), x, retain_graph=True)[0] for i in range(3)], 1)
        return implicit_step(res.x, F, J)


class BackwardMorphDeformer(BackwardDeformer):
    """B-Morph: E, P, W predicted at the deformed point from (x_d, expression, pose);
    x_c = (sum_j W_j T_j)^-1 x_d - B_E(psi; E) - B_P(theta; P)."""

    def __init__(self, cfg: DeformationConfig | None = None):
        super().__init__()
        self.cfg = cfg or DeformationConfig()
        self.field = ConditionedMLP(N_BASES * 3 + N_JOINTS, self.cfg)

    def fields_at(self, x_d: Tensor, frame: Tensor, cond: Condition) -> dict:
        """x_d: [M, 3] -> E [M, 50, 3], P [M, 36, 3], W [M, 5] (the FLAME-supervised outputs)"""
        out = self.field(x_d, frame_code(cond, frame, x_d.shape[0]))
        bases = out[:, :N_BASES * 3].reshape(-1, N_BASES, 3)
        W = torch.softmax(self.cfg.temperature * out[:, N_BASES * 3:], -1)
        return {"E": bases[:, :N_EXPR], "P": bases[:, N_EXPR:], "W": W}

    def backward_points(self, x_d: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        f = self.fields_at(x_d, frame, cond)
        coeffs = per_point(torch.cat([cond.expression, cond.pose_feature], -1), frame, x_d.shape[0]).to(x_d.dtype)
        bases = torch.cat([f["E"], f["P"]], 1)
        x_u = inverse_skin(x_d, blended_transforms(f["W"], cond.transforms.to(x_d.dtype), frame))
        return x_u - (bases * coeffs[:, :, None]).sum(1)


class DisplacementDeformer(BackwardDeformer):
    """D-Net: x_c = x_d + D(x_d, theta, psi)."""

    def __init__(self, cfg: DeformationConfig | None = None):
        super().__init__()
        self.cfg = cfg or DeformationConfig()
        self.field = ConditionedMLP(3, self.cfg)

    def displacement(self, x_d: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        """x_d: [M, 3] -> D [M, 3] (deformed to canonical)"""
        return self.field(x_d, frame_code(cond, frame, x_d.shape[0]))

    def backward_points(self, x_d: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        return x_d + self.displacement(x_d, frame, cond)

    def forward_guess(self, x_c: Tensor, frame: Tensor, cond: Condition) -> tuple[Tensor, Tensor]:
        """One fixed-point step x_d0 = x_c - D(x_c); b has Jacobian ~ I."""
        eye = torch.eye(3, dtype=x_c.dtype, device=x_c.device).expand(x_c.shape[0], 3, 3).clone()
        return x_c - self.displacement(x_c, frame, cond), eye
