"""Volume rendering (NeRF) for avatars that are radiance fields rather than surfaces.

    t_c = stratified_samples(t_near, t_far, n_coarse, generator)      # [M, S] along each ray
    w_c = render_weights(sigma(x(t_c)), t_c, t_near, t_far)           # coarse pass, no gradient
    t = merge_samples(t_c, importance_samples(t_c, w_c, t_near, t_far, n_fine, generator))
    out = composite(render_weights(sigma, t, t_near, t_far), rgb, t, background)

Quadrature: each sample stands for the stretch of ray between the midpoints to its
neighbours (the first and last reach t_near and t_far), so the stretches tile
[t_near, t_far] exactly and a constant density sigma gives exactly the opacity
1 - exp(-sigma (t_far - t_near)). `VolumeRenderer` wraps these into the sphere tracer's
interface (RayOutputs, trace/shade for render_image), so training, evaluation and the
viewer take either kind of renderer.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..deform.base import frames_of
from ..errors import ImavatarError
from .config import TracerConfig
from .march import TraceResult
from .rays import Rays, sphere_intersection
from .renderer import RayOutputs

WEIGHT_FLOOR = 1e-5  # added to the coarse weights: every stretch keeps some chance of a fine sample (NeRF)


# ---------------------------------------------------------------------------- pure functions
def stratified_samples(t_near: Tensor, t_far: Tensor, n: int, generator: torch.Generator | None = None) -> Tensor:
    """One sample in each of n equal bins of [t_near, t_far]: uniformly at random inside its bin
    with a generator (training), at the bin centre without (deterministic renders).

    t_near, t_far: [M] -> t [M, n], increasing along each ray
    """
    if generator is None:
        u = torch.full((t_near.shape[0], n), 0.5, dtype=t_near.dtype, device=t_near.device)
    else:
        u = torch.rand(t_near.shape[0], n, generator=generator, dtype=t_near.dtype).to(t_near.device)
    k = torch.arange(n, dtype=t_near.dtype, device=t_near.device)
    return t_near[:, None] + (t_far - t_near)[:, None] * (k + u) / n


def sample_edges(t: Tensor, t_near: Tensor, t_far: Tensor) -> Tensor:
    """Ends of the stretch each sample stands for: t [M, S] -> edges [M, S + 1]
    (t_near, midpoints between neighbours, t_far)."""
    return torch.cat([t_near[:, None], 0.5 * (t[:, 1:] + t[:, :-1]), t_far[:, None]], -1)


def render_weights(sigma: Tensor, t: Tensor, t_near: Tensor, t_far: Tensor) -> Tensor:
    """Compositing weights w_i = T_i (1 - exp(-sigma_i delta_i)), T_i = exp(-sum_{j<i} sigma_j delta_j).

    sigma: [M, S] >= 0 density per unit length, t: [M, S] increasing -> w [M, S]
    """
    delta = sample_edges(t, t_near, t_far).diff(dim=-1)
    tau = sigma * delta  # optical depth of each stretch
    # exclusive cumulative sum: the transmittance reaching the start of each stretch
    before = torch.cat([torch.zeros_like(tau[:, :1]), tau[:, :-1]], -1).cumsum(-1)
    return torch.exp(-before) * (1 - torch.exp(-tau))


@dataclass
class Composite:
    rgb: Tensor  # [M, 3] sum w c + (1 - opacity) background
    opacity: Tensor  # [M] sum w: the probability that the ray ends inside [t_near, t_far]
    depth: Tensor  # [M] expected depth of the rays that end: sum w t / opacity (t_far where nothing is hit)


def composite(weights: Tensor, rgb: Tensor, t: Tensor, t_far: Tensor, background: Tensor | None = None) -> Composite:
    """weights: [M, S], rgb: [M, S, 3], t: [M, S], t_far: [M], background: [3] or None (black)"""
    opacity = weights.sum(-1)
    colour = (weights[..., None] * rgb).sum(-2)
    if background is not None:
        colour = colour + (1 - opacity)[:, None] * background.to(colour)
    ended = opacity > 1e-6
    depth = torch.where(ended, (weights * t).sum(-1) / opacity.clamp_min(1e-6), t_far)
    return Composite(colour, opacity, depth)


def importance_samples(t: Tensor, weights: Tensor, t_near: Tensor, t_far: Tensor, n: int,
                       generator: torch.Generator | None = None) -> Tensor:
    """n more samples per ray drawn from the coarse weights (inverse transform sampling of the
    piecewise-constant density that puts weight max(w_{i-1}, w_i, w_{i+1}) uniformly on sample i's
    stretch).

    The neighbour maximum (as mip-NeRF's) matters for sharp surfaces: a surface that begins just
    behind an empty coarse sample gives all its weight to the next stretch, and without it no fine
    sample would land where the surface starts.
    t, weights: [M, S] (coarse samples and their weights) -> [M, n] increasing; u is uniform
    random with a generator, evenly spaced ((k + 0.5) / n) without.
    """
    edges = sample_edges(t, t_near, t_far)  # [M, S + 1]
    w = weights.detach()
    pad = torch.nn.functional.pad(w, (1, 1))
    w = torch.maximum(torch.maximum(pad[:, :-2], pad[:, 1:-1]), pad[:, 2:]) + WEIGHT_FLOOR
    cdf = torch.cat([torch.zeros_like(w[:, :1]), w.cumsum(-1)], -1)
    cdf = cdf / cdf[:, -1:]
    M = t.shape[0]
    if generator is None:
        u = ((torch.arange(n, dtype=t.dtype, device=t.device) + 0.5) / n).expand(M, n).contiguous()
    else:
        u = torch.rand(M, n, generator=generator, dtype=t.dtype).to(t.device).sort(-1).values
    # the stretch holding each u: cdf[i] <= u < cdf[i + 1]
    i = (torch.searchsorted(cdf, u, right=True) - 1).clamp(0, w.shape[1] - 1)
    lo_c, hi_c = cdf.gather(1, i), cdf.gather(1, i + 1)
    lo_t, hi_t = edges.gather(1, i), edges.gather(1, i + 1)
    frac = ((u - lo_c) / (hi_c - lo_c).clamp_min(1e-12)).clamp(0, 1)
    return (lo_t + frac * (hi_t - lo_t)).detach()


def merge_samples(*ts: Tensor) -> Tensor:
    """Sample sets [M, S_k] of the same rays -> one increasing set [M, sum S_k]."""
    return torch.cat(ts, -1).sort(-1).values


# ---------------------------------------------------------------------------- renderer
class VolumeRenderer:
    """Volume rendering of a radiance-field avatar behind the sphere tracer's interface.

    The avatar provides
        radiance(x_d [M, 3], d [M, 3], frame [M], cond) -> sigma [M], rgb [M, 3]
        density(x_d [M, 3], frame [M], cond) -> sigma [M]
        field_points(x_d [M, 3], frame [M], cond) -> [M, 3] (the space its field lives in)
    all in deformed (camera-aligned world) space. Outputs per ray: rgb composited over
    `background`, hit = opacity > 0.5, depth = expected depth, x_d the point at that depth,
    normal = the normalised negative density gradient there (hits; zero for misses),
    sdf = 0.5 - opacity (negative on hits: the sign convention of the surface renderer),
    fields["opacity"] and, when the condition has one, fields["latent"] (each ray's frame code).

    Training (autograd enabled) jitters the samples with a generator seeded by the number of
    training calls so far, which fast_state() carries for exact resumes; renders without
    autograd use fixed sample positions.
    """

    method = "volume"

    def __init__(self, avatar, config: TracerConfig | None = None, n_coarse: int = 32, n_fine: int = 32,
                 background=(1.0, 1.0, 1.0), seed: int = 0):
        self.avatar = avatar
        self.config = config or TracerConfig()
        self.n_coarse, self.n_fine = int(n_coarse), int(n_fine)
        self.background = tuple(float(b) for b in background)
        self.seed = int(seed)
        self._calls = 0

    # the sphere tracer's fast-path state, as far as a volume renderer has one
    def fast_state(self) -> dict:
        return {"volume_calls": self._calls}

    def load_fast_state(self, state: dict) -> None:
        self._calls = int(state.get("volume_calls", 0))

    @property
    def mesh_stale(self) -> bool:
        return False  # there is no coarse mesh to refresh

    @mesh_stale.setter
    def mesh_stale(self, value: bool) -> None:
        pass

    def trace(self, rays: Rays, cond, need_misses: bool = True) -> TraceResult:
        """There is no root finding: the trace result is the rays' bounding-sphere entry
        (t, x_d) and whether they meet the sphere at all (hit, valid); `shade` does the rest."""
        if rays.batch_size != cond.batch_size:
            raise ImavatarError(f"renderer: rays have {rays.batch_size} frame(s) but the condition has "
                                f"{cond.batch_size}")
        o, d = rays.flat()
        t_near, _, inside = sphere_intersection(o, d, self.config.bounding_radius, self.config.bounding_center)
        x = (o + t_near[:, None] * d).detach()
        return TraceResult(inside, t_near.detach(), x, x.clone(), torch.zeros_like(t_near), inside)

    def _eval(self, fn, x: Tensor, *args) -> tuple:
        """fn over flat points in chunks of config.chunk (bounds the activations' memory)."""
        c = self.config.chunk
        parts = [fn(*(a[s:s + c] for a in (x, *args))) for s in range(0, max(x.shape[0], 1), c)]
        if isinstance(parts[0], tuple):
            return tuple(torch.cat(p) for p in zip(*parts))
        return (torch.cat(parts),)

    def shade(self, tr: TraceResult, rays: Rays, cond, with_fields: bool = True) -> RayOutputs:
        av, cfg = self.avatar, self.config
        train = torch.is_grad_enabled()
        generator = None
        if train:
            generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self._calls)
            self._calls += 1
        B, N = rays.batch_size, rays.num_rays
        o, d = rays.flat()
        frame = frames_of(B, N, o.device)
        t_near, t_far, inside = sphere_intersection(o, d, cfg.bounding_radius, cfg.bounding_center)
        t_far = torch.where(inside, t_far, t_near)  # rays past the sphere get an empty interval
        t_near, t_far = t_near.detach(), t_far.detach()
        M = o.shape[0]

        def points(t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
            """samples t [M, S] -> points, directions [M * S, 3] and their frames [M * S]"""
            S = t.shape[1]
            x = (o[:, None] + t[..., None] * d[:, None]).reshape(-1, 3)
            return x, d[:, None].expand(M, S, 3).reshape(-1, 3), frame.repeat_interleave(S)

        t = stratified_samples(t_near, t_far, self.n_coarse, generator)
        if self.n_fine > 0:
            # coarse pass without gradients, only to place the fine samples; the field is then
            # trained on coarse and fine samples together (one network, as mip-NeRF)
            with torch.no_grad():
                x, _, f = points(t)
                sigma_c = self._eval(lambda xx, ff: av.density(xx, ff, cond), x, f)[0].reshape(M, -1)
                w_c = render_weights(sigma_c, t, t_near, t_far)
            t = merge_samples(t, importance_samples(t, w_c, t_near, t_far, self.n_fine, generator))
        x, dirs, f = points(t)
        sigma, rgb = self._eval(lambda xx, dd, ff: av.radiance(xx, dd, ff, cond), x, dirs, f)
        S = t.shape[1]
        weights = render_weights(sigma.reshape(M, S), t, t_near, t_far)
        bg = torch.as_tensor(self.background, dtype=o.dtype, device=o.device)
        comp = composite(weights, rgb.reshape(M, S, 3), t, t_far, bg)

        hit = comp.opacity.detach() > 0.5
        x_d = o + comp.depth[:, None] * d
        x_c = av.field_points(x_d, frame, cond)
        normal = o.new_zeros(M, 3)
        rows = hit.nonzero()[:, 0]
        if rows.numel():
            normal = normal.index_put((rows,), self._normals(x_d[rows].detach(), frame[rows], cond))
        fields = {"opacity": comp.opacity.reshape(B, N)} if with_fields else {}
        if with_fields and getattr(cond, "latent", None) is not None:
            fields["latent"] = cond.latent[frame].reshape(B, N, -1)
        return RayOutputs(hit.reshape(B, N), x_c.reshape(B, N, 3), x_d.reshape(B, N, 3), comp.depth.reshape(B, N),
                          normal.reshape(B, N, 3), comp.rgb.reshape(B, N, 3), (0.5 - comp.opacity).reshape(B, N),
                          inside.reshape(B, N), fields)

    def _normals(self, x_d: Tensor, frame: Tensor, cond) -> Tensor:
        """Normalised -grad sigma at x_d [m, 3] -> [m, 3] (no graph: an output, not a loss input)."""
        cond = cond.detach()
        with torch.enable_grad():
            def grad(x, f):
                x = x.detach().requires_grad_(True)
                return torch.autograd.grad(self.avatar.density(x, f, cond).sum(), x)[0]
            g = self._eval(grad, x_d, frame)[0]
        return -torch.nn.functional.normalize(g, dim=-1, eps=1e-12)

    def __call__(self, rays: Rays, cond, with_fields: bool = True) -> RayOutputs:
        return self.shade(self.trace(rays, cond), rays, cond, with_fields)
