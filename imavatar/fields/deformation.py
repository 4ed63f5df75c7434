"""Deformation field d(x_c) -> (E, P, W): FLAME's bases as continuous fields (Eq. 4).

No positional encoding (the fields are smooth). The output layers start at zero,
so an untrained field has E = P = 0 and uniform skinning weights, or, with a template
prior attached (fields/template_prior.py), the template's E, P, W: the network then
learns what the person adds to the template.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ..morphable.spec import N_EXPR, N_JOINTS, N_POSE_FEATURES
from .mlp import Softplus, check_points
from .presets import DeformationConfig
from .template_prior import TemplatePrior

PRIOR_FLOOR = 1e-4  # prior weights are floored before their log, so learned logits can still move any W


@dataclass
class DeformationOutputs:
    bases: Tensor  # [N, 86, 3] expression blendshapes E (first 50) then pose correctives P (36)
    W: Tensor  # [N, 5] skinning weights (rows sum to 1)

    @property
    def E(self) -> Tensor:  # [N, 50, 3]
        return self.bases[:, :N_EXPR]

    @property
    def P(self) -> Tensor:  # [N, 36, 3]
        return self.bases[:, N_EXPR:]


class DeformationField(nn.Module):
    def __init__(self, cfg: DeformationConfig | None = None):
        super().__init__()
        cfg = cfg or DeformationConfig()
        self.cfg = cfg
        layers, d = [], 3
        for _ in range(cfg.n_layers):
            layers += [nn.Linear(d, cfg.hidden), Softplus(beta=100)]
            d = cfg.hidden
        self.trunk = nn.Sequential(*layers)
        self.blendshapes = nn.Linear(d, (N_EXPR + N_POSE_FEATURES) * 3)
        self.skinning = nn.Linear(d, N_JOINTS)
        for head in (self.blendshapes, self.skinning):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)
        self.prior: TemplatePrior | None = None

    def attach_prior(self, prior: TemplatePrior) -> None:
        """Add the template's fields to the learned ones from now on (E, P summed; W's logits offset
        by the log of the prior's W)."""
        self.prior = prior

    def forward(self, x: Tensor) -> DeformationOutputs:
        """x: [N, 3] canonical points -> E [N, 50, 3], P [N, 36, 3], W [N, 5]"""
        check_points(x, "deformation field")
        h = self.trunk(x)
        bases = self.blendshapes(h).reshape(x.shape[0], N_EXPR + N_POSE_FEATURES, 3)
        if self.prior is None:
            return DeformationOutputs(bases, self._weights(h))
        prior_bases, prior_w = self.prior.fields(x)
        return DeformationOutputs(bases + prior_bases, self._weights(h, prior_w))

    def _weights(self, h: Tensor, prior_w: Tensor | None = None) -> Tensor:
        logits = self.cfg.temperature * self.skinning(h)
        if prior_w is not None:
            logits = logits + torch.log(prior_w.clamp_min(PRIOR_FLOOR))
        return torch.softmax(logits, -1)

    def skinning_weights(self, x: Tensor) -> Tensor:
        """W only (no blendshape outputs): x [N, 3] -> [N, 5]"""
        check_points(x, "deformation field")
        return self._weights(self.trunk(x), None if self.prior is None else self.prior.skinning(x))

    def blended(self, x: Tensor, coeffs: Tensor, frame: Tensor) -> tuple[Tensor, Tensor]:
        """B_E + B_P and W without forming E and P: sum_k c_k E_k(x) = h(x) (sum_k c_k A_k)^T + ...

        The bases are linear in the last hidden layer h, so the coefficients can be
        folded into that layer's weights first (a [hidden, 3] matrix per frame instead
        of an [N, 258] output). Same value as (E, P) contracted with the coefficients.
        x: [N, 3], coeffs: [B, 86] (expression then pose feature), frame: [N]
        -> offset [N, 3], W [N, 5]
        """
        check_points(x, "deformation field")
        h = self.trunk(x)
        B, K = coeffs.shape
        A = self.blendshapes.weight.reshape(K, 3, -1)  # [86, 3, hidden]
        b = self.blendshapes.bias.reshape(K, 3)
        A_eff = torch.einsum("bk,kdh->bdh", coeffs, A).reshape(B * 3, -1)  # [B 3, hidden]
        b_eff = (coeffs @ b).reshape(B * 3)
        out = h @ A_eff.t() + b_eff  # [N, B 3]: every frame's offset; keep the point's own frame
        if B == 1:
            offset = out
        else:
            offset = out.reshape(-1, B, 3).gather(1, frame[:, None, None].expand(-1, 1, 3))[:, 0]
        if self.prior is None:
            return offset, self._weights(h)
        prior_offset, prior_w = self.prior.blended(x, coeffs, frame)
        return offset + prior_offset, self._weights(h, prior_w)
