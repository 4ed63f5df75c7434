"""The mesh-seeded fast tracer (the speed-up the paper suggests).

Per frame: deform the coarse canonical mesh with Eq. 5 (per-vertex fields baked at
the last refresh), rasterise triangle ids, and seed every ray from its mesh point.
- rays that hit the mesh: Broyden on F(x_c) = [ray constraints, sdf] = 0 directly
  (three equations, three unknowns), its initial Jacobian taken from the seed
  triangle; a root where the sdf rises along the ray (an exit) is rejected;
- rays the refinement cannot settle, and mesh misses within `band_px` of the mesh
  silhouette: a short local march around the mesh depth with seeded
  correspondences; a sign change is solved by one batched Broyden on the surface
  constraints, seeded inside its bracket; rays without one get their x_d*;
- other misses: one seeded correspondence at the depth of the nearest mesh point
  gives x_d* for the mask loss; frames where the mesh is not visible fall back to
  the point closest to the bounding-sphere centre.
A local window that starts inside the surface is marched uniformly over the whole ray.
The result has the same meaning as trace_dense's and is tested against it; the two share
only the building blocks of render/march.py.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt
from torch import Tensor

from ..deform.base import frames_of
from ..deform.broyden import broyden
from ..errors import ImavatarError
from .coarse_mesh import CoarseMesh
from .config import TracerConfig
from .constraints import ray_basis, surface_constraints, surface_residual
from .march import Marcher, MinTracker, Samples, TraceResult, finish_misses, sample_rays
from .rays import Rays, sphere_intersection
from .raycast import clamp_barycentric, ray_triangle


def triangle_jacobian(tri_c: Tensor, tri_d: Tensor) -> tuple[Tensor, Tensor]:
    """Deformation gradient of a mesh triangle and its canonical normal.

    tri_c, tri_d: [m, 3, 3] canonical and deformed vertices -> J [m, 3, 3] with
    J e_c = e_d for both edges and J n_c = n_d for the unit normals (identity for
    degenerate triangles), n_c [m, 3]
    """
    def frame_of(tri):
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        n = torch.nn.functional.normalize(torch.cross(e1, e2, dim=-1), dim=-1)
        return torch.stack([e1, e2, n], -1), n  # columns

    A_c, n_c = frame_of(tri_c)
    A_d, _ = frame_of(tri_d)
    A_inv, info = torch.linalg.inv_ex(A_c)
    J = A_d @ A_inv
    ok = (info == 0) & torch.isfinite(J).all(-1).all(-1)
    eye = torch.eye(3, dtype=J.dtype, device=J.device).expand_as(J)
    return torch.where(ok[:, None, None], J, eye), n_c


@torch.no_grad()
def refine_surface(avatar, x_c0: Tensor, frame: Tensor, cond, origins: Tensor, dirs: Tensor,
                   cfg: TracerConfig, J_w0: Tensor | None = None, grad0: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Solve the surface constraints F(x_c) = 0 (see constraints.py) from mesh seeds by Broyden.

    The initial Jacobian of F is [u1^T J_w; u2^T J_w; grad f^T]. With J_w0 (the seed
    triangle's deformation gradient) and grad0 (its unit normal: an sdf has a unit
    gradient) it costs nothing; otherwise it is evaluated exactly by autograd.
    x_c0: [m, 3] seeds, frame: [m], origins, dirs: [m, 3], J_w0: [m, 3, 3], grad0: [m, 3]
    -> x_c [m, 3], converged [m]
    """
    xs, ok = [], []
    for s in range(0, x_c0.shape[0], cfg.chunk):
        sl = slice(s, s + cfg.chunk)
        o, d, f = origins[sl], dirs[sl], frame[sl]
        if J_w0 is None:
            _, J = surface_constraints(avatar, x_c0[sl], f, cond, o, d)
        else:
            u1, u2 = ray_basis(d)
            J = torch.stack([(u1[:, :, None] * J_w0[sl]).sum(1), (u2[:, :, None] * J_w0[sl]).sum(1), grad0[sl]], 1)
        J_inv, info = torch.linalg.inv_ex(J)
        J_inv = torch.where(((info == 0) & torch.isfinite(J_inv).all(-1).all(-1))[:, None, None], J_inv,
                            torch.zeros_like(J_inv))
        res = broyden(lambda x, i: surface_residual(avatar, x, f[i], cond, o[i], d[i]), x_c0[sl], J_inv,
                      cfg.newton_steps, cfg.newton_tol, cfg.newton_max_residual)
        xs.append(res.x)
        ok.append(res.valid)
    if not xs:
        return x_c0.clone(), torch.zeros(0, dtype=torch.bool, device=x_c0.device)
    return torch.cat(xs), torch.cat(ok)


