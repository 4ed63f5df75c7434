"""Batched Broyden root finding (SNARF-style): many independent small systems g(x) = 0.

Only the systems still running are evaluated each step, so converged or diverged
points stop costing network evaluations. The best iterate (smallest residual)
is returned, with a validity mask for the systems that reached the tolerance.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

# fn(x [m, D], idx [m]) -> g(x) [m, D]; idx says which of the M systems the rows belong to
Residual = Callable[[Tensor, Tensor], Tensor]


@dataclass
class BroydenResult:
    x: Tensor  # [M, D] best iterate
    residual: Tensor  # [M] norm of g at the best iterate
    valid: Tensor  # [M] bool, residual < cvg_thresh
    steps: int  # iterations run


@torch.no_grad()
def broyden(fn: Residual, x0: Tensor, J_inv0: Tensor, max_steps: int = 10, cvg_thresh: float = 1e-5,
            dvg_thresh: float = 1.0, eps: float = 1e-6) -> BroydenResult:
    """Solve g_i(x_i) = 0 for M systems of dimension D.

    x0: [M, D] initial guesses, J_inv0: [M, D, D] initial inverse Jacobians.
    Systems stop when their best residual norm drops below `cvg_thresh` or the
    current one exceeds `dvg_thresh` (diverged: counted invalid).
    """
    M, D = x0.shape
    x = x0.detach().clone()
    J_inv = J_inv0.detach().clone().to(x.dtype)
    all_idx = torch.arange(M, device=x.device)
    g = fn(x, all_idx).detach()
    norm = torch.nan_to_num(g.norm(dim=-1), nan=float("inf"))
    best_x, best_norm = x.clone(), norm.clone()
    idx = all_idx[(norm > cvg_thresh) & (norm < dvg_thresh)]
    steps = 0
    for steps in range(1, max_steps + 1):
        if idx.numel() == 0:
            steps -= 1
            break
        Ji, gi = J_inv[idx], g[idx]
        dx = -(Ji @ gi[..., None])[..., 0]  # [m, D] quasi-Newton step
        x_new = x[idx] + dx
        g_new = fn(x_new, idx).detach()
        dg = g_new - gi
        # "good" Broyden update of the inverse Jacobian (Sherman-Morrison):
        # J_inv += (dx - J_inv dg) dx^T J_inv / (dx^T J_inv dg)
        vT = (dx[:, None, :] @ Ji)  # [m, 1, D]
        denom = (vT[:, 0] * dg).sum(-1, keepdim=True)  # [m, 1]
        denom = torch.where(denom >= 0, denom + eps, denom - eps)
        u = (dx - (Ji @ dg[..., None])[..., 0]) / denom  # [m, D]
        J_inv[idx] = Ji + u[..., None] @ vT
        x[idx], g[idx] = x_new, g_new
        n = torch.nan_to_num(g_new.norm(dim=-1), nan=float("inf"))
        better = n < best_norm[idx]
        best_x[idx[better]] = x_new[better]
        best_norm[idx[better]] = n[better]
        keep = (best_norm[idx] > cvg_thresh) & (n < dvg_thresh)
        idx = idx[keep]
    return BroydenResult(best_x, best_norm, best_norm < cvg_thresh, steps)
