"""The paper's baseline avatars: ImplicitAvatar with another deformer and/or conditioned geometry.

Each keeps ImplicitAvatar's interface (tracer, renderer, trainer, eval, viewer). Baselines whose
supervision differs from Eq. 13 define `flame_loss(fields, gt, valid, n_total, cfg)`.
"""
from __future__ import annotations

from dataclasses import replace

import torch
from torch import Tensor

from ..deform.condition import Condition
from ..fields.geometry import GeometryField
from ..fields.presets import FieldsConfig
from ..morphable.head import MorphableHead
from ..models import losses as L
from ..models.implicit import ImplicitAvatar
from .backward import BackwardMorphDeformer, DisplacementDeformer
from .conditioning import CODE_DIM, canonical_code, frame_code
from .forward import RigidHeadDeformer, SkinningOnlyDeformer

DISPLACEMENT_WEIGHT = 100.0  # D-Net's counterpart of lambda_e, lambda_p (squared scaled units)


class ConditionedAvatar(ImplicitAvatar):
    """The canonical sdf also reads the frame's [expression, pose] (before any per-frame latent);
    without a condition (eikonal points, coarse mesh) it is evaluated at the canonical one."""

    per_condition_geometry = True  # the surface itself changes with the condition: meshes are extracted per frame
    mesh_view_note = ("canonical-condition surface moved by the deformer: this method's expressions live in its "
                      "conditioned geometry, which only the implicit view shows")

    def __init__(self, head: MorphableHead, config: FieldsConfig, deformer):
        geometry = GeometryField(replace(config.geometry, latent_dim=config.geometry.latent_dim + CODE_DIM))
        super().__init__(head, config, geometry=geometry, deformer=deformer)
        self.frame_latent_dim = config.geometry.latent_dim

    def _latent(self, x: Tensor, frame: Tensor | None, cond: Condition | None) -> Tensor:
        n = x.shape[0]
        code = canonical_code(self.head, n, x.dtype, x.device) if cond is None else frame_code(cond, frame, n)
        parts = [code.to(x.dtype)]
        if self.frame_latent_dim:
            lat = None if cond is None or cond.latent is None else frame_code_of(cond.latent, frame, n)
            parts.append(x.new_zeros(n, self.frame_latent_dim) if lat is None else lat.to(x.dtype))
        return torch.cat(parts, -1)


def frame_code_of(t: Tensor, frame: Tensor | None, n: int) -> Tensor:
    """Rows of per-frame values t [B, L] for n points: frame [n] or None (frame 0) -> [n, L]"""
    return t[:1].expand(n, -1) if frame is None else t[frame]


class CNetAvatar(ConditionedAvatar):
    """C-Net: inverse rigid head transform, geometry and texture conditioned on expression and pose."""

    def __init__(self, head: MorphableHead, config: FieldsConfig):
        super().__init__(head, config, RigidHeadDeformer())


class FwdSkinAvatar(ConditionedAvatar):
    """Fwd-Skin: forward skinning weights only (W FLAME-supervised), correctives by conditioning."""

    def __init__(self, head: MorphableHead, config: FieldsConfig):
        super().__init__(head, config, SkinningOnlyDeformer(cfg=config.deformation))

    def flame_loss(self, fields: dict, gt: dict, valid: Tensor, n_total: int, cfg) -> Tensor:
        """Eq. 13 on W alone (E = P = 0 are not learned)."""
        return L.flame_loss(fields, gt, valid, n_total, 0.0, 0.0, cfg.flame_w)


class BMorphAvatar(ImplicitAvatar):
    """B-Morph: backward morphing with E, P, W predicted at the deformed point."""

    def __init__(self, head: MorphableHead, config: FieldsConfig):
        super().__init__(head, config, deformer=BackwardMorphDeformer(config.deformation))

    def surface_attributes(self, x_c: Tensor, frame: Tensor, cond: Condition, create_graph: bool = False,
                           lit: bool = True) -> dict:
        attrs = super().surface_attributes(x_c, frame, cond, create_graph, lit)
        if torch.is_grad_enabled():  # the FLAME loss's E, P, W live at the deformed hit
            attrs.update(self.deformer.fields_at(attrs["x_d"], frame, cond))
        return attrs


class DNetAvatar(ImplicitAvatar):
    """D-Net: x_c = x_d + D(x_d, theta, psi); D supervised with the nearest template vertex's
    displacement (canonical minus posed position)."""

    def __init__(self, head: MorphableHead, config: FieldsConfig):
        super().__init__(head, config, deformer=DisplacementDeformer(config.deformation))

    @torch.no_grad()
    def pseudo_gt_displacement(self, x_c: Tensor, frame: Tensor, cond: Condition) -> Tensor:
        """x_c: [M, 3] -> v_c - v_d of each point's nearest canonical template vertex in its frame: [M, 3]"""
        v_c = self.head.canonical_mesh().to(x_c.dtype)  # [V, 3]
        v_d = self.head(cond.expression.detach(), cond.pose.detach()).vertices.to(x_c.dtype)  # [B, V, 3]
        idx = torch.cdist(x_c.detach(), v_c).argmin(-1)
        return v_c[idx] - v_d[frame, idx]

    def surface_attributes(self, x_c: Tensor, frame: Tensor, cond: Condition, create_graph: bool = False,
                           lit: bool = True) -> dict:
        attrs = super().surface_attributes(x_c, frame, cond, create_graph, lit)
        if torch.is_grad_enabled():
            attrs["D"] = self.deformer.displacement(attrs["x_d"], frame, cond)
            attrs["D_gt"] = self.pseudo_gt_displacement(x_c, frame, cond)
        return attrs

    def flame_loss(self, fields: dict, gt: dict, valid: Tensor, n_total: int, cfg) -> Tensor:
        """fields: D, D_gt [N, 3]; valid: [N] -> the displacement term (gt E/P/W are unused)"""
        if not valid.any():
            return fields["D"].sum() * 0.0
        return DISPLACEMENT_WEIGHT * ((fields["D"][valid] - fields["D_gt"][valid]) ** 2).sum() / n_total
