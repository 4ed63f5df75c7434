"""Per-frame deformation condition: what the deformer needs to know about a frame batch."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import ImavatarError

SEARCH_BONES = (0, 1, 2)  # global, neck, jaw: the initial guesses of the correspondence search


@dataclass
class Condition:
    expression: Tensor  # [B, 50]
    pose: Tensor  # [B, 15] axis-angle (global, neck, jaw, eye_l, eye_r)
    transforms: Tensor  # [B, 5, 4, 4] bone transforms canonical -> deformed
    pose_feature: Tensor  # [B, 36] pose features relative to the canonical pose
    init_transforms: Tensor  # [B, K, 4, 4] deformed -> canonical inverse bone transforms (search seeds)
    latent: Tensor | None = None  # [B, L] per-frame geometry latent code

    @classmethod
    def from_head(cls, head, expression: Tensor, pose: Tensor, latent: Tensor | None = None,
                  bones=SEARCH_BONES) -> "Condition":
        """Build from a MorphableHead; gradients flow to expression/pose (pose refinement)."""
        transforms, pose_feature = head.deformation_transforms(expression, pose)
        inits = torch.linalg.inv(transforms[:, list(bones)].detach())
        if latent is not None and (latent.dim() != 2 or latent.shape[0] != expression.shape[0]):
            raise ImavatarError(
                f"condition: 'latent' must be [B={expression.shape[0]}, L], got {list(latent.shape)}")
        return cls(expression, pose, transforms, pose_feature, inits, latent)

    @property
    def batch_size(self) -> int:
        return int(self.expression.shape[0])

    @property
    def device(self) -> torch.device:
        return self.expression.device

    def select(self, frames) -> "Condition":
        """The sub-batch of the given frame indices."""
        idx = torch.as_tensor(frames, dtype=torch.long, device=self.device).reshape(-1)
        pick = lambda t: None if t is None else t[idx]  # noqa: E731
        return Condition(pick(self.expression), pick(self.pose), pick(self.transforms), pick(self.pose_feature),
                         pick(self.init_transforms), pick(self.latent))

    def detach(self) -> "Condition":
        det = lambda t: None if t is None else t.detach()  # noqa: E731
        return Condition(det(self.expression), det(self.pose), det(self.transforms), det(self.pose_feature),
                         det(self.init_transforms), det(self.latent))
