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
Slow and simple on purpose: this is the oracle the fast path is tested against; render/fast.py
shares its building blocks (render/march.py) but never imports this module.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..deform.base import frames_of
from .config import TracerConfig
from .march import Marcher, MinTracker, Samples, TraceResult, finish_misses, sample_rays, secant_refine
from .rays import Rays, sphere_intersection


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
