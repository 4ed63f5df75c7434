"""The equality constraints F(x_c) = 0 that define a ray's canonical point (Eq. 8-9).

Surface rays: the deformed point lies on the ray and the canonical point on the
surface. Eq. 9 writes the ray constraint as (w(x_c) - r_o) x r_d = 0, which has
only two independent components; we take the components of w(x_c) - r_o along
an orthonormal basis (u1, u2) of the plane orthogonal to r_d. The zero set is
the same, and no choice of two cross-product components can degenerate when the
ray is parallel to a coordinate axis.
Non-surface rays (mask loss): w(x_c) = x_d*.
"""
from __future__ import annotations

import torch
from torch import Tensor


def ray_basis(dirs: Tensor) -> tuple[Tensor, Tensor]:
    """dirs: [M, 3] unit -> u1, u2 [M, 3], orthonormal and orthogonal to dirs"""
    ex = torch.zeros_like(dirs)
    ex[:, 0] = 1
    ey = torch.zeros_like(dirs)
    ey[:, 1] = 1
    helper = torch.where(dirs[:, :1].abs() < 0.9, ex, ey)
    u1 = torch.cross(helper, dirs, dim=-1)
    u1 = u1 / u1.norm(dim=-1, keepdim=True)
    return u1, torch.cross(dirs, u1, dim=-1)


def _jacobian(F: Tensor, x: Tensor) -> Tensor:
    """Rows dF_i/dx for independent points: F [M, D], x [M, 3] -> [M, D, 3] (no graph)."""
    rows = [torch.autograd.grad(F[:, i].sum(), x, retain_graph=True)[0] for i in range(F.shape[1])]
    return torch.stack(rows, 1)


def surface_residual(avatar, x_c: Tensor, frame: Tensor, cond, origins: Tensor, dirs: Tensor) -> Tensor:
    """F(x_c) only (no Jacobian): x_c, origins, dirs: [M, 3] -> [M, 3]"""
    rel = avatar.deformer.forward_points(x_c, frame, cond) - origins
    u1, u2 = ray_basis(dirs)
    return torch.stack([(rel * u1).sum(-1), (rel * u2).sum(-1), avatar.sdf_points(x_c, frame, cond)], -1)


def surface_constraints(avatar, x_c: Tensor, frame: Tensor, cond, origins: Tensor,
                        dirs: Tensor) -> tuple[Tensor, Tensor]:
    """F = [(w(x_c) - r_o) . u1, (w(x_c) - r_o) . u2, f(x_c)] and J = dF/dx_c.

    x_c: [M, 3] (treated as a fixed point: no gradient flows back into it), frame: [M],
    origins, dirs: [M, 3] -> F [M, 3] (graph to the parameters kept), J [M, 3, 3] (detached)
    """
    with torch.enable_grad():
        x = x_c.detach().requires_grad_(True)
        F = surface_residual(avatar, x, frame, cond, origins, dirs)
        return F, _jacobian(F, x)


def nonsurface_constraints(avatar, x_c: Tensor, frame: Tensor, cond, x_target: Tensor) -> tuple[Tensor, Tensor]:
    """F = w(x_c) - x_d* and J = dw/dx_c.  x_c, x_target: [M, 3] -> F [M, 3], J [M, 3, 3]"""
    with torch.enable_grad():
        x = x_c.detach().requires_grad_(True)
        F = avatar.deformer.forward_points(x, frame, cond) - x_target.detach()
        return F, _jacobian(F, x)
