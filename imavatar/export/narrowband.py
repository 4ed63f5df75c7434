"""An sdf grid sampled only near its zero level set, for marching cubes at a fine resolution.

A dense 256^3 grid costs 16.7 M network evaluations, of which marching cubes reads only
the few hundred thousand around the surface. Here the grid is refined coarse to fine:
a cell is split only while it may hold a zero of the field. With |grad sdf| <= L, a zero
at x in a cell means |sdf(c)| <= L |x - c| <= L * diagonal at every corner c, so a cell
with a corner beyond that bound holds none and is not refined. Its corners then share
the field's sign, which holds everywhere inside it, and its points not evaluated get that
sign (the corners' mean). The refinement cells partition the grid, so every grid cell lies
in such a skipped cell (all its values of one sign: no triangles, as in the dense grid) or
is a finest cell with all eight corners evaluated: marching cubes gives exactly the dense
grid's mesh. imavatar/extract/marching.py's sample_grid is the reference the tests compare
it with.
"""
from __future__ import annotations

import numpy as np
import torch
from tqdm.auto import tqdm

from ..errors import ImavatarError

CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # [8, 3]
CELL_BATCH = 65536  # cells whose corners are gathered at once (memory bound)


def lattice_axes(lo: np.ndarray, hi: np.ndarray, res: int) -> list[torch.Tensor]:
    """The grid coordinates of each axis, computed as sample_grid computes them (same float32 points)."""
    return [torch.linspace(float(lo[a]), float(hi[a]), res, dtype=torch.float64).float() for a in range(3)]


