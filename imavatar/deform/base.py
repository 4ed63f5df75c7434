"""The interface between a deformation model and the tracer.

A deformer maps canonical points forward into a frame's deformed space and
finds canonical correspondences of deformed points. The tracer and renderer
only use this interface, so the paper's baselines can replace the morphing
deformer without touching them. Forward models must make `forward_points`
differentiable in x_c and in their parameters: the implicit gradient (Eq. 10)
and the deformed normal (Eq. 6) are built on it.
"""
from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor, nn

from ..errors import ImavatarError
from .condition import Condition


def frames_of(B: int, N: int, device) -> Tensor:
    """Frame index of each of the B*N flattened points: [B*N]"""
    return torch.arange(B, device=device).repeat_interleave(N)


class Deformer(nn.Module, ABC):
    @abstractmethod
    def forward_points(self, x_c: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        """x_c: [M, 3] canonical, frame: [M] index into cond -> x_d [M, 3]"""

    @abstractmethod
    def search_points(self, x_d: Tensor, frame: Tensor, cond: Condition,
                      init: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """x_d: [M, 3], frame: [M], init: optional seeds [M, K', 3] replacing the default ones
        -> candidates x_c [M, K, 3] (no gradient), valid [M, K]"""

    def point_fields(self, x_c: Tensor) -> dict:
        """Per-point quantities other losses supervise (e.g. E, P, W); none by default."""
        return {}

    def bake(self, x_c: Tensor) -> dict:
        """Whatever lets fixed canonical points (a mesh) be deformed per frame without the
        networks; by default only the points themselves. x_c: [V, 3]"""
        return {"x_c": x_c.detach()}

    def forward_baked(self, baked: dict, frame: Tensor, cond: Condition) -> Tensor:
        """Deform baked points: -> x_d [V, 3]"""
        return self.forward_points(baked["x_c"], frame, cond)

    # ---------------------------------------------------------------- batched views
    def forward_map(self, x_c: Tensor, cond: Condition) -> Tensor:
        """x_c: [B, N, 3] -> x_d [B, N, 3] (point b, n deformed by frame b)"""
        B, N = self._check_batch(x_c, cond, "forward_map")
        frame = frames_of(B, N, x_c.device)
        return self.forward_points(x_c.reshape(B * N, 3), frame, cond).reshape(B, N, 3)

    def search(self, x_d: Tensor, cond: Condition) -> tuple[Tensor, Tensor]:
        """x_d: [B, N, 3] -> x_c candidates [B, N, K, 3], valid [B, N, K]"""
        B, N = self._check_batch(x_d, cond, "search")
        frame = frames_of(B, N, x_d.device)
        x_c, valid = self.search_points(x_d.reshape(B * N, 3), frame, cond)
        return x_c.reshape(B, N, -1, 3), valid.reshape(B, N, -1)

    def jacobian(self, x_c: Tensor, frame: Tensor, cond: Condition,
                 create_graph: bool = False) -> tuple[Tensor, Tensor]:
        """x_c: [M, 3] -> x_d [M, 3], J = d x_d / d x_c [M, 3, 3] (rows: output coordinate).

        Points are independent, so one backward pass per output coordinate suffices.
        """
        with torch.enable_grad():
            x = x_c if x_c.requires_grad else x_c.detach().requires_grad_(True)
            x_d = self.forward_points(x, frame, cond)
            rows = [torch.autograd.grad(x_d[:, i].sum(), x, retain_graph=True, create_graph=create_graph)[0]
                    for i in range(3)]
        return x_d, torch.stack(rows, 1)

    @staticmethod
    def _check_batch(x: Tensor, cond: Condition, where: str) -> tuple[int, int]:
        if x.dim() != 3 or x.shape[-1] != 3 or x.shape[0] != cond.batch_size:
            raise ImavatarError(
                f"deformer.{where}: points must be [B={cond.batch_size}, N, 3], got {list(x.shape)}")
        return int(x.shape[0]), int(x.shape[1])
