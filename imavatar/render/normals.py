"""Deformed-space normals of the morphed implicit surface (Eq. 6)."""
from __future__ import annotations

import torch
from torch import Tensor


def deformed_normal(grad_f: Tensor, jac: Tensor) -> Tensor:
    """Unit normal of the deformed surface.

    Eq. 6: df/dx_d = df/dx_c (dx_d/dx_c)^-1 is a row vector; as a column it is
    J^-T grad_f. grad_f: [M, 3] = df/dx_c, jac: [M, 3, 3] = dx_d/dx_c -> [M, 3]
    """
    n = torch.linalg.solve(jac.transpose(-1, -2), grad_f[..., None])[..., 0]
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
