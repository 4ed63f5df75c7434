"""Analytic gradients of the canonical point by implicit differentiation (Eq. 10).

Identity (implicit function theorem): if F(x_c, sigma) = 0 defines x_c(sigma), then
    d x_c / d sigma = -(dF/dx_c)^-1 dF/dsigma.
The expression  x_c.detach() - J^-1 (F - F.detach())  with J = dF/dx_c held constant
has the value x_c (since F - F.detach() = 0) and exactly that derivative. So the
root is found without gradients and one differentiable evaluation of F attaches
the correct gradient, with no back-propagation through the iterations.
"""
from __future__ import annotations

import torch
from torch import Tensor

from .constraints import nonsurface_constraints, surface_constraints


def implicit_step(x_c: Tensor, F: Tensor, J: Tensor) -> Tensor:
    """x_c: [M, D] root, F: [M, D] constraints evaluated at x_c with graph, J: [M, D, D] -> [M, D]"""
    delta = torch.linalg.solve(J.detach(), (F - F.detach())[..., None])[..., 0]
    return x_c.detach() - delta


def attach_surface_gradient(avatar, x_c: Tensor, frame: Tensor, cond, origins: Tensor, dirs: Tensor) -> Tensor:
    """Surface points (Eq. 8-9): x_c [M, 3] -> the same points carrying d x_c / d params."""
    F, J = surface_constraints(avatar, x_c, frame, cond, origins, dirs)
    return implicit_step(x_c, F, J)


def attach_nonsurface_gradient(avatar, x_c: Tensor, frame: Tensor, cond, x_target: Tensor) -> Tensor:
    """Mask-loss points (w(x_c) = x_d*): x_c [M, 3] -> the same points carrying gradients."""
    F, J = nonsurface_constraints(avatar, x_c, frame, cond, x_target)
    return implicit_step(x_c, F, J)
