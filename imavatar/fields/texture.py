"""Texture field c(x_c, n_d, theta_jaw, psi, feature) -> RGB (Eq. 7).

The deformed-space normal n_d lets shading follow the expression; expression and
jaw pose pass through a small linear bottleneck so they cannot dominate the input.
With `shading="sh"` the MLP gives an albedo instead, without the normal, and the colour
is that albedo times a learned irradiance of n_d (shading.py): what the images show of
the surface's relief must then come from the geometry.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ..morphable.spec import N_EXPR
from .encoding import PositionalEncoding
from .hashgrid import HashGridEncoding
from .mlp import apply_weight_norm, check_features, check_points
from .presets import TextureConfig
from .shading import SHShading

N_JAW = 3


class TextureField(nn.Module):
    def __init__(self, cfg: TextureConfig | None = None, feature_dim: int = 256):
        super().__init__()
        cfg = cfg or TextureConfig()
        self.cfg = cfg
        self.feature_dim = feature_dim
        self.encoding = PositionalEncoding(3, cfg.n_freqs)
        self.bottleneck = nn.Linear(N_EXPR + N_JAW, cfg.bottleneck)
        self.shading = SHShading() if cfg.shading == "sh" else None
        self.hashgrid = (HashGridEncoding(cfg.hash_levels, cfg.hash_features, cfg.hash_log2_size,
                                          cfg.hash_base_resolution, cfg.hash_growth, cfg.hash_bound,
                                          coarse_levels=cfg.hash_levels)
                         if cfg.encoding == "hashgrid" else None)
        d = (self.encoding.out_dim + (3 if self.shading is None else 0) + cfg.bottleneck + feature_dim
             + (self.hashgrid.out_dim if self.hashgrid is not None else 0))
        layers = []
        for _ in range(cfg.n_layers):
            layers += [apply_weight_norm(nn.Linear(d, cfg.hidden), cfg.weight_norm), nn.ReLU()]
            d = cfg.hidden
        layers.append(apply_weight_norm(nn.Linear(d, 3), cfg.weight_norm))
        self.mlp = nn.Sequential(*layers)

    def forward(self, x: Tensor, normal: Tensor, expression: Tensor, jaw_pose: Tensor, feature: Tensor,
                lit: bool = True) -> Tensor:
        """x: [N, 3] canonical, normal: [N, 3] deformed-space unit normal, expression: [N, 50],
        jaw_pose: [N, 3] axis-angle, feature: [N, feature_dim] -> rgb [N, 3] (in (0, 1) without shading).
        lit=False gives a shaded texture's albedo (for meshes that whoever draws them lights)."""
        check_points(x, "texture field")
        n = x.shape[0]
        check_features(normal, n, 3, "texture field", "normal")
        check_features(expression, n, N_EXPR, "texture field", "expression")
        check_features(jaw_pose, n, N_JAW, "texture field", "jaw_pose")
        check_features(feature, n, self.feature_dim, "texture field", "feature")
        code = self.bottleneck(torch.cat([expression, jaw_pose], -1))
        point = self.encoding(x) if self.hashgrid is None else torch.cat([self.encoding(x), self.hashgrid(x)], -1)
        if self.shading is None:
            return torch.sigmoid(self.mlp(torch.cat([point, normal, code, feature], -1)))
        albedo = torch.sigmoid(self.mlp(torch.cat([point, code, feature], -1)))
        return albedo * self.shading(normal) if lit else albedo

    def table_parameters(self) -> list:
        """The hash grid's feature tables (empty for 'frequency'): trained at the tables' larger rate."""
        return list(self.hashgrid.parameters()) if self.hashgrid is not None else []