class _Evaluator:
    """Evaluates the sdf at grid indices in chunks, writes them into the volume and counts them."""

    def __init__(self, sdf_fn, axes, volume: np.ndarray, known: np.ndarray, chunk: int, progress: bool):
        self.sdf_fn, self.axes, self.volume, self.known, self.chunk = sdf_fn, axes, volume, known, chunk
        self.bar = tqdm(desc="sdf band", unit="pt", unit_scale=True, disable=not progress)
        self.count = 0

    def __call__(self, idx: np.ndarray) -> None:
        """idx: [M, 3] grid indices (repeats allowed); those already known are skipped."""
        R = self.volume.shape[0]
        flat = np.unique((idx[:, 0] * R + idx[:, 1]) * R + idx[:, 2])
        flat = flat[~self.known.reshape(-1)[flat]]
        idx = np.stack([flat // (R * R), (flat // R) % R, flat % R], 1)
        with torch.no_grad():
            for s in range(0, len(idx), self.chunk):
                part = idx[s:s + self.chunk]
                t = torch.as_tensor(part)
                pts = torch.stack([self.axes[a][t[:, a]] for a in range(3)], -1)  # [n, 3]
                sdf = self.sdf_fn(pts).reshape(-1).float().cpu().numpy()
                if sdf.shape != (len(part),):
                    raise ImavatarError(f"mesh extraction: sdf_fn must return {len(part)} values, got {sdf.shape}")
                self.volume[part[:, 0], part[:, 1], part[:, 2]] = sdf
                self.bar.update(len(part))
        self.known.reshape(-1)[flat] = True
        self.count += len(idx)


def _linear_upsample(coarse: np.ndarray, index: np.ndarray, out: np.ndarray) -> None:
    """Separable linear interpolation of values on the lattice index x index x index [C, C, C] to the
    full grid `out` [R, R, R] (written in place)."""
    R = out.shape[0]
    M = np.zeros((R, len(index)), np.float32)  # [R, C]: hat functions of the coarse nodes
    j = np.clip(np.searchsorted(index, np.arange(R), side="right") - 1, 0, len(index) - 2)
    t = (np.arange(R) - index[j]) / (index[j + 1] - index[j])
    M[np.arange(R), j] = 1 - t
    M[np.arange(R), j + 1] = t
    half = np.einsum("jb,kc,abc->ajk", M, M, coarse, optimize=True)  # [C, R, R]
    np.einsum("ia,ajk->ijk", M, half, out=out, optimize=True)


def _fill_cells(volume: np.ndarray, known: np.ndarray, lo: np.ndarray, hi: np.ndarray, stride: int,
                batch: int = 2048) -> None:
    """Give the points of cells (lo, hi) [N, 3] (at most `stride` wide, same-signed corners) that were
    not evaluated their corners' mean: the field's sign there, all marching cubes reads of them."""
    offsets = np.stack(np.meshgrid(*[np.arange(stride + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)  # [P, 3]
    for s in range(0, len(lo), batch):
        a, b = lo[s:s + batch], hi[s:s + batch]
        value = _corner_values(volume, a, b).mean(1)  # [n]
        p = a[:, None] + offsets[None]  # [n, P, 3]
        inside = (offsets[None] <= (b - a)[:, None]).all(-1)  # [n, P]
        p, v = p[inside], np.broadcast_to(value[:, None], inside.shape)[inside]
        free = ~known[p[:, 0], p[:, 1], p[:, 2]]
        volume[p[free, 0], p[free, 1], p[free, 2]] = v[free]


def _corner_values(volume: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """lo, hi: [N, 3] -> the 8 corner values [N, 8]"""
    c = np.where(CORNERS[None] == 1, hi[:, None], lo[:, None])  # [N, 8, 3]
    return volume[c[..., 0], c[..., 1], c[..., 2]]


def _children(lo: np.ndarray, hi: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """The up to 8 sub-cells of stride `half` of cells (lo, hi) [N, 3]."""
    clo = (lo[:, None] + CORNERS[None] * half).reshape(-1, 3)
    chi = np.minimum(clo + half, np.repeat(hi, 8, 0))
    keep = (clo < np.repeat(hi, 8, 0)).all(1)
    return clo[keep], chi[keep]


def sample_narrow_band(sdf_fn, bounds_min, bounds_max, resolution: int, lipschitz: float = 2.0,
                       coarse: int = 8, chunk: int = 16384,
                       progress: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
    """The sdf grid of sample_grid (volume [R, R, R] float32 at bounds_min + (i, j, k) * spacing), exact
    at the corners of every grid cell that may hold the zero level set, of the right sign elsewhere.

    sdf_fn: points [N, 3] float32 -> sdf [N]; lipschitz: an upper bound of |grad sdf| (a learned sdf is
    not exactly 1-Lipschitz: a larger bound evaluates more points, a too small one can lose thin parts);
    coarse: the first level's cell width in grid steps (a power of 2).
    -> volume, spacing [3], the number of points evaluated
    """
    lo, hi = np.asarray(bounds_min, np.float64), np.asarray(bounds_max, np.float64)
    R = int(resolution)
    if R < 2 or coarse < 1 or coarse & (coarse - 1):
        raise ImavatarError(f"narrow-band grid: expected a resolution >= 2 and a power-of-2 level, got {R}, {coarse}")
    spacing = (hi - lo) / (R - 1)
    volume = np.zeros((R, R, R), np.float32)
    known = np.zeros((R, R, R), bool)
    evaluate = _Evaluator(sdf_fn, lattice_axes(lo, hi, R), volume, known, chunk, progress)

    # level 0: the whole coarse lattice, interpolated everywhere
    index = np.unique(np.r_[np.arange(0, R - 1, coarse), R - 1])
    grid = np.stack(np.meshgrid(index, index, index, indexing="ij"), -1).reshape(-1, 3)
    evaluate(grid)
    exact = volume[np.ix_(index, index, index)].copy()
    _linear_upsample(exact, index, volume)  # level 0's cells that are not refined: their corners' sign
    volume[np.ix_(index, index, index)] = exact
    cell_lo = np.stack(np.meshgrid(index[:-1], index[:-1], index[:-1], indexing="ij"), -1).reshape(-1, 3)
    cell_hi = np.stack(np.meshgrid(index[1:], index[1:], index[1:], indexing="ij"), -1).reshape(-1, 3)

    stride = coarse
    while stride > 1 and len(cell_lo):
        v = _corner_values(volume, cell_lo, cell_hi)  # [N, 8]
        diagonal = np.linalg.norm((cell_hi - cell_lo) * spacing, axis=1)
        may_cross = ((v <= 0).any(1) & (v >= 0).any(1)) | (np.abs(v).max(1) <= lipschitz * diagonal)
        if stride < coarse:  # level 0's cells are already filled
            _fill_cells(volume, known, cell_lo[~may_cross], cell_hi[~may_cross], stride)
        stride //= 2
        cell_lo, cell_hi = _children(cell_lo[may_cross], cell_hi[may_cross], stride)
        for s in range(0, len(cell_lo), CELL_BATCH):
            evaluate(np.where(CORNERS[None] == 1, cell_hi[s:s + CELL_BATCH, None],
                              cell_lo[s:s + CELL_BATCH, None]).reshape(-1, 3))
    evaluate.bar.close()
    return volume, spacing, evaluate.count


@torch.no_grad()
def band_canonical_mesh(avatar, resolution: int, progress: bool | None = None):
    """extract/avatar_mesh.py's canonical_mesh (marching cubes of the canonical level set in the bounding
    cube, largest component) from a narrow-band grid: the same mesh, for a fraction of the evaluations."""
    from ..extract.avatar_mesh import level_set_fn, mesh_radius
    from ..extract.marching import largest_component, mesh_from_grid

    field, cond, radius = level_set_fn(avatar), avatar.canonical_condition(), mesh_radius(avatar)

    def fn(points: torch.Tensor) -> torch.Tensor:
        points = points.to(avatar.device, avatar.dtype)
        return field(points, torch.zeros(points.shape[0], dtype=torch.long, device=points.device), cond)

    lo = np.full(3, -radius)
    volume, spacing, _ = sample_narrow_band(fn, lo, -lo, resolution, progress=bool(progress))
    return largest_component(mesh_from_grid(volume, lo, spacing))
