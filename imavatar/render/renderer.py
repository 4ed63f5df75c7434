"""One entry point from rays to per-ray outputs, for training, evaluation and the viewer.

    renderer = Renderer(avatar, method="fast")      # or "dense", the reference
    out = renderer(Rays.from_pixels(uv, world_mat, K, (H, W)), avatar.condition(expr, pose))
    loss = rgb_loss(out.rgb[out.hit], gt) + mask_loss(out.sdf, out.sdf_valid, gt_mask); loss.backward()

The trace finds roots without gradients; shading re-attaches them analytically
(Eq. 10), so geometry, deformation and texture fields all receive gradients.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from ..data.camera import world_to_camera
from ..deform.base import frames_of
from ..errors import ImavatarError
from .coarse_mesh import CoarseMesh, build_coarse_mesh
from .config import TracerConfig
from .dense import trace_dense
from .march import TraceResult
from .fast import trace_fast
from .implicit_grad import attach_nonsurface_gradient, attach_surface_gradient
from .triangle_ids import make_rasterizer
from .rays import Rays

TRACERS = ("fast", "dense")  # the mesh-seeded fast path and the dense reference


@dataclass
class RayOutputs:
    """Per ray, [B, N, ...]; hits carry gradients through x_c, misses through sdf."""

    hit: Tensor  # [B, N] bool
    x_c: Tensor  # [B, N, 3] canonical point: surface point (hits) or x_c* (misses)
    x_d: Tensor  # [B, N, 3] deformed point: w(x_c) (hits) or x_d* (misses)
    depth: Tensor  # [B, N] distance along the (unit) ray to x_d
    normal: Tensor  # [B, N, 3] deformed-space unit normal (Eq. 6); zero for misses
    rgb: Tensor  # [B, N, 3] colour of hits; zero for misses
    sdf: Tensor  # [B, N] sdf at x_c: ~0 on hits, the ray's minimum for misses (mask loss)
    sdf_valid: Tensor  # [B, N] bool: x_c is a real correspondence (no mask-loss signal otherwise)
    fields: dict = field(default_factory=dict)  # E [B, N, 50, 3], P [B, N, 36, 3], W [B, N, 5] at hits


class Renderer:
    def __init__(self, avatar, method: str = "fast", config: TracerConfig | None = None, rasterizer=None):
        """rasterizer: for the fast path, an object with triangle_ids(...) (e.g.
        GLRasterizer(viewer_ctx)); default: made from config.rasterizer on first use."""
        if method not in TRACERS:
            raise ImavatarError(f"renderer: unknown method '{method}', expected one of {list(TRACERS)}")
        self.avatar = avatar
        self.method = method
        self.config = config or TracerConfig()
        self.mesh: CoarseMesh | None = None
        self._rasterizer = rasterizer
        self._since_refresh = 0
        self._stale = False  # the last fast trace found the mesh out of date

    # ------------------------------------------------------------------ fast-path state
    def refresh_mesh(self) -> CoarseMesh:
        """Re-extract the coarse canonical mesh from the current sdf (call after loading
        weights; during training it is refreshed every `mesh_refresh_every` calls)."""
        c = self.config
        self.mesh = build_coarse_mesh(self.avatar, c.mesh_resolution, c.bounding_radius, c.bounding_center,
                                      chunk=c.chunk)
        self._since_refresh = 0
        self._stale = False
        return self.mesh

    def fast_state(self) -> dict:
        """What the fast path carries between calls (for exact resumes)."""
        return {"mesh": self.mesh.to_state() if self.mesh is not None else None,
                "since_refresh": self._since_refresh, "stale": self._stale}

    def load_fast_state(self, state: dict) -> None:
        self.mesh = CoarseMesh.from_state(state.get("mesh"))
        self._since_refresh = int(state.get("since_refresh", 0))
        self._stale = bool(state.get("stale", False))

    @property
    def mesh_stale(self) -> bool:
        """The last fast trace found the coarse mesh out of date (refreshed at the next trace)."""
        return self._stale

    @mesh_stale.setter
    def mesh_stale(self, value: bool) -> None:
        self._stale = bool(value)

    @property
    def rasterizer(self):
        if self._rasterizer is None:
            self._rasterizer = make_rasterizer(self.config.rasterizer)
        return self._rasterizer

    # ------------------------------------------------------------------ stages
    def trace(self, rays: Rays, cond, need_misses: bool = True) -> TraceResult:
        """Root finding only (no gradients): flattened [B*N] results.

        need_misses=False lets the fast path skip the x_d* search of misses far from the
        silhouette (for images; training's mask loss needs them)."""
        if rays.batch_size != cond.batch_size:
            raise ImavatarError(f"renderer: rays have {rays.batch_size} frame(s) but the condition has "
                                f"{cond.batch_size}")
        if self.method == "dense":
            return trace_dense(self.avatar, cond, rays, self.config)
        c = self.config
        # the sdf only changes while training: refresh on schedule, or early when the mesh went stale
        training = torch.is_grad_enabled()
        if self.mesh is None or (training and (self._stale or self._since_refresh >= c.mesh_refresh_every)):
            self.refresh_mesh()
        self._since_refresh += 1
        tr = trace_fast(self.avatar, cond, rays, self.mesh, self.rasterizer, c, need_misses)
        hits = tr.stats.get("mesh_hits", 0)
        self._stale = hits > 0 and tr.stats["refine_failed"] > c.mesh_stale_fraction * hits
        return tr

    def shade(self, tr: TraceResult, rays: Rays, cond, with_fields: bool = True) -> RayOutputs:
        """Attach analytic gradients and evaluate normals, colours and sdf."""
        av = self.avatar
        train = torch.is_grad_enabled()
        B, N = rays.batch_size, rays.num_rays
        o, d = rays.flat()
        frame = frames_of(B, N, o.device)
        M = B * N
        hit_rows = tr.hit.nonzero()[:, 0]
        miss_rows = (~tr.hit & tr.valid).nonzero()[:, 0]

        x_c, x_d = tr.x_c.clone(), tr.x_d.clone()
        depth, sdf = tr.t.clone(), torch.where(tr.valid, tr.sdf, torch.zeros_like(tr.sdf))
        normal = o.new_zeros(M, 3)
        rgb = o.new_zeros(M, 3)
        fields: dict = {}
        c = self.config.chunk
        hit_parts, miss_parts = [], []
        for s in range(0, hit_rows.numel(), c):
            r = hit_rows[s:s + c]
            # the implicit steps only change gradients, never values: skipped without autograd
            xh = attach_surface_gradient(av, tr.x_c[r], frame[r], cond, o[r], d[r]) if train else tr.x_c[r]
            attrs = av.surface_attributes(xh, frame[r], cond, create_graph=train)
            attrs["x_c"] = xh
            attrs["depth"] = ((attrs["x_d"] - o[r]) * d[r]).sum(-1)
            if with_fields:
                attrs.update(av.deformer.point_fields(xh))
            hit_parts.append(attrs)
        for s in range(0, miss_rows.numel() if train else 0, c):
            r = miss_rows[s:s + c]
            xm = attach_nonsurface_gradient(av, tr.x_c[r], frame[r], cond, tr.x_d[r])
            miss_parts.append({"x_c": xm, "sdf": av.sdf_points(xm, frame[r], cond)})

        def scatter(base: Tensor, rows: Tensor, parts: list, key: str) -> Tensor:
            if not parts:
                return base
            vals = torch.cat([p[key] for p in parts]).to(base.dtype)
            return base.index_put((rows,), vals)

        x_c = scatter(scatter(x_c, hit_rows, hit_parts, "x_c"), miss_rows, miss_parts, "x_c")
        sdf = scatter(scatter(sdf, hit_rows, hit_parts, "sdf"), miss_rows, miss_parts, "sdf")
        x_d = scatter(x_d, hit_rows, hit_parts, "x_d")
        depth = scatter(depth, hit_rows, hit_parts, "depth")
        normal = scatter(normal, hit_rows, hit_parts, "normal")
        rgb = scatter(rgb, hit_rows, hit_parts, "rgb")
        if with_fields and hit_parts:
            for key in hit_parts[0]:
                if key in ("x_c", "x_d", "sdf", "normal", "rgb", "depth"):
                    continue
                shape = hit_parts[0][key].shape[1:]
                fields[key] = scatter(o.new_zeros(M, *shape), hit_rows, hit_parts, key).reshape(B, N, *shape)
        out = RayOutputs(tr.hit.reshape(B, N), x_c.reshape(B, N, 3), x_d.reshape(B, N, 3), depth.reshape(B, N),
                         normal.reshape(B, N, 3), rgb.reshape(B, N, 3), sdf.reshape(B, N),
                         tr.valid.reshape(B, N), fields)
        if not train:
            out = _detached(out)
        return out

    def __call__(self, rays: Rays, cond, with_fields: bool = True) -> RayOutputs:
        return self.shade(self.trace(rays, cond), rays, cond, with_fields)


def _detached(out: RayOutputs) -> RayOutputs:
    return RayOutputs(out.hit, out.x_c.detach(), out.x_d.detach(), out.depth.detach(), out.normal.detach(),
                      out.rgb.detach(), out.sdf.detach(), out.sdf_valid, {k: v.detach() for k, v in out.fields.items()})


@torch.no_grad()
def render_image(model, cond, world_mat: Tensor, K: Tensor, H: int, W: int, method: str = "fast",
                 renderer: Renderer | None = None, chunk: int = 16384, background=(1.0, 1.0, 1.0)) -> dict:
    """Full-image render of one frame (cond with B = 1).

    world_mat: [3, 4], K: [3, 3] pixel intrinsics. Pass a long-lived `renderer` to keep
    its coarse mesh between frames. -> rgb [H, W, 3] (background where missed),
    mask [H, W] bool, depth [H, W] z-distance (0 = background, docs/conventions.md),
    normal [H, W, 3] deformed-space normals in the camera frame, x_c [H, W, 3].
    """
    if cond.batch_size != 1:
        raise ImavatarError(f"render_image: expected a single-frame condition, got {cond.batch_size} frames")
    renderer = renderer or Renderer(model, method)
    dev, dt = model.device, model.dtype
    world_mat, K = world_mat.to(dev, dt), K.to(dev, dt)
    rays = Rays.full_image(world_mat, K, H, W)
    tr = renderer.trace(rays, cond, need_misses=False)
    parts = []
    for s in range(0, H * W, chunk):
        idx = torch.arange(s, min(s + chunk, H * W), device=dev)
        sub = TraceResult(*(getattr(tr, k)[idx] for k in ("hit", "t", "x_d", "x_c", "sdf", "valid")))
        parts.append(renderer.shade(sub, rays.subset(idx), cond, with_fields=False))
    cat = lambda k: torch.cat([getattr(p, k)[0] for p in parts])  # noqa: E731
    mask, rgb, normal, x_d = cat("hit"), cat("rgb"), cat("normal"), cat("x_d")
    bg = torch.as_tensor(background, dtype=dt, device=dev)
    rgb = torch.where(mask[:, None], rgb, bg)
    cam = world_to_camera(x_d[None], world_mat[None])[0]
    depth = torch.where(mask, -cam[:, 2], torch.zeros_like(cam[:, 2]))
    normal_cam = normal @ world_mat[:3, :3].t()
    return {"rgb": rgb.reshape(H, W, 3), "mask": mask.reshape(H, W), "depth": depth.reshape(H, W),
            "normal": normal_cam.reshape(H, W, 3), "x_c": cat("x_c").reshape(H, W, 3)}
