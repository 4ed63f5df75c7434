"""Small building blocks shared by the fields."""
from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.parametrizations import weight_norm as _weight_norm

from ..errors import ImavatarError


def apply_weight_norm(layer: nn.Linear, enabled: bool) -> nn.Module:
    """Wrap after initialisation, so the norm g starts at the initialised weights' norm."""
    return _weight_norm(layer) if enabled else layer


def check_points(x: Tensor, where: str, dim: int = 3) -> None:
    if x.dim() != 2 or x.shape[1] != dim:
        raise ImavatarError(f"{where}: points must be [N, {dim}], got {list(x.shape)}")


def check_features(x: Tensor, n: int, width: int, where: str, name: str) -> None:
    if x.dim() != 2 or x.shape[0] != n or x.shape[1] != width:
        raise ImavatarError(f"{where}: '{name}' must be [{n}, {width}], got {list(x.shape)}")


class Softplus(nn.Module):
    """Softplus(beta) whose input is clamped at -20/beta.

    Below that, softplus is < 2e-9/beta; computing it anyway makes exp() produce
    denormal floats, which run about 10x slower on x86 CPUs. Its slope there
    (sigmoid(-20) = 2e-9) becomes exactly zero.
    """

    def __init__(self, beta: float = 100.0):
        super().__init__()
        self.beta = float(beta)

    def forward(self, x: Tensor) -> Tensor:
        return F.softplus(x.clamp_min(-20.0 / self.beta), beta=self.beta)
