"""Multiresolution hash encoding (Instant-NGP, Mueller et al. 2022) in plain torch.

L levels of grids with resolutions floor(base * growth^l) over a cube [-bound, bound]^3.
Each level stores F features per grid vertex in a table; a point's feature at one level
is the trilinear blend of its cell's 8 corners. Coarse levels whose whole grid fits in the
table are indexed densely (no collisions); finer ones hash their vertices into 2^T rows.

Everything is built from differentiable torch ops (index_select, products of the cell
fractions), so autograd gives the second derivatives the eikonal term and the implicit
gradient need. `encode_reference` is the slow, loop-per-level-and-corner twin used as the
test oracle for `HashGridEncoding.forward`.
"""
from __future__ import annotations

import itertools
import math

import torch
from torch import Tensor, nn

from ..errors import ImavatarError

# the spatial hash of Teschner et al., as Instant-NGP uses it (the first prime 1 keeps x's
# low bits, so neighbouring vertices along x land in neighbouring rows)
PRIMES = (1, 2654435761, 805459861)


def level_resolutions(n_levels: int, base_resolution: int, growth: float) -> list[int]:
    """Grid cells per axis at each level."""
    return [int(math.floor(base_resolution * growth ** level)) for level in range(n_levels)]


def level_is_hashed(resolution: int, table_size: int) -> bool:
    """A level is hashed once its dense vertex grid ((res + 1)^3) would not fit in the table."""
    return (resolution + 1) ** 3 > table_size


def check_hashgrid_options(n_levels: int, n_features: int, log2_table_size: int, base_resolution: int,
                           growth: float, bound: float, coarse_levels: int) -> None:
    """One-line ImavatarError for each bad hash-grid value."""
    checks = [
        (n_levels >= 1, f"hash_levels must be >= 1, got {n_levels}"),
        (n_features >= 1, f"hash_features must be >= 1, got {n_features}"),
        (4 <= log2_table_size <= 26, f"hash_log2_size must be in [4, 26], got {log2_table_size}"),
        (base_resolution >= 1, f"hash_base_resolution must be >= 1, got {base_resolution}"),
        (growth >= 1.0, f"hash_growth must be >= 1, got {growth}"),
        (bound > 0, f"hash_bound must be > 0, got {bound}"),
        (1 <= coarse_levels <= n_levels,
         f"hash_coarse_levels must be in [1, hash_levels={n_levels}], got {coarse_levels}"),
    ]
    for ok, message in checks:
        if not ok:
            raise ImavatarError(f"hash grid config: {message}")


def level_weights(n_levels: int, coarse_levels: int, progress: float) -> Tensor:
    """Coarse-to-fine mask [L]: `coarse_levels` open at progress 0, all open at 1.

    Levels open one after another (weight ramps 0 -> 1 linearly), so the field starts smooth
    and detail appears as training goes on (as in Neuralangelo / BARF-style annealing).
    """
    opened = coarse_levels + progress * (n_levels - coarse_levels)
    return (opened - torch.arange(n_levels, dtype=torch.float64)).clamp(0.0, 1.0).float()


def _unit_cube(x: Tensor, bound: float) -> Tensor:
    """[N, 3] scaled units -> [N, 3] in [0, 1]; points outside the box read its faces."""
    return ((x + bound) / (2 * bound)).clamp(0.0, 1.0)


