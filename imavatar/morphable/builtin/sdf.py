"""Signed-distance primitives and smooth booleans (numpy, points [N, 3], metres).

The built-in head is a smooth composition of these shapes. Most are distance
bounds rather than exact distances; the composition only needs a clean zero
level set and a gradient that points outwards.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np


def norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis (faster than np.linalg.norm for [N, 3])."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (smooth union); k is the blend width in metres."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def smax(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Smooth maximum (smooth intersection / subtraction with -b)."""
    return -smin(-a, -b, k)


def ellipsoid(p: np.ndarray, center, radii) -> np.ndarray:
    """Distance bound to an axis-aligned ellipsoid. p: [N, 3] -> [N]."""
    radii = np.asarray(radii)
    q = (p - np.asarray(center)) / radii
    k0 = norm(q)
    k1 = norm(q / radii)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def ellipse_2d(u: np.ndarray, v: np.ndarray, ru: float, rv: float) -> np.ndarray:
    """Distance bound to an ellipse in a plane (coordinates u, v, radii ru, rv)."""
    k0 = np.hypot(u / ru, v / rv)
    k1 = np.hypot(u / ru ** 2, v / rv ** 2)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def disc(q: np.ndarray, center, radii_yz, thickness: float) -> np.ndarray:
    """A flat elliptical disc in the local y-z plane, rounded to half-thickness `thickness`.

    Unlike a very flat ellipsoid, its distance stays accurate far from the surface.
    """
    c = np.asarray(center)
    e = ellipse_2d(q[:, 1] - c[1], q[:, 2] - c[2], *radii_yz)  # in-plane distance to the ellipse
    return np.hypot(np.maximum(e, 0.0), q[:, 0] - c[0]) - thickness  # distance to the flat disc, less t


def sphere(p: np.ndarray, center, radius: float) -> np.ndarray:
    return norm(p - np.asarray(center)) - radius


def round_cone(p: np.ndarray, a, b, ra: float, rb: float) -> np.ndarray:
    """A capsule from a to b whose radius goes linearly from ra to rb. p: [N, 3] -> [N]."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return norm(p - closest) - (ra + (rb - ra) * t)


def rounded_box(p: np.ndarray, half, radius: float) -> np.ndarray:
    """Box of half sizes `half` (local, centred at 0) with edges rounded by `radius`."""
    q = np.abs(p) - (np.asarray(half) - radius)
    outside = norm(np.maximum(q, 0.0))
    inside = np.minimum(q.max(-1), 0.0)
    return outside + inside - radius


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def to_local(p: np.ndarray, center, R: np.ndarray) -> np.ndarray:
    """World points [N, 3] into a frame at `center` whose axes are the columns of R."""
    return (p - np.asarray(center)) @ R


def value_and_gradient(fn, p: np.ndarray, eps: float = 2e-4) -> tuple[np.ndarray, np.ndarray]:
    """A scalar field fn: [N, 3] -> [N] and its central-difference gradient [N, 3], in one call."""
    offsets = np.eye(3) * eps
    stacked = np.concatenate([p] + [p + o for o in offsets] + [p - o for o in offsets])
    vals = fn(stacked).reshape(7, len(p))
    return vals[0], (vals[1:4] - vals[4:]).T / (2 * eps)


# ----------------------------------------------------------------- CSG program
@dataclass(frozen=True)
class Step:
    """One smooth boolean: d <- op(d, shape(p), k), where shape only matters inside [lo, hi]."""

    op: str  # "union" or "carve"
    shape: Callable[[np.ndarray], np.ndarray]  # [N, 3] -> [N]
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    k: float


def ellipsoid_bounds(center, radii) -> tuple[np.ndarray, np.ndarray]:
    c, r = np.asarray(center, float), np.asarray(radii, float)
    return c - r, c + r


def ball_bounds(center, radius: float) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(center, float)
    return c - radius, c + radius


def merge_bounds(*bounds) -> tuple[np.ndarray, np.ndarray]:
    return np.min([b[0] for b in bounds], 0), np.max([b[1] for b in bounds], 0)


def evaluate(base: Callable[[np.ndarray], np.ndarray], steps: Sequence[Step], p: np.ndarray,
             margin: float) -> np.ndarray:
    """Run a CSG program on points p [N, 3] -> [N].

    Each step is evaluated only on points near its box: within `margin`, plus its own
    blend width, plus the widest blend of the steps after it (a later smooth union
    mixes in the values this step left up to that far away). Farther away the shape
    cannot change a value within `margin` of the zero level set, nor any sign: values
    are exact near the surface and correctly signed everywhere. Put wide blends first.
    """
    d = base(p)
    later_k = np.maximum.accumulate([s.k for s in steps][::-1])[::-1]  # max k of steps i..end
    cols = [np.ascontiguousarray(p[:, i]) for i in range(3)]
    for i, step in enumerate(steps):
        pad = margin + step.k + (later_k[i + 1] if i + 1 < len(steps) else 0.0)
        inside = np.ones(len(p), dtype=bool)
        for c, lo, hi in zip(cols, step.lo, step.hi):
            inside &= (c >= lo - pad) & (c <= hi + pad)
        idx = np.flatnonzero(inside)
        if idx.size == 0:
            continue
        s = step.shape(p[idx])
        if step.op == "union":
            d[idx] = smin(d[idx], s, step.k)
        else:
            d[idx] = smax(d[idx], -s, step.k)
    return d
