"""Analytic geometries with the GeometryField interface: known answers for tests and demos."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from .mlp import check_points


class SphereSDF(nn.Module):
    """sdf(x) = |x - center| - radius; the feature vector is zeros (no appearance detail)."""

    def __init__(self, radius: float = 0.5, center=(0.0, 0.0, 0.0), feature_dim: int = 0):
        super().__init__()
        self.radius = nn.Parameter(torch.tensor(float(radius)))
        self.center = nn.Parameter(torch.tensor(center, dtype=torch.float32))
        self.feature_dim = feature_dim
        self.latent_dim = 0

    def forward(self, x: Tensor, latent: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """x: [N, 3] -> sdf [N], feature [N, feature_dim]"""
        check_points(x, "sphere sdf")
        sdf = (x - self.center.to(x.dtype)).norm(dim=-1) - self.radius.to(x.dtype)
        return sdf, x.new_zeros(x.shape[0], self.feature_dim)


class BlobSDF(nn.Module):
    """Smooth union of spheres (polynomial smooth-min, blend width k): a head-like test shape."""

    def __init__(self, centers, radii, k: float = 0.1, feature_dim: int = 0):
        super().__init__()
        self.centers = nn.Parameter(torch.as_tensor(centers, dtype=torch.float32).reshape(-1, 3))
        self.radii = nn.Parameter(torch.as_tensor(radii, dtype=torch.float32).reshape(-1))
        self.k = float(k)
        self.feature_dim = feature_dim
        self.latent_dim = 0

    def forward(self, x: Tensor, latent: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """x: [N, 3] -> sdf [N], feature [N, feature_dim]"""
        check_points(x, "blob sdf")
        d = (x[:, None] - self.centers.to(x.dtype)).norm(dim=-1) - self.radii.to(x.dtype)  # [N, S]
        out = d[:, 0]
        for s in range(1, d.shape[1]):
            h = torch.clamp(0.5 + 0.5 * (d[:, s] - out) / self.k, 0.0, 1.0)
            out = torch.lerp(d[:, s], out, h) - self.k * h * (1 - h)
        return out, x.new_zeros(x.shape[0], self.feature_dim)
