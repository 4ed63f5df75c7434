"""Positional encoding (NeRF/IDR): x -> [x, sin(2^k x), cos(2^k x)] for k < n_freqs."""
from __future__ import annotations

import torch
from torch import Tensor, nn


class PositionalEncoding(nn.Module):
    """Frequencies 1, 2, 4, ..., 2^(n_freqs-1); the raw input comes first.

    Keeping x in the first `d_in` outputs lets the geometric initialisation
    address it directly (the sphere init zeroes every other input column).
    """

    def __init__(self, d_in: int = 3, n_freqs: int = 6):
        super().__init__()
        self.d_in = d_in
        self.n_freqs = n_freqs
        self.register_buffer("freqs", 2.0 ** torch.arange(n_freqs, dtype=torch.float32), persistent=False)

    @property
    def out_dim(self) -> int:
        return self.d_in * (1 + 2 * self.n_freqs)

    def forward(self, x: Tensor) -> Tensor:
        """x: [..., d_in] -> [..., d_in * (1 + 2 * n_freqs)]"""
        if self.n_freqs == 0:
            return x
        xf = x[..., None, :] * self.freqs.to(x.dtype)[:, None]  # [..., L, d_in]
        # interleave per frequency: sin(f0 x), cos(f0 x), sin(f1 x), ...
        enc = torch.stack([torch.sin(xf), torch.cos(xf)], -2).flatten(-3)  # [..., 2 L d_in]
        return torch.cat([x, enc], -1)
