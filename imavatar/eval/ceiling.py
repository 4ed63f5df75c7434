"""The representation's ceiling on a synthetic subject: an avatar whose canonical sdf is the subject's
own surface, baked on the grids the avatar's template start uses.

The template-only floor says what an avatar must beat; this says how far the geometry could go if
training learned the subject's surface exactly, with the avatar's deformation field and its grids'
resolution unchanged. Far below the floor, learning the geometry is what is missing; near it, the
grids or the deformation are. A volume subject's surface (hair, beard and torso with the head) gives the
silhouette's ceiling: the IoU an avatar would reach had it learned that surface, moved by its own skinning
weights (hair and torso too) and traced on its own tracer.
"""
from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import torch

from ..errors import ImavatarError
from ..fields.template_prior import template_box
from ..fields.template_sdf import TemplateSDF, bake_arrays, baked_grids, grid_nodes
from ..morphable.detail import HEIGHT_LAYERS
from ..morphable.volume import VolumeSubject

# the subject's height layers a partial ceiling keeps: what learning just those would reach
LAYER_SETS = {"all": HEIGHT_LAYERS, "identity": ("identity",), "relief+hair": ("relief", "hair"), "none": ()}


def with_subject_surface(trained, subject):
    """trained (TrainedAvatar with a template sdf start), subject (a head: canonical_mesh(), faces, spec,
    landmarks(), e.g. morphable/detail.py's DetailedHead or morphable/volume.py's VolumeSubject) -> a copy
    of it whose canonical sdf is the subject's surface baked as its template sdf was (resolution, parts,
    smoothing, gradient, face grid) and whose learned residual is off. Texture features and the deformation
    stay the trained ones."""
    geometry = getattr(trained.avatar, "geometry", None)
    prior = getattr(geometry, "prior", None)
    if prior is None:
        raise ImavatarError(f"{trained.path}: the subject-surface ceiling needs an avatar with a template sdf "
                            f"start (--init template --geometry-init prior)")
    g = trained.avatar.config.geometry
    avatar = copy.deepcopy(trained.avatar)
    settings = (g.template_sdf, g.template_sdf_parts, g.template_sdf_smooth)
    if isinstance(subject, VolumeSubject):
        surface = TemplateSDF(g.template_sdf, lambda: bake_volume(subject, *settings, g.template_sdf_face),
                              g.template_sdf_gradient)
    else:
        surface = TemplateSDF.from_head(subject, *settings, g.template_sdf_gradient, g.template_sdf_face)
    with torch.no_grad():
        surface.ensure()
    avatar.geometry.prior = surface.to(avatar.device)
    avatar.geometry.cfg = replace(avatar.geometry.cfg, residual_scale=0.0)
    return replace(trained, avatar=avatar, coarse_mesh=None)


def bake_volume(subject: VolumeSubject, resolution: int, parts: bool, smooth: int, face: float) -> tuple:
    """A volume subject's surface as bake_head's grids: its head's closed mesh baked as bake_head bakes a head
    (parts, smoothing, face grid), on a box over the whole subject, and at every node of the main and face
    grids the minimum with the hair's and torso's own signed distance (the meshes of those parts are open
    where they meet the head, so no sign can be read off them). The node counts are the avatar's, over a box
    that also holds the hair and torso, so the cells are coarser than its own: a conservative ceiling. Not
    cached: a ceiling is evaluated once."""
    with torch.no_grad():
        verts = subject.canonical_mesh()  # [V, 3] head, hair and torso
        head = verts[:subject.n_head]
        landmarks = subject.landmarks(verts[None], "the ceiling's face grid")[0] if parts and face > 0 else None
    box = template_box(verts.double().cpu().numpy())
    arrays = bake_arrays(head, subject.head.faces, landmarks, resolution, parts, smooth, face, box=box)
    for prefix in ("", "face_"):
        if prefix + "grid" not in arrays:
            continue
        grid = arrays[prefix + "grid"]
        nodes = grid_nodes(arrays[prefix + "lo"] if prefix else box[0], arrays[prefix + "hi"] if prefix else box[1],
                           grid.shape[0])
        solids = subject.solids_sdf(nodes).numpy().reshape(grid.shape)
        arrays[prefix + "grid"] = np.minimum(grid, solids).astype(grid.dtype)
    return baked_grids(arrays)


def layer_ceilings(trained, subject, names=tuple(LAYER_SETS)) -> dict:
    """The ceiling with each named set of LAYER_SETS' layers of the subject alone: {name: TrainedAvatar}. 'none' is
    the dense base head on the grids (the template, finer); 'all' is with_subject_surface's ceiling. Where
    the target lies between them says which of the subject's layers an avatar must learn to reach it."""
    return {name: with_subject_surface(trained, subject.with_layers(LAYER_SETS[name])) for name in names}
