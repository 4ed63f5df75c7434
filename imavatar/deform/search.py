"""Correspondence search: canonical points x_c with w(x_c) = x_d (SNARF, IMAvatar Sec. 3.3).

For each deformed point, Broyden starts from K initial guesses (inverse rigid
bone transforms: global, neck, jaw) with the inverse of the blended bone
rotation as initial inverse Jacobian. Candidates that do not converge are
invalid ("outside"); the tracer keeps the valid candidate of minimum sdf.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from .broyden import broyden


@dataclass
class SearchConfig:
    max_steps: int = 10
    """Broyden iterations per candidate"""
    cvg_thresh: float = 1e-5
    """a candidate is valid when |w(x_c) - x_d| drops below this (scaled units)"""
    dvg_thresh: float = 1.0
    """a candidate whose residual exceeds this has diverged"""
    chunk: int = 16384
    """candidates solved together (bounds memory; larger batches slow the CPU allocator down)"""


def seeds_from_bones(x_d: Tensor, inv_transforms: Tensor) -> Tensor:
    """x_d: [M, 3], inv_transforms: [M, K, 4, 4] deformed -> canonical -> seeds [M, K, 3]"""
    R, t = inv_transforms[..., :3, :3], inv_transforms[..., :3, 3]
    return torch.einsum("mkij,mj->mki", R, x_d) + t


def blended_rotation_inverse(W: Tensor, transforms: Tensor) -> Tensor:
    """Initial inverse Jacobian of LBS: (sum_j W_j R_j)^-1.

    W: [M, J], transforms: [M, J, 4, 4] -> [M, 3, 3]
    """
    R = torch.einsum("mj,mjrc->mrc", W, transforms[..., :3, :3])
    return torch.linalg.inv(R)


@torch.no_grad()
def solve_correspondences(forward_fn: Callable[[Tensor, Tensor], Tensor],
                          jinv_fn: Callable[[Tensor, Tensor], Tensor], x_d: Tensor, frame: Tensor,
                          x0: Tensor, cfg: SearchConfig) -> tuple[Tensor, Tensor]:
    """Broyden on w(x_c) - x_d = 0 from every seed, in chunks of `cfg.chunk` candidates.

    forward_fn(x_c [m, 3], frame [m]) -> x_d [m, 3]; jinv_fn(x_c [m, 3], frame [m]) -> initial
    inverse Jacobians [m, 3, 3]; x_d: [M, 3], frame: [M] long, x0: [M, K, 3] seeds
    -> x_c [M, K, 3], valid [M, K]
    """
    M, K = x0.shape[:2]
    target = x_d.detach().repeat_interleave(K, 0)  # [M K, 3]
    frames = frame.repeat_interleave(K, 0)
    seeds = x0.detach().reshape(M * K, 3)
    xs, valid = [], []
    for s in range(0, M * K, cfg.chunk):
        tgt, frm, x_init = target[s:s + cfg.chunk], frames[s:s + cfg.chunk], seeds[s:s + cfg.chunk]
        res = broyden(lambda x, i: forward_fn(x, frm[i]) - tgt[i], x_init, jinv_fn(x_init, frm),
                      cfg.max_steps, cfg.cvg_thresh, cfg.dvg_thresh)
        xs.append(res.x)
        valid.append(res.valid)
    if not xs:
        return seeds.reshape(M, K, 3).clone(), torch.zeros(M, K, dtype=torch.bool, device=x0.device)
    return torch.cat(xs).reshape(M, K, 3), torch.cat(valid).reshape(M, K)


@torch.no_grad()
def select_min_sdf(x_c: Tensor, valid: Tensor, frame: Tensor, sdf_fn: Callable[[Tensor, Tensor], Tensor],
                   chunk: int = 16384) -> tuple[Tensor, Tensor, Tensor]:
    """Keep, per point, the valid candidate with the smallest sdf.

    x_c: [M, K, 3], valid: [M, K], frame: [M], sdf_fn(x [m, 3], frame [m]) -> [m]
    -> x_c [M, 3], sdf [M] (+inf where no candidate is valid), valid [M]
    """
    M, K = valid.shape
    sdf = torch.full((M, K), float("inf"), dtype=x_c.dtype, device=x_c.device)
    rows, cols = valid.nonzero(as_tuple=True)
    for s in range(0, rows.numel(), chunk):
        r, c = rows[s:s + chunk], cols[s:s + chunk]
        sdf[r, c] = sdf_fn(x_c[r, c], frame[r]).detach()
    best_sdf, best = sdf.min(dim=1)
    x_best = x_c.gather(1, best[:, None, None].expand(M, 1, 3))[:, 0]
    return x_best, best_sdf, valid.any(dim=1)
