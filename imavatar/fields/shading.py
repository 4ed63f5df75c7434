"""Lambertian shading under distant light as second-order spherical harmonics (irradiance).

The irradiance a convex Lambertian surface receives from any distant light, as a function of
its unit normal, is within a few per cent a combination of the 9 real spherical harmonics of
degree <= 2 (Ramamoorthi and Hanrahan 2001). A texture that multiplies an albedo by it can only
shade through the normal, so shading in the images reaches the geometry instead of the colour.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

N_SH = 9
# real orthonormal SH constants: Y00, Y1(-1,0,1), Y2(-2..2)
C0, C1, C2, C3, C4 = 0.282095, 0.488603, 1.092548, 0.315392, 0.546274


def sh_basis(n: Tensor) -> Tensor:
    """n: [N, 3] unit vectors -> [N, 9] real spherical harmonics of degree 0, 1, 2 (orthonormal on the sphere)."""
    x, y, z = n.unbind(-1)
    return torch.stack([torch.full_like(x, C0), C1 * y, C1 * z, C1 * x, C2 * x * y, C2 * y * z,
                        C3 * (3 * z * z - 1), C2 * x * z, C4 * (x * x - y * y)], -1)


class SHShading(nn.Module):
    """Per-channel irradiance s(n) = coeffs^T Y(n): [N, 3] normals -> [N, 3] (starts at 1 everywhere)."""

    def __init__(self):
        super().__init__()
        coeffs = torch.zeros(N_SH, 3)
        coeffs[0] = 1.0 / C0  # a uniform white light: the texture starts as its albedo
        self.coeffs = nn.Parameter(coeffs)  # [9, 3]

    def forward(self, normal: Tensor) -> Tensor:
        return sh_basis(normal) @ self.coeffs.to(normal.dtype)

    def exposure(self, normal: Tensor) -> Tensor:
        """normal: [V, 3] a mesh's unit normals (the face looks along +z) -> [3] the light's mean
        irradiance on the side the camera saw, cosine-weighted.

        The images fix albedo times light, not each: scaled by this, a mesh's albedo drawn under a
        white light from the front has the colour and brightness of the renders."""
        w = normal[:, 2].clamp(min=0.0)
        w = w if w.sum() > 0 else torch.ones_like(w)  # nothing faces the camera: the plain mean
        irradiance = self(normal).clamp(min=0.0)
        return (w[:, None] * irradiance).sum(0) / w.sum().clamp(min=1e-8)
