"""Per-frame conditioning codes and the networks that read them.

Every conditioned baseline sees a frame through the same code: its expression
(50 values) and its full pose (15 axis-angle values).
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ..fields.mlp import Softplus, check_points
from ..fields.presets import DeformationConfig
from ..morphable.spec import N_EXPR, N_POSE

CODE_DIM = N_EXPR + N_POSE


def frame_code(cond, frame: Tensor | None, n: int) -> Tensor:
    """[expression, pose] of each point's frame: cond with B frames, frame [n] or None (frame 0) -> [n, 65]"""
    code = torch.cat([cond.expression, cond.pose], -1)
    if frame is None:
        return code[:1].expand(n, -1)
    return code[0].expand(n, -1) if code.shape[0] == 1 else code[frame]


def canonical_code(head, n: int, dtype, device) -> Tensor:
    """The code of the canonical condition (zero expression, canonical pose): [n, 65]"""
    code = torch.cat([torch.zeros(N_EXPR, dtype=dtype, device=device),
                      head.canonical_pose.to(device=device, dtype=dtype)])
    return code.expand(n, -1)


class ConditionedMLP(nn.Module):
    """g(x, code) -> [N, out_dim]; the output layer starts at zero (an untrained field is neutral)."""

    def __init__(self, out_dim: int, cfg: DeformationConfig | None = None, code_dim: int = CODE_DIM):
        super().__init__()
        cfg = cfg or DeformationConfig()
        self.cfg = cfg
        self.code_dim = code_dim
        layers, d = [], 3 + code_dim
        for _ in range(cfg.n_layers):
            layers += [nn.Linear(d, cfg.hidden), Softplus(beta=100)]
            d = cfg.hidden
        self.trunk = nn.Sequential(*layers)
        self.out = nn.Linear(d, out_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: Tensor, code: Tensor) -> Tensor:
        """x: [N, 3], code: [N, code_dim] -> [N, out_dim]"""
        check_points(x, "conditioned field")
        return self.out(self.trunk(torch.cat([x, code.to(x.dtype)], -1)))
