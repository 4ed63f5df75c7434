"""Canonical geometry: an IDR-style SDF network f(x_c[, latent]) -> (sdf, feature).

Level set 0 is the surface, negative inside. Geometric initialisation makes the
untrained field the sdf of a sphere (Atzmon & Lipman), which the tracer needs
to find any surface at all in the first iterations.

The MLP reads [x, PE(x)] ('frequency') or [x, PE(x), hash-grid features] ('hashgrid');
either way only x drives the initial field.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from .encoding import PositionalEncoding
from .hashgrid import HashGridEncoding
from .template_sdf import TemplateSDF
from .mlp import Softplus, apply_weight_norm, check_features, check_points
from .presets import GeometryConfig


class GeometryField(nn.Module):
    def __init__(self, cfg: GeometryConfig | None = None):
        super().__init__()
        cfg = cfg or GeometryConfig()
        self.cfg = cfg
        self.encoding = PositionalEncoding(3, cfg.n_freqs)
        self.hashgrid = make_hashgrid(cfg) if cfg.encoding == "hashgrid" else None
        self.feature_dim = cfg.feature_dim
        self.latent_dim = cfg.latent_dim
        d_in = self.encoding.out_dim + (self.hashgrid.out_dim if self.hashgrid is not None else 0) + cfg.latent_dim
        self.d_in = d_in
        # the encoded input is concatenated again before the middle layer
        self.skip = max(1, cfg.n_layers // 2)
        dims = [d_in] + [cfg.hidden] * cfg.n_layers + [1 + cfg.feature_dim]
        layers = []
        for i in range(len(dims) - 1):
            # the skip layer reads [h, input] (IDR narrows the previous layer instead, which
            # would forbid hidden widths below the input width)
            layer = nn.Linear(dims[i] + (d_in if i == self.skip else 0), dims[i + 1])
            self._geometric_init(layer, i, len(dims) - 2, cfg.sphere_radius)
            layers.append(apply_weight_norm(layer, cfg.weight_norm))
        self.layers = nn.ModuleList(layers)
        self.activation = Softplus(beta=cfg.softplus_beta)
        self.prior: TemplateSDF | None = None
        self._calibrate_sphere(cfg.sphere_radius)

    @torch.no_grad()
    def attach_prior(self, prior: TemplateSDF) -> None:
        """The field becomes prior(x) + the network's sdf, whose output starts at zero: the
        untrained field is the template, the network learns the difference."""
        self.prior = prior
        last = self.layers[-1]
        if hasattr(last, "parametrizations"):
            last.parametrizations.weight.original0[0] = 0.0  # weight norm's g of the sdf row
        else:
            last.weight[0] = 0.0
        last.bias[0] = 0.0

    @torch.no_grad()
    def _calibrate_sphere(self, radius: float) -> None:
        """Shift the output bias so the initial zero level set has mean radius `radius`.

        Each Softplus(100) layer adds a small positive offset (~log(2)/100 per unit), so a
        deep network's output drifts above |x| - radius; one evaluation on the sphere fixes it.
        """
        n = 2000
        i = torch.arange(n, dtype=torch.float32) + 0.5
        phi, theta = torch.acos(1 - 2 * i / n), math.pi * (1 + 5 ** 0.5) * i
        x = radius * torch.stack([torch.cos(theta) * torch.sin(phi), torch.cos(phi),
                                  torch.sin(theta) * torch.sin(phi)], -1)
        self.layers[-1].bias[0] -= self.sdf(x).mean()

    def _geometric_init(self, layer: nn.Linear, i: int, last: int, radius: float) -> None:
        d_out = layer.out_features
        with torch.no_grad():
            if i == last:
                # output ~ |x| - radius (a sphere)
                nn.init.normal_(layer.weight, mean=math.sqrt(math.pi) / math.sqrt(layer.in_features), std=1e-4)
                nn.init.constant_(layer.bias, -radius)
                return
            nn.init.normal_(layer.weight, 0.0, math.sqrt(2) / math.sqrt(d_out))
            nn.init.zeros_(layer.bias)
            if i == 0:
                layer.weight[:, 3:] = 0.0  # only the raw coordinates drive the initial field (not PE, hash, latent)
            elif i == self.skip:
                layer.weight[:, -(self.d_in - 3):] = 0.0

    def forward(self, x: Tensor, latent: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """x: [N, 3], latent: [N, latent_dim] or None -> sdf [N], feature [N, feature_dim]"""
        check_points(x, "geometry field")
        h = self.encoding(x)
        if self.hashgrid is not None:
            h = torch.cat([h, self.hashgrid(x)], -1)
        if self.latent_dim:
            if latent is None:
                latent = x.new_zeros(x.shape[0], self.latent_dim)
            check_features(latent, x.shape[0], self.latent_dim, "geometry field", "latent")
            h = torch.cat([h, latent.to(x.dtype)], -1)
        inp = h
        for i, layer in enumerate(self.layers):
            if i == self.skip:
                h = torch.cat([h, inp], -1) / math.sqrt(2)
            h = layer(h)
            if i < len(self.layers) - 1:
                h = self.activation(h)
        if self.prior is None:
            return h[:, 0], h[:, 1:]
        residual = self.cfg.residual_scale * h[:, 0]
        if not self.cfg.residual_on_parts:
            residual = residual * self.prior.outside_parts(x)
        return residual + self.prior(x), h[:, 1:]

    def sdf(self, x: Tensor, latent: Tensor | None = None) -> Tensor:
        """x: [N, 3] -> [N]"""
        return self(x, latent)[0]

    def table_parameters(self) -> list:
        """The hash grid's feature tables (empty for 'frequency'): they want a larger learning rate
        than the MLP, as in Instant-NGP."""
        return list(self.hashgrid.parameters()) if self.hashgrid is not None else []

    def set_progress(self, progress: float) -> None:
        """Training progress in [0, 1]: opens the hash grid's finer levels (no-op for 'frequency')."""
        if self.hashgrid is not None:
            self.hashgrid.set_progress(progress)


def make_hashgrid(cfg: GeometryConfig) -> HashGridEncoding:
    return HashGridEncoding(cfg.hash_levels, cfg.hash_features, cfg.hash_log2_size, cfg.hash_base_resolution,
                            cfg.hash_growth, cfg.hash_bound, cfg.hash_coarse_levels)
