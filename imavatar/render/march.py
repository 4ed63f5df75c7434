"""Ray-marching building blocks of both tracers (render/dense.py, the reference, and
render/fast.py): per-ray results, sdf samples on rays through the correspondence search,
the minimum-sdf record of misses, the first sign change of uniform samples, Illinois secant
refinement, and the finishing of misses. Each is checked on analytic sdfs (tests/render/test_dense.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from ..deform.search import select_min_sdf
from .config import TracerConfig
from .rays import closest_to_center


@dataclass
class TraceResult:
    """Per ray (flattened [M] = [B*N]), no gradients."""

    hit: Tensor  # [M] bool: a surface intersection was found
    t: Tensor  # [M] distance along the ray of x_d
    x_d: Tensor  # [M, 3] deformed point: the surface point, or x_d* for misses
    x_c: Tensor  # [M, 3] its canonical correspondence
    sdf: Tensor  # [M] sdf at x_c (+inf where there is no valid correspondence)
    valid: Tensor  # [M] bool: x_c is a converged correspondence of x_d
    stats: dict = field(default_factory=dict)  # counters for the caller (e.g. the fast path's seeds)

    @classmethod
    def empty(cls, M: int, dtype, device) -> "TraceResult":
        z = lambda *s: torch.zeros(*s, dtype=dtype, device=device)  # noqa: E731
        return cls(torch.zeros(M, dtype=torch.bool, device=device), z(M), z(M, 3), z(M, 3),
                   torch.full((M,), float("inf"), dtype=dtype, device=device),
                   torch.zeros(M, dtype=torch.bool, device=device))

    def put(self, rows: Tensor, hit: bool, t: Tensor, x_d: Tensor, x_c: Tensor, sdf: Tensor, valid: Tensor) -> None:
        self.hit[rows] = hit
        self.t[rows], self.x_d[rows], self.x_c[rows] = t, x_d, x_c
        self.sdf[rows], self.valid[rows] = sdf, valid


@dataclass
class Samples:
    """Evaluated points along rays: [m] each."""

    t: Tensor
    x_d: Tensor  # [m, 3]
    x_c: Tensor  # [m, 3]
    sdf: Tensor  # +inf where invalid
    valid: Tensor

    def take(self, i: Tensor) -> "Samples":
        return Samples(self.t[i], self.x_d[i], self.x_c[i], self.sdf[i], self.valid[i])


class Marcher:
    """Evaluates the canonical sdf of points on rays, via the correspondence search.

    `seed_fn(x_d [m, 3], rows [m]) -> [m, K, 3]` (optional) replaces the deformer's
    default initial guesses (the fast path seeds from the coarse mesh).
    """

    def __init__(self, avatar, cond, origins: Tensor, dirs: Tensor, frame: Tensor, chunk: int,
                 seed_fn=None):
        self.avatar, self.cond = avatar, cond
        self.o, self.d, self.frame, self.chunk, self.seed_fn = origins, dirs, frame, chunk, seed_fn

    @torch.no_grad()
    def eval(self, t: Tensor, rows: Tensor) -> Samples:
        """t: [m] distances on rays `rows` [m] -> Samples (min-sdf candidate per point)"""
        x_d = self.o[rows] + t[:, None] * self.d[rows]
        frame = self.frame[rows]
        init = None if self.seed_fn is None else self.seed_fn(x_d, rows)
        cands, ok = self.avatar.deformer.search_points(x_d, frame, self.cond, init)
        x_c, sdf, valid = select_min_sdf(cands, ok, frame,
                                         lambda x, f: self.avatar.sdf_points(x, f, self.cond), self.chunk)
        return Samples(t, x_d, x_c, sdf, valid)


class MinTracker:
    """Per ray, the evaluated point of minimum sdf (x_d* of the mask loss)."""

    def __init__(self, M: int, dtype, device):
        self.best = TraceResult.empty(M, dtype, device)

    def update(self, rows: Tensor, s: Samples) -> None:
        """rows: [m] unique ray indices with one sample each"""
        better = s.valid & (s.sdf < self.best.sdf[rows])
        r = rows[better]
        self.best.put(r, False, s.t[better], s.x_d[better], s.x_c[better], s.sdf[better], s.valid[better])

    def update_many(self, rows: Tensor, s: Samples, n: int) -> None:
        """rows: [m] unique rays with n consecutive samples each (Samples of length m n)"""
        sdf = s.sdf.reshape(-1, n)
        j = sdf.argmin(1)
        self.update(rows, s.take(torch.arange(rows.numel(), device=rows.device) * n + j))


def first_crossing(sdf: Tensor) -> tuple[Tensor, Tensor]:
    """sdf: [m, S] samples along rays (+inf = invalid = outside)
    -> has [m] bool, index [m] of the first sample inside (sdf < 0)"""
    inside = sdf < 0
    return inside.any(1), inside.to(torch.uint8).argmax(1)


@torch.no_grad()
def secant_refine(march: Marcher, rows: Tensor, a: Samples, b: Samples, steps: int) -> Samples:
    """Secant steps inside brackets a (outside, sdf > 0) .. b (inside, sdf < 0) on rays `rows`.

    Regula falsi with the Illinois rule (an end kept twice in a row has its sdf halved
    in the secant formula), so a long bracket on a curved sdf still converges quickly.
    Where a's sdf is unknown (+inf, invalid), the step bisects instead.
    Returns the valid evaluated point of smallest |sdf| (b itself at worst).
    """
    ta, sa, tb, sb = a.t.clone(), a.sdf.clone(), b.t.clone(), b.sdf.clone()
    best = Samples(b.t.clone(), b.x_d.clone(), b.x_c.clone(), b.sdf.clone(), b.valid.clone())
    last = torch.zeros_like(ta, dtype=torch.int8)  # +1: a moved last, -1: b moved last
    for _ in range(steps):
        if rows.numel() == 0:
            break
        sec = ta - sa * (tb - ta) / (sb - sa)
        tm = torch.where(torch.isfinite(sa) & (sb < sa), sec, 0.5 * (ta + tb))
        tm = torch.minimum(torch.maximum(tm, torch.minimum(ta, tb)), torch.maximum(ta, tb))
        m = march.eval(tm, rows)
        closer = m.valid & (m.sdf.abs() < best.sdf.abs())
        best.t[closer], best.x_d[closer], best.x_c[closer] = m.t[closer], m.x_d[closer], m.x_c[closer]
        best.sdf[closer], best.valid[closer] = m.sdf[closer], m.valid[closer]
        outside = m.sdf > 0
        sb = torch.where(outside & (last == 1), 0.5 * sb, sb)  # Illinois: b kept twice
        sa = torch.where(~outside & (last == -1), 0.5 * sa, sa)  # Illinois: a kept twice
        ta, sa = torch.where(outside, tm, ta), torch.where(outside, m.sdf, sa)
        tb, sb = torch.where(outside, tb, tm), torch.where(outside, sb, m.sdf)
        last = torch.where(outside, torch.ones_like(last), -torch.ones_like(last))
    return best


@torch.no_grad()
def sample_rays(march: Marcher, rows: Tensor, lo: Tensor, hi: Tensor, n: int, tracker: MinTracker,
                chunk_points: int) -> tuple[Tensor, Samples, Samples]:
    """n uniform samples in [lo, hi] on rays `rows`; records min-sdf samples in `tracker`.

    -> crossed [m] bool, bracket ends (a: last outside sample, b: first inside sample)
    for the crossed rays (a is the first sample itself when the ray starts inside).
    """
    frac = torch.linspace(0, 1, n, dtype=lo.dtype, device=lo.device)
    per = max(1, chunk_points // n)
    crossed, a_parts, b_parts = [], [], []
    for s in range(0, rows.numel(), per):
        r, l, h = rows[s:s + per], lo[s:s + per], hi[s:s + per]
        ts = l[:, None] + (h - l)[:, None] * frac  # [m, n]
        ev = march.eval(ts.reshape(-1), r.repeat_interleave(n))
        tracker.update_many(r, ev, n)
        has, i = first_crossing(ev.sdf.reshape(-1, n))
        base = torch.arange(r.numel(), device=r.device) * n
        crossed.append(has)
        a_parts.append(ev.take((base + (i - 1).clamp_min(0))[has]))
        b_parts.append(ev.take((base + i)[has]))
    cat = lambda parts: Samples(*[torch.cat([getattr(p, k) for p in parts]) for k in  # noqa: E731
                                  ("t", "x_d", "x_c", "sdf", "valid")])
    if not crossed:
        e = march.eval(lo[:0], rows[:0])
        return torch.zeros(0, dtype=torch.bool, device=rows.device), e, e
    return torch.cat(crossed), cat(a_parts), cat(b_parts)


@torch.no_grad()
def finish_misses(march: Marcher, out: TraceResult, tracker: MinTracker, o: Tensor, d: Tensor,
                  cfg: TracerConfig, search_unseen: bool = True) -> None:
    """Misses get their minimum-sdf sample; rays never sampled get the point closest to the
    bounding-sphere centre (searched only with `search_unseen`)."""
    miss = ~out.hit
    b = tracker.best
    seen = miss & b.valid
    out.put(seen.nonzero()[:, 0], False, b.t[seen], b.x_d[seen], b.x_c[seen], b.sdf[seen], b.valid[seen])
    rows = (miss & ~b.valid).nonzero()[:, 0]
    if rows.numel() and search_unseen:
        ev = march.eval(closest_to_center(o[rows], d[rows], cfg.bounding_center), rows)
        out.put(rows, False, ev.t, ev.x_d, ev.x_c, ev.sdf, ev.valid)