class HashGridEncoding(nn.Module):
    """x: [N, 3] -> features [N, n_levels * n_features] (level-major: level 0's F first)."""

    def __init__(self, n_levels: int = 16, n_features: int = 2, log2_table_size: int = 16,
                 base_resolution: int = 16, growth: float = 1.3, bound: float = 1.2,
                 coarse_levels: int = 4, init_scale: float = 1e-4):
        super().__init__()
        check_hashgrid_options(n_levels, n_features, log2_table_size, base_resolution, growth, bound, coarse_levels)
        self.n_levels, self.n_features = n_levels, n_features
        self.table_size = 2 ** log2_table_size
        self.bound = float(bound)
        self.coarse_levels = coarse_levels
        self.resolutions = level_resolutions(n_levels, base_resolution, growth)
        sizes = [self.table_size if level_is_hashed(r, self.table_size) else (r + 1) ** 3 for r in self.resolutions]
        self.offsets = [0] + list(itertools.accumulate(sizes))[:-1]
        # every level's rows in one table; small start values so the geometry net's
        # initial sphere is untouched (its weights reading these features start at zero)
        self.table = nn.Parameter(torch.empty(n_features, sum(sizes)).uniform_(-init_scale, init_scale))  # [F, rows]
        # progress is part of the trained state: an evaluated checkpoint uses the levels it trained with
        self.register_buffer("progress", torch.tensor(1.0))
        # levels grow in resolution, so the dense ones come first
        self.n_dense = sum(not level_is_hashed(r, self.table_size) for r in self.resolutions)
        res = torch.tensor(self.resolutions, dtype=torch.int64)
        strides = torch.stack([torch.ones_like(res), res + 1, (res + 1) ** 2])  # [3, L] dense row strides
        corners = torch.tensor(list(itertools.product((0, 1), repeat=3)), dtype=torch.int64)  # [8, 3]
        self.register_buffer("_res", res, persistent=False)  # [L]
        self.register_buffer("_strides", strides, persistent=False)  # [3, L]
        self.register_buffer("_corner_rows", corners @ strides, persistent=False)  # [8, L] dense row of each corner
        self.register_buffer("_offsets", torch.tensor(self.offsets, dtype=torch.int64), persistent=False)  # [L]
        self.register_buffer("_primes", torch.tensor(PRIMES, dtype=torch.int64), persistent=False)  # [3]

    @property
    def out_dim(self) -> int:
        return self.n_levels * self.n_features

    def set_progress(self, progress: float) -> None:
        """Training progress in [0, 1] for the coarse-to-fine mask (1 = every level open)."""
        progress = float(progress)
        if not 0.0 <= progress <= 1.0:
            raise ImavatarError(f"hash grid: progress must be in [0, 1], got {progress}")
        self.progress.fill_(progress)

    def weights(self) -> Tensor:
        """[L] current per-level weights."""
        return level_weights(self.n_levels, self.coarse_levels, float(self.progress)).to(self.table)

    def forward(self, x: Tensor) -> Tensor:
        """x: [N, 3] -> [N, L * F]; all open levels and corners at once.

        Points are the last (contiguous) axis throughout: the reductions autograd adds for
        the broadcast products then run over leading axes, several times faster on a CPU
        than over the tiny corner/feature axes.
        """
        n, w_level = x.shape[0], self.weights()
        active = int((w_level > 0).sum())  # levels open as a prefix: skip the closed ones' work
        res = self._res[:active, None]  # [A, 1]
        pos = _unit_cube(x, self.bound).T[:, None, :] * res.to(x.dtype)  # [3, A, N]
        # the cell's lower corner; points on the far face use the last cell (fraction 1)
        cell = torch.minimum(pos.detach().floor().long(), res - 1)  # [3, A, N]
        frac = pos - cell.to(x.dtype)  # [3, A, N], carries the gradient wrt x
        rows = self._rows(cell)  # [8, A, N]
        # trilinear weight of corner (cx, cy, cz) = px[cx] py[cy] pz[cz] with p = (1 - frac, frac);
        # an outer product, not .prod(): prod's double backward costs ~10x more here
        p = torch.stack([1 - frac, frac], 1)  # [3, 2, A, N]
        w = (p[0][:, None, None] * p[1][None, :, None] * p[2][None, None, :]).reshape(8, active, n)  # [8, A, N]
        feat = self.table.index_select(1, rows.reshape(-1)).view(self.n_features, 8, active, n)  # [F, 8, A, N]
        out = (w * feat).sum(1) * w_level[:active, None]  # [F, A, N]
        if active < self.n_levels:
            out = torch.cat([out, out.new_zeros(self.n_features, self.n_levels - active, n)], 1)
        return out.permute(2, 1, 0).reshape(n, self.out_dim)

    def _rows(self, cell: Tensor) -> Tensor:
        """cell: [3, A, N] lower corners -> table rows [8, A, N] of the 8 corners (order 4 cx + 2 cy + cz).

        Per-axis terms are formed before the 8-fold expansion, which then costs one add (dense
        levels) or two xors (hashed levels) per corner instead of six integer products.
        """
        active, n = cell.shape[1:]
        dense_n = min(self.n_dense, active)
        parts = []
        if dense_n:
            base = (cell[:, :dense_n] * self._strides[:, :dense_n, None]).sum(0) + self._offsets[:dense_n, None]
            parts.append(base + self._corner_rows[:, :dense_n, None])  # [8, D, N]
        if active > dense_n:
            lvl = slice(dense_n, active)
            # (a ^ b ^ c) mod 2^T == (a mod 2^T) ^ (b mod 2^T) ^ (c mod 2^T): mask before expanding
            axis = (torch.stack([cell[:, lvl], cell[:, lvl] + 1], 1) * self._primes[:, None, None, None]) \
                & (self.table_size - 1)  # [3, 2, H, N]
            h = axis[0][:, None, None] ^ axis[1][None, :, None] ^ axis[2][None, None, :]  # [2, 2, 2, H, N]
            parts.append(h.reshape(8, active - dense_n, n) + self._offsets[lvl, None])  # [8, H, N]
        return torch.cat(parts, 1) if len(parts) > 1 else parts[0]


def encode_reference(enc: HashGridEncoding, x: Tensor) -> Tensor:
    """Slow, readable twin of `enc(x)`: x [N, 3] -> [N, L * F], one level and one corner at a time."""
    u = _unit_cube(x, enc.bound)  # [N, 3]
    weights = enc.weights()
    out = []
    for level, res in enumerate(enc.resolutions):
        pos = u * res
        lower = torch.floor(pos.detach()).clamp(max=res - 1)  # [N, 3]
        frac = pos - lower
        lower = lower.long()
        acc = x.new_zeros(x.shape[0], enc.n_features)
        for corner in itertools.product((0, 1), repeat=3):
            i, j, k = (lower[:, d] + corner[d] for d in range(3))
            if level_is_hashed(res, enc.table_size):
                row = ((i * PRIMES[0]) ^ (j * PRIMES[1]) ^ (k * PRIMES[2])) % enc.table_size
            else:
                row = i + (res + 1) * j + (res + 1) ** 2 * k
            weight = torch.ones_like(frac[:, 0])
            for d in range(3):
                weight = weight * (frac[:, d] if corner[d] else 1 - frac[:, d])
            acc = acc + weight[:, None] * enc.table[:, row + enc.offsets[level]].T
        out.append(acc * weights[level])
    return torch.cat(out, -1)
