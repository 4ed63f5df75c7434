"""Ray-triangle geometry in torch: the CPU ray caster (reference for the rasteriser) and
the ray-plane intersection that turns a triangle id into a seed point."""
from __future__ import annotations

import torch
from torch import Tensor


def ray_triangle(origins: Tensor, dirs: Tensor, tri: Tensor, eps: float = 1e-12) -> tuple[Tensor, Tensor]:
    """Intersection of each ray with the plane of its triangle (Moller-Trumbore).

    origins, dirs: [M, 3], tri: [M, 3, 3] vertices -> t [M], barycentrics [M, 3]
    (unclamped: outside the triangle when any is negative; t = inf for parallel rays)
    """
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = torch.cross(dirs, e2, dim=-1)
    det = (e1 * p).sum(-1)
    ok = det.abs() > eps
    inv = torch.where(ok, 1.0 / torch.where(ok, det, torch.ones_like(det)), torch.zeros_like(det))
    s = origins - tri[:, 0]
    b1 = (s * p).sum(-1) * inv
    q = torch.cross(s, e1, dim=-1)
    b2 = (dirs * q).sum(-1) * inv
    t = torch.where(ok, (e2 * q).sum(-1) * inv, torch.full_like(det, float("inf")))
    return t, torch.stack([1 - b1 - b2, b1, b2], -1)


def clamp_barycentric(bary: Tensor) -> Tensor:
    """Project barycentrics [M, 3] into the triangle (clip negatives, renormalise)."""
    b = bary.clamp_min(0)
    s = b.sum(-1, keepdim=True)
    return torch.where(s > 0, b / s.clamp_min(1e-12), torch.full_like(b, 1 / 3))


@torch.no_grad()
def raycast_bruteforce(origins: Tensor, dirs: Tensor, verts: Tensor, faces: Tensor,
                       chunk: int = 1 << 22) -> tuple[Tensor, Tensor]:
    """Nearest triangle hit by every ray, testing all triangles (O(rays x faces)).

    origins, dirs: [M, 3], verts: [V, 3], faces: [F, 3] -> tri [M] (-1 = none), t [M]
    """
    M, F = origins.shape[0], faces.shape[0]
    best_t = torch.full((M,), float("inf"), dtype=origins.dtype, device=origins.device)
    best = torch.full((M,), -1, dtype=torch.long, device=origins.device)
    tris = verts[faces]  # [F, 3, 3]
    per = max(1, chunk // max(F, 1))
    for s in range(0, M, per):
        o, d = origins[s:s + per], dirs[s:s + per]
        m = o.shape[0]
        t, bary = ray_triangle(o.repeat_interleave(F, 0), d.repeat_interleave(F, 0), tris.repeat(m, 1, 1))
        t, bary = t.reshape(m, F), bary.reshape(m, F, 3)
        t = torch.where((bary >= 0).all(-1) & (t > 0), t, torch.full_like(t, float("inf")))
        tmin, imin = t.min(1)
        hit = torch.isfinite(tmin)
        best_t[s:s + per] = tmin
        best[s:s + per] = torch.where(hit, imin, torch.full_like(imin, -1))
    return best, best_t
