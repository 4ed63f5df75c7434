"""The meshing grid of the built-in head: a fisheye-warped lattice sampled in a narrow band.

A uniform grid fine enough for the lips and eyelids everywhere would be large.
The grid is warped by a smooth one-to-one fisheye instead: about 2.4 mm steps
over the face and ears, growing over the scalp, neck and back. The field is
evaluated exactly only near its zero level set.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates

from .sdf import norm


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


@dataclass(frozen=True)
class Fisheye:
    """x = center + q * g(|q * fine / radii|): spacing `fine` near center, `coarse` far away.

    g is non-decreasing in the radius, so the map is one-to-one.
    """

    center: tuple[float, float, float]
    radii: tuple[float, float, float]  # extent of the fine zone (metres)
    fine: float  # metres per grid step at the centre
    coarse: float  # metres per grid step far away
    blend: tuple[float, float] = (0.6, 1.6)  # normalised radius where spacing starts/stops growing

    def __call__(self, q: np.ndarray) -> np.ndarray:
        rho = norm(q * self.fine / np.asarray(self.radii))
        t = _smoothstep((rho - self.blend[0]) / (self.blend[1] - self.blend[0]))
        return np.asarray(self.center) + q * (self.fine + (self.coarse - self.fine) * t)[:, None]

    def extent(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid steps along each axis that reach the world box [lo, hi] from the centre."""
        out_lo, out_hi = np.zeros(3), np.zeros(3)
        for axis in range(3):
            for sign, target, out in ((-1, lo[axis], out_lo), (1, hi[axis], out_hi)):
                # position along an axis is monotone in q: bisection for the reaching step
                probe = lambda s: (self(np.eye(3)[axis][None] * sign * s)[0, axis] - target) * sign  # noqa: E731,B023
                a, b = 0.0, 1.0
                while probe(b) < 0:
                    b *= 2
                for _ in range(40):
                    m = 0.5 * (a + b)
                    a, b = (m, b) if probe(m) < 0 else (a, m)
                out[axis] = sign * b
        return out_lo, out_hi


STRIDE = 3  # coarse lattice step of the narrow-band sampling, in grid steps


def sample_narrow_band(sdf, warp: Fisheye, axes: list[np.ndarray]) -> np.ndarray:
    """sdf on the warped grid axes[0] x axes[1] x axes[2], exact only near the surface.

    The field is first sampled every STRIDE steps. If the surface passes through a
    coarse cell, every corner is within a cell diagonal of it, so only cells whose
    corners all have |sdf| below that (with a safety factor, as the field is a distance
    bound) are sampled at every grid point; the rest is interpolated from the coarse
    lattice. Interpolated values keep the right sign, which is all marching cubes
    needs away from the surface.
    """
    shape = tuple(len(a) for a in axes)
    coarse_axes = [a[::STRIDE] for a in axes]
    cshape = tuple(len(a) for a in coarse_axes)
    cx = warp(np.stack(np.meshgrid(*coarse_axes, indexing="ij"), -1).reshape(-1, 3)).reshape(*cshape, 3)
    cv = sdf(cx.reshape(-1, 3)).reshape(cshape)
    # per coarse cell: the largest corner-to-corner step (metres) and the smallest |sdf|
    step = np.zeros(tuple(n - 1 for n in cshape))
    for axis in range(3):
        d = norm(np.diff(cx, axis=axis))
        step = np.maximum(step, d[tuple(slice(0, n - 1) for n in cshape)])
    corners = np.abs(cv)
    far_corner = np.maximum.reduce([corners[i:cshape[0] - 1 + i, j:cshape[1] - 1 + j, k:cshape[2] - 1 + k]
                                    for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    near = far_corner < 2.0 * np.sqrt(3) * step
    # fine values: trilinear interpolation of the lattice, then exact values in the band
    fine_idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), 0)
    values = map_coordinates(cv, fine_idx.reshape(3, -1) / STRIDE, order=1).reshape(shape)
    cell = np.minimum(fine_idx // STRIDE, np.array([n - 2 for n in cshape])[:, None, None, None])
    band = near[cell[0], cell[1], cell[2]]
    idx = np.nonzero(band)
    q = np.stack([axes[i][idx[i]] for i in range(3)], -1)
    values[idx] = sdf(warp(q))
    return values


def grid_axes(warp: Fisheye, lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    """Grid-step coordinates along x, y, z covering the world box [lo, hi].

    Symmetric about x = 0, so a mirror-symmetric field meshes symmetrically; every
    axis spans a whole number of coarse cells (see sample_narrow_band).
    """
    q_lo, q_hi = warp.extent(np.asarray(lo, float), np.asarray(hi, float))
    half_x = STRIDE * np.ceil((max(-q_lo[0], q_hi[0]) + 1) / STRIDE)
    axes = [np.arange(-half_x, half_x + 1)]
    for a in (1, 2):
        start = np.floor(q_lo[a]) - 1
        count = STRIDE * np.ceil((np.ceil(q_hi[a]) + 1 - start) / STRIDE) + 1
        axes.append(start + np.arange(count))
    return axes


def sample_full(sdf, warp: Fisheye, axes: list[np.ndarray]) -> np.ndarray:
    """Reference for sample_narrow_band: sdf at every grid point."""
    q = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return sdf(warp(q)).reshape(tuple(len(a) for a in axes))
