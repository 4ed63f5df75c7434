"""NerFACE (Gafni et al. 2021), the paper's real-data comparison: a dynamic radiance field.

    sigma, rgb = F(gamma(x_h), gamma(d_h), [psi, theta_jaw, theta_eyes], z_frame)

x_h and d_h are the sample point and ray direction in the head's frame: the inverse of the
head bone's rigid transform (global and neck pose, as RigidHeadDeformer) applied to the
deformed-space ray, so the field only models what rigid motion leaves over. z_frame is a
learned per-frame latent code (training's FrameCodes; NerFACE uses 32 values); renders of
new frames use the zero code, the mean its L2 prior pulls the codes towards.

Geometry for everything that needs a surface comes from the density: the level set
sigma = DENSITY_LEVEL, extracted per condition (meshes, chamfer), and the normalised
-grad sigma at each ray's expected depth (normal maps). The field has no correspondence
with the morphable head's template, so keypoint errors are undefined and there are no
blendshapes or skinning weights beyond the rigid head bone.

Departures from the original, for CPU budgets and the synthetic data: smaller sizes in the
'cpu' preset; the density's pre-activation starts from a soft sphere (the sdf baselines'
geometric initialisation, SPHERE_RADIUS) so a short run finds the head; the background is
composited white like the datasets' images instead of a learned background image; an
opacity mask loss as in the surface methods.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn.functional as Fn
from torch import Tensor, nn

from ..deform.condition import Condition
from ..fields.encoding import PositionalEncoding
from ..fields.mlp import check_points
from ..fields.presets import FieldsConfig
from ..morphable.head import MorphableHead
from ..morphable.spec import N_EXPR, N_JOINTS, N_POSE_FEATURES
from ..models.implicit import HeadDriven
from ..render.config import TracerConfig
from ..render.volume import VolumeRenderer
from .forward import HEAD_BONE, RigidHeadDeformer, rigid_pointwise

NONRIGID_POSE = slice(6, 15)  # jaw, eye_l, eye_r: the pose the head bone's rigid transform leaves to the field
CODE_DIM = N_EXPR + (NONRIGID_POSE.stop - NONRIGID_POSE.start)
DEFAULT_LATENT = 32  # NerFACE's per-frame latent code length
DENSITY_LEVEL = 5.0
"""sigma (per scaled unit) of the level set used as the surface; a layer 0.14 units thick at this
density absorbs half the light. On CPU-budget runs (soft densities) this level's depth and silhouette
agreed best with the volume render's own (expected depth, opacity > 0.5) on training views, among 2-20"""
SPHERE_RADIUS = 0.5  # the initial level set is a sphere of this radius (about the head's half-width) ...
SPHERE_SLOPE = 20.0
"""... across which the density's pre-activation falls by this much per unit of radius: a ray arriving
head-on has gathered an opacity of about 0.5 (optical depth (DENSITY_LEVEL^2 / 2 + pi^2 / 6) /
SPHERE_SLOPE) when it reaches the level set, so the initial surface and silhouette agree, and the
density outside stays soft enough to grow (a neck 0.3 units beyond the sphere still gets gradients)"""
MASK_NORM = 50.0  # the mask term is sum / (MASK_NORM N), the surface methods' normaliser at IDR's alpha
LATENT_WEIGHT = 0.01  # L2 prior on the per-frame codes (keeps the zero code of new frames typical)
BACKGROUND = (1.0, 1.0, 1.0)  # the datasets composite their images on white (FrameDataset)


@dataclass
class NerfaceSizes:
    n_layers: int = 4
    """hidden layers of the density trunk"""
    hidden: int = 128
    """their width"""
    n_freqs: int = 6
    """positional-encoding frequencies of the point"""
    n_dir_freqs: int = 2
    """positional-encoding frequencies of the viewing direction"""
    n_coarse: int = 32
    """stratified samples per ray (their weights place the fine samples)"""
    n_fine: int = 32
    """importance samples per ray; the field is trained on coarse and fine together"""


# NerFACE's own network (8 x 256, 10 / 4 frequencies, 64 + 64 samples) and a CPU-sized one
SIZES = {"paper": NerfaceSizes(8, 256, 10, 4, 64, 64), "cpu": NerfaceSizes(4, 128, 6, 2, 32, 32)}


def nerface_sizes(fields: FieldsConfig) -> NerfaceSizes:
    """The sizes of a fields preset; presets without an entry take their geometry network's."""
    if fields.name in SIZES:
        return SIZES[fields.name]
    g = fields.geometry
    return NerfaceSizes(n_layers=g.n_layers, hidden=g.hidden, n_freqs=g.n_freqs)


