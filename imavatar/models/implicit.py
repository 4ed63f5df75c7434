"""ImplicitAvatar: the three fields, the deformer and the morphable head in one module.

Training, evaluation and the viewer all hold one of these. Points are handled
flat ([M, 3]) with a frame index [M] into a Condition, so rays of several frames
can be mixed freely.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ..deform.base import Deformer
from ..deform.condition import Condition
from ..deform.morphing import MorphingDeformer
from ..deform.search import SearchConfig
from ..fields.deformation import DeformationField
from ..fields.geometry import GeometryField
from ..fields.presets import FieldsConfig, preset
from ..fields.template_prior import TemplatePrior
from ..fields.template_sdf import TemplateSDF
from ..fields.texture import TextureField
from ..morphable.head import MorphableHead
from ..morphable.spec import JOINT_NAMES
from ..render.normals import deformed_normal

JAW = slice(3 * JOINT_NAMES.index("jaw"), 3 * JOINT_NAMES.index("jaw") + 3)


class HeadDriven(nn.Module):
    """A module driven by a morphable head (`self.head`): it lives on the head's device and dtype and
    turns FLAME parameters into a Condition."""

    head: MorphableHead

    @property
    def device(self) -> torch.device:
        return self.head.v_template.device

    @property
    def dtype(self) -> torch.dtype:
        return self.head.v_template.dtype

    def condition(self, expression: Tensor, pose: Tensor, latent: Tensor | None = None) -> Condition:
        """expression: [B, 50], pose: [B, 15], latent: [B, L] or None -> Condition"""
        return Condition.from_head(self.head, expression, pose, latent)

    def canonical_condition(self, batch: int = 1) -> Condition:
        return self.condition(*self.head.canonical_condition(batch))


class ImplicitAvatar(HeadDriven):
    def __init__(self, head: MorphableHead, config: FieldsConfig | None = None, geometry: nn.Module | None = None,
                 deformer: Deformer | None = None, texture: nn.Module | None = None,
                 search: SearchConfig | None = None):
        super().__init__()
        self.config = config or preset("cpu")
        self.head = head
        self.geometry = geometry if geometry is not None else GeometryField(self.config.geometry)
        self.deformer = deformer if deformer is not None else MorphingDeformer(
            search=search, cfg=self.config.deformation)
        self.texture = texture if texture is not None else TextureField(
            self.config.texture, feature_dim=self.geometry.feature_dim)
        field = getattr(self.deformer, "field", None)
        if self.config.deformation.template_prior > 0 and isinstance(field, DeformationField):
            field.attach_prior(TemplatePrior.from_head(head, self.config.deformation.template_prior,
                                                       self.config.deformation.prior_sampling))
        if self.config.geometry.template_sdf > 0 and isinstance(self.geometry, GeometryField):
            g = self.config.geometry
            self.geometry.attach_prior(TemplateSDF.from_head(head, g.template_sdf, g.template_sdf_parts,
                                                             g.template_sdf_smooth, g.template_sdf_gradient,
                                                             g.template_sdf_face))

    @classmethod
    def from_preset(cls, head: MorphableHead, name: str = "cpu", latent_dim: int = 0,
                    device=None) -> "ImplicitAvatar":
        return cls(head, preset(name, latent_dim)).to(device or torch.device("cpu"))

    # ------------------------------------------------------------------ geometry
    def _latent(self, x: Tensor, frame: Tensor | None, cond: Condition | None) -> Tensor | None:
        if getattr(self.geometry, "latent_dim", 0) == 0 or cond is None or cond.latent is None:
            return None
        return cond.latent[frame].to(x.dtype)

    def geometry_points(self, x_c: Tensor, frame: Tensor | None = None,
                        cond: Condition | None = None) -> tuple[Tensor, Tensor]:
        """x_c: [M, 3] -> sdf [M], feature [M, F]"""
        return self.geometry(x_c, self._latent(x_c, frame, cond))

    def sdf_points(self, x_c: Tensor, frame: Tensor | None = None, cond: Condition | None = None) -> Tensor:
        """x_c: [M, 3] -> sdf [M]"""
        return self.geometry_points(x_c, frame, cond)[0]

    def sdf_gradient(self, x_c: Tensor, frame: Tensor | None = None, cond: Condition | None = None,
                     create_graph: bool = False) -> tuple[Tensor, Tensor, Tensor]:
        """x_c: [M, 3] -> sdf [M], feature [M, F], grad_x sdf [M, 3] (e.g. for the eikonal loss)"""
        with torch.enable_grad():
            x = x_c if x_c.requires_grad else x_c.detach().requires_grad_(True)
            sdf, feature = self.geometry_points(x, frame, cond)
            grad = torch.autograd.grad(sdf.sum(), x, create_graph=create_graph, retain_graph=create_graph)[0]
        return sdf, feature, grad

    # ------------------------------------------------------------------ appearance
    def color_points(self, x_c: Tensor, normal_d: Tensor, feature: Tensor, frame: Tensor,
                     cond: Condition, lit: bool = True) -> Tensor:
        """x_c: [M, 3], normal_d: [M, 3] deformed-space unit normal, feature: [M, F] -> rgb [M, 3]
        (lit=False: a shaded texture's albedo)"""
        return self.texture(x_c, normal_d, cond.expression[frame].to(x_c.dtype),
                            cond.pose[frame][:, JAW].to(x_c.dtype), feature, lit=lit)

    def albedo_points(self, x_c: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        """A shaded texture's albedo at canonical points x_c [M, 3] -> [M, 3] (it reads no normal)."""
        if getattr(self.texture, "shading", None) is None:
            raise ValueError("albedo_points: the texture is not shaded, its colour is no albedo")
        _, feature = self.geometry_points(x_c, frame, cond)
        return self.color_points(x_c, torch.zeros_like(x_c), feature, frame, cond, lit=False)

    def surface_attributes(self, x_c: Tensor, frame: Tensor, cond: Condition,
                           create_graph: bool = False, lit: bool = True) -> dict:
        """Everything shading needs at canonical surface points x_c [M, 3]:
        x_d [M, 3], sdf [M], normal (deformed, Eq. 6) [M, 3], rgb [M, 3] (lit=False: albedo)."""
        sdf, feature, grad = self.sdf_gradient(x_c, frame, cond, create_graph)
        x_d, jac = self.deformer.jacobian(x_c, frame, cond, create_graph)
        normal = deformed_normal(grad, jac)
        return {"x_d": x_d, "sdf": sdf, "normal": normal,
                "rgb": self.color_points(x_c, normal, feature, frame, cond, lit)}

    # ------------------------------------------------------------------ baking (viewer)
    @torch.no_grad()
    def bake(self, vertices: Tensor, cond: Condition | None = None, chunk: int = 16384) -> dict:
        """Per-vertex fields of a canonical mesh, so a viewer can deform and colour it
        without the networks: E [V, 50, 3], P [V, 36, 3], W [V, 5] (when the deformer has
        them), rgb [V, 3] and normal [V, 3] under `cond` (default: the canonical pose)."""
        cond = cond if cond is not None else self.canonical_condition()
        out: dict = {}
        for s in range(0, vertices.shape[0], chunk):
            v = vertices[s:s + chunk].to(self.device, self.dtype)
            frame = torch.zeros(v.shape[0], dtype=torch.long, device=v.device)
            part = {k: t.detach() for k, t in self.deformer.point_fields(v).items()}
            # a mesh is lit by whoever draws it (the viewer, a glTF renderer): a shaded texture gives its albedo
            attrs = self.surface_attributes(v, frame, cond, lit=False)
            part["rgb"], part["normal"] = attrs["rgb"].detach(), attrs["normal"].detach()
            for k, t in part.items():
                out.setdefault(k, []).append(t)
        out = {k: torch.cat(t) for k, t in out.items()}
        if self.texture.shading is not None:
            out["rgb"] = (out["rgb"] * self.texture.shading.exposure(out["normal"])).clamp(0.0, 1.0)
        return out
