"""The representation's ceiling on a synthetic subject: an avatar whose canonical sdf is the subject's
own surface, baked on the grids the avatar's template start uses.

The template-only floor says what an avatar must beat; this says how far the geometry could go if
training learned the subject's surface exactly, with the avatar's deformation field and its grids'
resolution unchanged. Far below the floor, learning the geometry is what is missing; near it, the
grids or the deformation are.
"""
from __future__ import annotations

import copy
from dataclasses import replace

import torch

from ..errors import ImavatarError
from ..fields.template_sdf import TemplateSDF
from ..morphable.detail import HEIGHT_LAYERS

# the subject's height layers a partial ceiling keeps: what learning just those would reach
LAYER_SETS = {"all": HEIGHT_LAYERS, "identity": ("identity",), "relief+hair": ("relief", "hair"), "none": ()}


def with_subject_surface(trained, subject):
    """trained (TrainedAvatar with a template sdf start), subject (a head: canonical_mesh(), faces, spec,
    landmarks(), e.g. morphable/detail.py's DetailedHead) -> a copy of it whose canonical sdf is the
    subject's surface baked as its template sdf was (resolution, parts, smoothing, gradient, face grid)
    and whose learned residual is off. Texture features and the deformation stay the trained ones."""
    geometry = getattr(trained.avatar, "geometry", None)
    prior = getattr(geometry, "prior", None)
    if prior is None:
        raise ImavatarError(f"{trained.path}: the subject-surface ceiling needs an avatar with a template sdf "
                            f"start (--init template --geometry-init prior)")
    g = trained.avatar.config.geometry
    avatar = copy.deepcopy(trained.avatar)
    surface = TemplateSDF.from_head(subject, g.template_sdf, g.template_sdf_parts, g.template_sdf_smooth,
                                    g.template_sdf_gradient, g.template_sdf_face)
    with torch.no_grad():
        surface.ensure()
    avatar.geometry.prior = surface.to(avatar.device)
    avatar.geometry.cfg = replace(avatar.geometry.cfg, residual_scale=0.0)
    return replace(trained, avatar=avatar, coarse_mesh=None)


def layer_ceilings(trained, subject, names=tuple(LAYER_SETS)) -> dict:
    """The ceiling with each named set of LAYER_SETS' layers of the subject alone: {name: TrainedAvatar}. 'none' is
    the dense base head on the grids (the template, finer); 'all' is with_subject_surface's ceiling. Where
    the target lies between them says which of the subject's layers an avatar must learn to reach it."""
    return {name: with_subject_surface(trained, subject.with_layers(LAYER_SETS[name])) for name in names}
