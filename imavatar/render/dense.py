"""The reference non-rigid ray marcher (IDR's tracer in deformed space, SNARF's search).

For every ray inside the bounding sphere:
1. sphere tracing with the canonical sdf of each point's correspondence, as long as
   it is safe: a point without a valid correspondence stops it, a negative sdf
   brackets the surface (the step overshot), too many steps hand over to 2.;
2. uniform samples over the rest of the ray (and over the whole ray for rays that
   sphere tracing lost or saw leave the sphere), first sign change from outside to
   inside;
3. secant refinement of the bracket.
Rays without a surface get x_d*, their sample of minimum sdf, for the mask loss.
Slow and simple on purpose: this is the oracle the fast path is tested against.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from ..deform.base import frames_of
from ..deform.search import select_min_sdf
from .config import TracerConfig
from .rays import Rays, closest_to_center, sphere_intersection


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
def trace_dense(avatar, cond, rays: Rays, cfg: TracerConfig | None = None) -> TraceResult:
    """Reference tracer. -> TraceResult over the B*N flattened rays."""
    o, d = rays.flat()
    frame = frames_of(rays.batch_size, rays.num_rays, o.device)
    return trace_dense_flat(avatar, cond, o, d, frame, cfg)


@torch.no_grad()
def trace_dense_flat(avatar, cond, o: Tensor, d: Tensor, frame: Tensor,
                     cfg: TracerConfig | None = None) -> TraceResult:
    """o, d: [M, 3] rays, frame: [M] index into cond -> TraceResult [M]"""
    cfg = cfg or TracerConfig()
    o, d = o.detach(), d.detach()
    M = o.shape[0]
    out = TraceResult.empty(M, o.dtype, o.device)
    tracker = MinTracker(M, o.dtype, o.device)
    march = Marcher(avatar, cond.detach(), o, d, frame, cfg.chunk)
    t_near, t_far, inside = sphere_intersection(o, d, cfg.bounding_radius, cfg.bounding_center)

    # 1. sphere tracing
    t, t_lo = t_near.clone(), t_near.clone()
    sample_from = torch.full_like(t_near, float("nan"))  # where sampling starts; nan = not needed
    brackets: list[tuple[Tensor, Samples, Samples]] = []
    last_out: Samples | None = None  # the last outside point of every tracing ray
    rows = inside.nonzero()[:, 0]
    for step in range(cfg.sphere_steps):
        if rows.numel() == 0:
            break
        ev = march.eval(t[rows], rows)
        tracker.update(rows, ev)
        on = ev.valid & (ev.sdf.abs() < cfg.sphere_eps)
        neg = ev.valid & (ev.sdf <= -cfg.sphere_eps)
        pos = ev.valid & (ev.sdf >= cfg.sphere_eps)
        entry_inside = neg if step == 0 else torch.zeros_like(neg)
        done = on | entry_inside  # a ray entering the sphere inside the surface counts as hit there
        out.put(rows[done], True, ev.t[done], ev.x_d[done], ev.x_c[done], ev.sdf[done], ev.valid[done])
        overshot = neg & ~entry_inside
        if overshot.any():
            brackets.append((rows[overshot], last_out.take(overshot), ev.take(overshot)))
        sample_from[rows[~ev.valid]] = t_lo[rows[~ev.valid]]  # unsafe: sample from the last safe point
        t_lo[rows[pos]] = t[rows[pos]]
        t_next = t[rows] + cfg.sphere_safety * ev.sdf.clamp_min(0)
        left = pos & (t_next > t_far[rows])
        sample_from[rows[left]] = t_near[rows[left]]  # re-checked over the whole ray, as IDR does
        going = pos & ~left
        t[rows[going]] = t_next[going]
        last_out = ev.take(going)
        rows = rows[going]
    sample_from[rows] = t_lo[rows]  # out of steps

    # 2. uniform sampling of the rays sphere tracing did not resolve
    rows = (~torch.isnan(sample_from)).nonzero()[:, 0]
    if rows.numel():
        crossed, a, b = sample_rays(march, rows, sample_from[rows], t_far[rows], cfg.n_samples, tracker,
                                    cfg.chunk * 8)
        rows = rows[crossed]
        starts_inside = b.t <= sample_from[rows]
        out.put(rows[starts_inside], True, b.t[starts_inside], b.x_d[starts_inside], b.x_c[starts_inside],
                b.sdf[starts_inside], b.valid[starts_inside])
        keep = ~starts_inside
        brackets.append((rows[keep], a.take(keep), b.take(keep)))

    # 3. secant refinement
    for rows, a, b in brackets:
        s = secant_refine(march, rows, a, b, cfg.secant_steps)
        out.put(rows, True, s.t, s.x_d, s.x_c, s.sdf, s.valid)

    finish_misses(march, out, tracker, o, d, cfg)
    return out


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