class RadianceField(nn.Module):
    """(x_h, d_h, code) -> sigma, rgb: a ReLU trunk on [gamma(x), code] (skip connection halfway
    for deep trunks, as NeRF), density from the trunk, colour from its feature and gamma(d)."""

    def __init__(self, sizes: NerfaceSizes, code_dim: int):
        super().__init__()
        self.code_dim = code_dim
        self.pos = PositionalEncoding(3, sizes.n_freqs)
        self.dir = PositionalEncoding(3, sizes.n_dir_freqs)
        d_in = self.pos.out_dim + code_dim
        self.skip = sizes.n_layers // 2 if sizes.n_layers >= 6 else None
        layers, d = [], d_in
        for i in range(sizes.n_layers):
            layers.append(nn.Linear(d + (d_in if i == self.skip else 0), sizes.hidden))
            d = sizes.hidden
        self.trunk = nn.ModuleList(layers)
        self.sigma = nn.Linear(d, 1)
        self.feature = nn.Linear(d, d)
        self.color = nn.Sequential(nn.Linear(d + self.dir.out_dim, d // 2), nn.ReLU(), nn.Linear(d // 2, 3))

    def _trunk(self, x: Tensor, code: Tensor) -> tuple[Tensor, Tensor]:
        """x: [N, 3], code: [N, code_dim] -> trunk output [N, hidden], sigma [N]"""
        check_points(x, "nerface field")
        h0 = torch.cat([self.pos(x), code.to(x.dtype)], -1)
        h = h0
        for i, layer in enumerate(self.trunk):
            h = torch.relu(layer(torch.cat([h, h0], -1) if i == self.skip else h))
        prior = DENSITY_LEVEL + SPHERE_SLOPE * (SPHERE_RADIUS - x.norm(dim=-1))  # softplus(prior) = level at the sphere
        return h, Fn.softplus(self.sigma(h)[:, 0] + prior)

    def density(self, x: Tensor, code: Tensor) -> Tensor:
        """x: [N, 3], code: [N, code_dim] -> sigma [N] >= 0"""
        return self._trunk(x, code)[1]

    def forward(self, x: Tensor, d: Tensor, code: Tensor) -> tuple[Tensor, Tensor]:
        """x, d: [N, 3] (d unit), code: [N, code_dim] -> sigma [N], rgb [N, 3] in (0, 1)"""
        h, sigma = self._trunk(x, code)
        rgb = torch.sigmoid(self.color(torch.cat([self.feature(h), self.dir(d)], -1)))
        return sigma, rgb


class NerfaceAvatar(HeadDriven):
    """The NerFACE baseline behind the avatar interface the trainer, eval, mesh and the viewer use."""

    per_condition_geometry = True  # meshes are extracted per expression/pose, not deformed from one
    keypoint_note = ("keypoint error is not defined for nerface: a radiance field has no correspondence "
                     "to the template's landmarks")
    render_label = "implicit render (volume rendering)"
    mesh_view_note = ("density level set at the neutral expression, moved rigidly with the head: nerface has "
                      "no per-vertex deformation, only the implicit view shows expressions")

    def __init__(self, head: MorphableHead, config: FieldsConfig):
        super().__init__()
        latent = config.geometry.latent_dim or DEFAULT_LATENT
        # the code length travels with the checkpoint's fields config
        self.config = replace(config, geometry=replace(config.geometry, latent_dim=latent))
        self.head = head
        self.sizes = nerface_sizes(config)
        self.frame_latent_dim = latent
        self.field = RadianceField(self.sizes, CODE_DIM + latent)
        self.deformer = RigidHeadDeformer()  # x_d = T_head x_h: all the explicit motion there is

    # device, dtype, condition and canonical_condition come from HeadDriven (a None latent: the zero code)

    def _code(self, frame: Tensor, cond: Condition, dtype) -> Tensor:
        """[expression, jaw and eye pose, latent] of each point's frame: frame [n] -> [n, CODE_DIM + L]"""
        B = cond.batch_size
        latent = cond.latent if cond.latent is not None else cond.expression.new_zeros(B, self.frame_latent_dim)
        code = torch.cat([cond.expression, cond.pose[:, NONRIGID_POSE], latent], -1).to(dtype)
        return code[0].expand(frame.shape[0], -1) if B == 1 else code[frame]

    # ------------------------------------------------------------------ head frame
    def _head_transform(self, cond: Condition, dtype) -> Tensor:
        return cond.transforms[:, HEAD_BONE].to(dtype)  # [B, 4, 4] head frame -> deformed

    def field_points(self, x_d: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        """Deformed-space points [M, 3] -> the head frame the field lives in [M, 3]."""
        T = self._head_transform(cond, x_d.dtype)
        R_t = T[:, :3, :3].transpose(1, 2)
        inv = torch.cat([torch.cat([R_t, -(R_t @ T[:, :3, 3:])], -1), T[:, 3:]], 1)  # rigid inverse
        return rigid_pointwise(x_d, inv, frame)

    def _head_dirs(self, d: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        R = self._head_transform(cond, d.dtype)[:, :3, :3]
        R = R[0].expand(d.shape[0], 3, 3) if R.shape[0] == 1 else R[frame]
        return (R.transpose(1, 2) @ d[..., None])[..., 0]

    # ------------------------------------------------------------------ what the renderer calls
    def density(self, x_d: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        """x_d: [M, 3] deformed space -> sigma [M]"""
        return self.field.density(self.field_points(x_d, frame, cond), self._code(frame, cond, x_d.dtype))

    def radiance(self, x_d: Tensor, d: Tensor, frame: Tensor, cond: Condition) -> tuple[Tensor, Tensor]:
        """x_d, d: [M, 3] deformed space -> sigma [M], rgb [M, 3]"""
        return self.field(self.field_points(x_d, frame, cond), self._head_dirs(d, frame, cond),
                          self._code(frame, cond, x_d.dtype))

    def make_renderer(self, config: TracerConfig | None = None) -> VolumeRenderer:
        return VolumeRenderer(self, config, self.sizes.n_coarse, self.sizes.n_fine, background=BACKGROUND)

    # ------------------------------------------------------------------ geometry
    def level_set_points(self, x_h: Tensor, frame: Tensor | None = None, cond: Condition | None = None) -> Tensor:
        """DENSITY_LEVEL - sigma at head-frame points x_h [M, 3]: negative inside the surface, so
        marching cubes at 0 gives the density level set (not a distance)."""
        cond = cond if cond is not None else self.canonical_condition()
        frame = frame if frame is not None else torch.zeros(x_h.shape[0], dtype=torch.long, device=x_h.device)
        return DENSITY_LEVEL - self.field.density(x_h, self._code(frame, cond, x_h.dtype))

    @torch.no_grad()
    def bake(self, vertices: Tensor, cond: Condition | None = None, chunk: int = 16384) -> dict:
        """Per-vertex values of a head-frame mesh under `cond` (default: canonical): rgb seen head-on
        (viewing direction -normal), normal = -grad sigma normalised, and the deformation it has as
        E = P = 0 with every skinning weight on the head bone (the rigid head transform)."""
        cond = cond if cond is not None else self.canonical_condition()
        rgb, normal = [], []
        for s in range(0, vertices.shape[0], chunk):
            v = vertices[s:s + chunk].to(self.device, self.dtype)
            frame = torch.zeros(v.shape[0], dtype=torch.long, device=v.device)
            code = self._code(frame, cond, v.dtype)
            with torch.enable_grad():
                x = v.detach().requires_grad_(True)
                grad = torch.autograd.grad(self.field.density(x, code).sum(), x)[0]
            n = -Fn.normalize(grad, dim=-1, eps=1e-12)
            rgb.append(self.field(v, -n, code)[1])
            normal.append(n)
        V = vertices.shape[0]
        W = torch.zeros(V, N_JOINTS, dtype=self.dtype, device=self.device)
        W[:, HEAD_BONE] = 1.0
        return {"E": torch.zeros(V, N_EXPR, 3, dtype=self.dtype, device=self.device),
                "P": torch.zeros(V, N_POSE_FEATURES, 3, dtype=self.dtype, device=self.device), "W": W,
                "rgb": torch.cat(rgb), "normal": torch.cat(normal)}

    # ------------------------------------------------------------------ training
    def training_losses(self, out, gt_rgb: Tensor, gt_mask: Tensor, cfg) -> dict:
        """The objective of one frame's rays (out: RayOutputs with B = 1; gt_rgb [N, 3], gt_mask [N] bool):
        rgb = MSE of the composited colour on every ray (NerFACE); mask = cross-entropy of the opacity
        against the GT mask, normalised as the surface methods' mask term was at IDR's alpha (sum / (50 N));
        latent = squared norm of the frame's code. -> terms and their weighted 'total'."""
        rgb, opacity = out.rgb[0], out.fields["opacity"][0]
        n = rgb.shape[0]
        terms = {"rgb": ((rgb - gt_rgb) ** 2).mean()}
        p = opacity.clamp(1e-4, 1 - 1e-4)
        terms["mask"] = Fn.binary_cross_entropy(p, gt_mask.to(p.dtype), reduction="sum") / (MASK_NORM * n)
        latent = out.fields.get("latent")
        terms["latent"] = (latent[0] ** 2).sum(-1).mean() if latent is not None else rgb.sum() * 0.0
        terms["total"] = terms["rgb"] + cfg.mask_weight * terms["mask"] + LATENT_WEIGHT * terms["latent"]
        return terms
