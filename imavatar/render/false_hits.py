"""The mask term's point for rays that hit the surface where the mask says background (false hits).

A hit's canonical point carries the gradient of its surface constraints (Eq. 8-9): sdf(x_c) = 0 and
w(x_c) on the ray hold for every parameter value, so d sdf(x_c) / d params = 0 and the mask term,
evaluated there, cannot push a false surface back (measured on a trained volume avatar: gradient
norm 1e-9 for its false hits, 0.13 for the same rays at the point below). IDR, which IMAvatar's mask
loss follows, gives these rays the minimum-sdf point over the ray behind the hit instead: a point
inside the surface whose sdf the mask term raises. Here: `samples` points over a window of `window`
behind the hit, correspondences seeded at the hit's canonical point, and the minimum's point carries
the non-surface gradient of misses (w(x_c) = x_d* held, Eq. 10).

    sdf = behind_hit_sdf(avatar, cond, rays, out.depth.reshape(-1), out.x_c.reshape(-1, 3),
                         out.x_d.reshape(-1, 3), rows, window, samples)   # [m], with gradients
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..deform.base import frames_of
from .implicit_grad import attach_nonsurface_gradient
from .march import Marcher, MinTracker
from .rays import Rays


@torch.no_grad()
def behind_hit_points(avatar, cond, rays: Rays, depth: Tensor, x_c: Tensor, rows: Tensor, window: float,
                      samples: int, chunk: int = 65536):
    """The minimum-sdf sample of each hit ray `rows` [m] (flattened indices) over (t, t + window].

    depth: [M] hit distances along the unit rays, x_c: [M, 3] the hits' canonical points (the seeds)
    -> x_c [m, 3], x_d [m, 3], sdf [m], valid [m] bool (False: no sample found a correspondence)."""
    o, d = (v.detach() for v in rays.flat())
    frame = frames_of(rays.batch_size, rays.num_rays, o.device)
    seeds = x_c.detach()
    march = Marcher(avatar, cond.detach(), o, d, frame, chunk, seed_fn=lambda _x_d, r: seeds[r][:, None])
    tracker = MinTracker(o.shape[0], o.dtype, o.device)
    steps = torch.arange(1, samples + 1, dtype=o.dtype, device=o.device) * (window / samples)  # [S]
    t = (depth.detach()[rows][:, None] + steps).reshape(-1)  # [m S], each ray's samples together
    tracker.update_many(rows, march.eval(t, rows.repeat_interleave(samples)), samples)  # one search for all
    best = tracker.best
    return best.x_c[rows], best.x_d[rows], best.sdf[rows], best.valid[rows]


def behind_hit_sdf(avatar, cond, rays: Rays, depth: Tensor, x_c: Tensor, x_d: Tensor, rows: Tensor,
                   window: float, samples: int) -> Tensor:
    """Mask-term sdf [m] with gradients for the false hits `rows` [m] (flattened): at the minimum-sdf point
    behind each hit, or, where no sample there found a correspondence, at the hit's own point held to its
    deformed position (sdf ~ 0, still a gradient that raises it). depth [M], x_c [M, 3], x_d [M, 3]: the hits'."""
    if rows.numel() == 0:
        return x_c.new_zeros(0)
    o, _ = rays.flat()
    frame = frames_of(rays.batch_size, rays.num_rays, o.device)[rows]
    bx_c, bx_d, _, valid = behind_hit_points(avatar, cond, rays, depth, x_c, rows, window, samples)
    keep = valid[:, None]
    start_c = torch.where(keep, bx_c, x_c.detach()[rows])
    target = torch.where(keep, bx_d, x_d.detach()[rows])
    held = attach_nonsurface_gradient(avatar, start_c, frame, cond, target)
    return avatar.sdf_points(held, frame, cond)