def _pixel_lookup(ids: Tensor, uv: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """ids: [H, W] triangle ids (-1 none), uv: [N, 2] pixels
    -> own triangle [N], nearest visible triangle [N], pixel distance to it [N]"""
    H, W = ids.shape
    col = uv[:, 0].floor().long().clamp(0, W - 1).cpu()
    row = uv[:, 1].floor().long().clamp(0, H - 1).cpu()
    ids_np = ids.cpu().numpy()
    covered = ids_np >= 0
    if not covered.any():
        none = torch.full((uv.shape[0],), -1, dtype=torch.long)
        return none, none, torch.full((uv.shape[0],), float("inf"))
    dist, (ii, jj) = distance_transform_edt(~covered, return_indices=True)
    nearest = ids_np[ii, jj]
    own = torch.from_numpy(ids_np[row, col])
    return own, torch.from_numpy(nearest[row, col]), torch.from_numpy(dist[row, col].astype(np.float64))


@torch.no_grad()
def mesh_seeds(avatar, cond, rays: Rays, mesh: CoarseMesh, rasterizer) -> dict:
    """Per ray (flattened): whether its own pixel sees the mesh, whether any mesh pixel exists,
    the pixel distance to the nearest one, and the mesh point on (or nearest to) the ray:
    x_c0 [M, 3], x_d0 [M, 3], t0 [M], with its triangle's deformation gradient J_w0
    [M, 3, 3] and canonical normal n_c0 [M, 3]."""
    o, d = rays.flat()
    H, W = rays.image_size
    B, N = rays.batch_size, rays.num_rays
    own, near, dist = [], [], []
    tri_d = torch.zeros(B * N, 3, 3, dtype=o.dtype, device=o.device)
    tri_c = torch.zeros_like(tri_d)
    for b in range(B):
        verts_d = mesh.deform(avatar.deformer, cond, b).to(o.dtype)
        ids = rasterizer.triangle_ids(verts_d, mesh.faces, rays.world_mat[b].detach(), rays.K[b].detach(), H, W)
        ob, nb, db = _pixel_lookup(ids, rays.uv[b].detach())
        seed = torch.where(ob >= 0, ob, nb).to(o.device)
        has = seed >= 0
        rows = torch.arange(b * N, (b + 1) * N, device=o.device)[has]
        f = mesh.faces[seed[has]]
        tri_d[rows], tri_c[rows] = verts_d[f], mesh.verts[f].to(o.dtype)
        own.append(ob)
        near.append(nb)
        dist.append(db)
    own = torch.cat(own).to(o.device)
    near = torch.cat(near).to(o.device)
    has_seed = (own >= 0) | (near >= 0)
    t, bary = ray_triangle(o, d, tri_d)
    bary = clamp_barycentric(torch.nan_to_num(bary, nan=1 / 3, posinf=1 / 3, neginf=1 / 3))
    x_d0 = (bary[..., None] * tri_d).sum(1)
    x_c0 = (bary[..., None] * tri_c).sum(1)
    J_w0, n_c0 = triangle_jacobian(tri_c, tri_d)
    return {"own": own >= 0, "has_seed": has_seed, "px_dist": torch.cat(dist).to(o.device, o.dtype),
            "x_c0": x_c0, "x_d0": x_d0, "t0": ((x_d0 - o) * d).sum(-1), "J_w0": J_w0, "n_c0": n_c0}


@torch.no_grad()
def trace_fast(avatar, cond, rays: Rays, mesh: CoarseMesh, rasterizer, cfg: TracerConfig | None = None,
               need_misses: bool = True) -> TraceResult:
    """Fast tracer; same output as trace_dense. Needs rays with a camera (Rays.from_pixels).

    need_misses=False skips the x_d* search of misses away from the silhouette (images
    for viewing need no mask loss); those misses are returned without a correspondence.
    """
    cfg = cfg or TracerConfig()
    if not rays.has_camera:
        raise ImavatarError("fast tracer: rays need pixel positions and a camera (use Rays.from_pixels)")
    cond = cond.detach()
    o, d = (x.detach() for x in rays.flat())
    M = o.shape[0]
    frame = frames_of(rays.batch_size, rays.num_rays, o.device)
    out = TraceResult.empty(M, o.dtype, o.device)
    tracker = MinTracker(M, o.dtype, o.device)
    t_near, t_far, _ = sphere_intersection(o, d, cfg.bounding_radius, cfg.bounding_center)
    job = _Job(avatar, cond, o, d, frame, t_near, t_far, cfg, out, tracker)
    if mesh.empty:
        if need_misses:
            finish_misses(Marcher(avatar, cond, o, d, frame, cfg.chunk), out, tracker, o, d, cfg)
        return out
    seeds = mesh_seeds(avatar, cond, rays, mesh, rasterizer)
    J_inv0, info = torch.linalg.inv_ex(seeds["J_w0"])
    J_inv0 = torch.where((info == 0)[:, None, None], J_inv0, torch.eye(3, dtype=o.dtype, device=o.device))

    failed = _refine_mesh_hits(job, seeds, J_inv0)
    march, band = _march_band(job, seeds, J_inv0, failed)
    if not need_misses:
        finish_misses(march, out, tracker, o, d, cfg, search_unseen=False)
        return out
    _seed_other_misses(job, seeds, march, band)
    finish_misses(Marcher(avatar, cond, o, d, frame, cfg.chunk), out, tracker, o, d, cfg)
    return out


RAY_TOL = 1e-3  # scaled units (the head is ~0.64 wide): well under a pixel at 512 px
# Broyden steps of a bracket solve: its seed is already the regula-falsi point, and each step
# is a network call on a few dozen rays (1.37x the astronaut's trace with 12 steps, 1.88x with 6)
BRACKET_STEPS = 6


@dataclass
class _Job:
    """One fast trace: flattened rays [M], their frames and bounding-sphere interval, the result being filled."""

    avatar: object
    cond: object
    o: Tensor
    d: Tensor
    frame: Tensor
    t_near: Tensor
    t_far: Tensor
    cfg: TracerConfig
    out: TraceResult
    tracker: MinTracker

    def unpack(self) -> tuple:
        return (self.avatar, self.cond, self.o, self.d, self.frame, self.t_near, self.t_far, self.cfg, self.out,
                self.tracker)


def _refine_mesh_hits(job: _Job, seeds: dict, J_inv0: Tensor) -> Tensor:
    """Rays that hit the mesh: Broyden on F(x_c) = 0 from the mesh point -> [M] bool: the refinement failed."""
    avatar, cond, o, d, frame, t_near, t_far, cfg, out, tracker = job.unpack()
    x_c0 = seeds["x_c0"]
    M = o.shape[0]
    rows = seeds["own"].nonzero()[:, 0]
    x_c, conv = refine_surface(avatar, x_c0[rows], frame[rows], cond, o[rows], d[rows], cfg,
                               seeds["J_w0"][rows], seeds["n_c0"][rows])
    x_d = avatar.deformer.forward_points(x_c, frame[rows], cond)
    t = ((x_d - o[rows]) * d[rows]).sum(-1)
    # F = 0 also holds where the ray leaves the surface: near grazing, the root found can be
    # the exit of a thin slab. An entry has the sdf falling along the ray; the deformed
    # normal (Eq. 6) uses the seed triangle's deformation gradient, the sdf gradient is exact.
    _, _, grad = avatar.sdf_gradient(x_c, frame[rows], cond)
    falling = ((J_inv0[rows].transpose(1, 2) @ grad[..., None])[..., 0] * d[rows]).sum(-1) < 0
    conv &= falling & (t > 0) & (t <= t_far[rows])
    r = rows[conv]
    out.put(r, True, t[conv], x_d[conv], x_c[conv], avatar.sdf_points(x_c[conv], frame[r], cond),
            torch.ones_like(r, dtype=torch.bool))
    failed = torch.zeros(M, dtype=torch.bool, device=o.device)
    failed[rows[~conv]] = True
    out.stats.update(mesh_hits=int(rows.numel()), refine_failed=int((~conv).sum()))
    return failed


def _march_band(job: _Job, seeds: dict, J_inv0: Tensor, failed: Tensor) -> tuple[Marcher, Tensor]:
    """Silhouette band and refinement failures: a local march around the mesh depth
    -> the seeded marcher, [M] bool: the rays it covered."""
    avatar, cond, o, d, frame, t_near, t_far, cfg, out, tracker = job.unpack()
    x_c0, t0, x_d0 = seeds["x_c0"], seeds["t0"], seeds["x_d0"]

    # correspondences seeded at the mesh point moved by the inverse triangle deformation gradient
    def seed_fn(x_d: Tensor, r: Tensor) -> Tensor:
        return (x_c0[r] + (J_inv0[r] @ (x_d - x_d0[r])[..., None])[..., 0])[:, None]

    march = Marcher(avatar, cond, o, d, frame, cfg.chunk, seed_fn)
    band = failed | (~seeds["own"] & seeds["has_seed"] & (seeds["px_dist"] <= cfg.band_px))
    rows = band.nonzero()[:, 0]
    if rows.numel():
        lo = torch.maximum(t0[rows] - cfg.local_window, t_near[rows])
        hi = torch.maximum(torch.minimum(t0[rows] + cfg.local_window, t_far[rows]), lo + 1e-6)
        crossed, a, b = sample_rays(march, rows, lo, hi, cfg.local_samples, tracker, cfg.chunk * 8)
        rows, lo = rows[crossed], lo[crossed]
        first = b.t <= lo  # the window's first sample is already inside
        entry = first & (lo <= t_near[rows])  # ... at the sphere entry: a hit there, as in trace_dense
        out.put(rows[entry], True, b.t[entry], b.x_d[entry], b.x_c[entry], b.sdf[entry], b.valid[entry])
        keep = ~first
        s = bracket_roots(job, rows[keep], a.take(keep), b.take(keep), seeds["J_w0"][rows[keep]],
                          seeds["n_c0"][rows[keep]])
        out.put(rows[keep], True, s.t, s.x_d, s.x_c, s.sdf, s.valid)
        deep = rows[first & ~entry]
        if deep.numel():  # the window began inside the surface: uniform samples over the whole ray decide
            whole = Marcher(avatar, cond, o, d, frame, cfg.chunk)
            crossed, a, b = sample_rays(whole, deep, t_near[deep], t_far[deep], cfg.n_samples, tracker, cfg.chunk * 8)
            rows = deep[crossed]
            entry = b.t <= t_near[rows]
            out.put(rows[entry], True, b.t[entry], b.x_d[entry], b.x_c[entry], b.sdf[entry], b.valid[entry])
            r = rows[~entry]
            s = bracket_roots(job, r, a.take(~entry), b.take(~entry), seeds["J_w0"][r], seeds["n_c0"][r])
            out.put(r, True, s.t, s.x_d, s.x_c, s.sdf, s.valid)
    return march, band


def bracket_roots(job: _Job, rows: Tensor, a: Samples, b: Samples, J_w0: Tensor, n_c0: Tensor) -> Samples:
    """The surface point inside brackets a (outside) .. b (inside) on rays `rows` [m].

    One Broyden solve of the surface constraints F(x_c) = 0 for all rays together, seeded by
    linear interpolation of the bracket's ends with the seed triangle's Jacobian (J_w0 [m, 3, 3],
    n_c0 [m, 3]). Secant steps would each run a correspondence search on a few dozen rays, and
    that per-call overhead dominated the band's cost. Where the solve does not converge inside
    the bracket (about 10 % of the band), its iterate is kept if it lies inside the bracket,
    within RAY_TOL of the ray and closer to the surface than b; otherwise b itself (the first
    sample inside, a converged correspondence less than one window sample from the surface).
    """
    avatar, cond, o, d, frame, t_near, t_far, cfg, out, tracker = job.unpack()
    if rows.numel() == 0:
        return b
    known = torch.isfinite(a.sdf) & a.valid
    w = torch.where(known, a.sdf / (a.sdf - b.sdf).clamp_min(1e-12), torch.full_like(a.sdf, 0.5))
    x_c0 = torch.where(known[:, None], a.x_c + w.clamp(0.0, 1.0)[:, None] * (b.x_c - a.x_c), b.x_c)
    o, d, f = o[rows], d[rows], frame[rows]
    x_c, conv = refine_surface(avatar, x_c0, f, cond, o, d, replace(cfg, newton_steps=BRACKET_STEPS), J_w0, n_c0)
    x_d = avatar.deformer.forward_points(x_c, f, cond)
    t = ((x_d - o) * d).sum(-1)
    sdf = avatar.sdf_points(x_c, f, cond)
    slack = 1e-4 * (b.t - a.t).abs() + 1e-7
    inside = (t >= torch.minimum(a.t, b.t) - slack) & (t <= torch.maximum(a.t, b.t) + slack)
    near = (x_d - o - t[:, None] * d).norm(dim=-1) < RAY_TOL
    good = inside & (conv | (near & (sdf.abs() < b.sdf.abs())))
    pick = lambda mine, theirs: torch.where(good.view(-1, *[1] * (mine.dim() - 1)), mine, theirs)  # noqa: E731
    return Samples(pick(t, b.t), pick(x_d, b.x_d), pick(x_c, b.x_c), pick(sdf, b.sdf), pick(conv | good, b.valid))


def _seed_other_misses(job: _Job, seeds: dict, march: Marcher, band: Tensor) -> None:
    """Other misses: x_d* at the depth of the nearest mesh point."""
    avatar, cond, o, d, frame, t_near, t_far, cfg, out, tracker = job.unpack()
    t0 = seeds["t0"]
    rest = ~out.hit & ~band & seeds["has_seed"]
    rows = rest.nonzero()[:, 0]
    if rows.numel():
        tt = torch.minimum(torch.maximum(t0[rows], t_near[rows]), t_far[rows])
        tracker.update(rows, march.eval(tt, rows))
