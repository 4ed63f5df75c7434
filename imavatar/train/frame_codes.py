"""Per-frame learnable parameters: a geometry latent code and tracking refinements.

The authors refine the tracked pose and camera translation per frame; the paper
names noisy tracking as a main weakness. All start at zero (= the tracked values).
"""
from __future__ import annotations

import torch
from torch import Tensor, nn


class FrameCodes(nn.Module):
    def __init__(self, n_frames: int, latent_dim: int = 0, refine_pose: bool = False):
        super().__init__()
        self.n_frames, self.latent_dim, self.refine_pose = n_frames, latent_dim, refine_pose
        self.latent = nn.Parameter(torch.zeros(n_frames, latent_dim)) if latent_dim else None  # [F, L]
        self.pose_delta = nn.Parameter(torch.zeros(n_frames, 15)) if refine_pose else None  # [F, 15]
        self.trans_delta = nn.Parameter(torch.zeros(n_frames, 3)) if refine_pose else None  # [F, 3]

    def apply(self, index: Tensor, pose: Tensor, world_mat: Tensor) -> tuple[Tensor, Tensor, Tensor | None]:
        """index: [B] frame indices, pose: [B, 15], world_mat: [B, 3, 4] -> refined pose, world_mat, latent."""
        latent = self.latent[index] if self.latent is not None else None
        if self.pose_delta is not None:
            pose = pose + self.pose_delta[index]
            world_mat = torch.cat([world_mat[:, :, :3], world_mat[:, :, 3:] + self.trans_delta[index, :, None]], -1)
        return pose, world_mat, latent
