"""What an export starts from: the rig on the export mesh (decimated or not) and the
full-resolution surface its textures are baked from, for a FLAME-structured head
(builtin:K, a FLAME file) or a trained avatar (ckpt.pt)."""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from ..errors import ImavatarError
from .bake import FineSurface
from .decimate import closest_surface_points, decimate_to, interpolate
from .narrowband import band_canonical_mesh
from .rig import ExportRig, rig_from_baked, rig_from_head

FIELD_CHUNK = 16384  # points per texture-field evaluation (DESIGN.md section 5)
BAKE_CHUNK = 4096  # vertices per avatar.bake chunk


@dataclass
class Source:
    rig: ExportRig  # on the export mesh
    fine: FineSurface  # the full-resolution surface (the export mesh itself when not decimated)
    decimated: bool
    albedo: bool  # the colours are an albedo a renderer lights (else radiance with shading baked in)
    light: np.ndarray | None = None  # [9, 3] the avatar's learned SH irradiance over the exported albedo


def target_faces(opts, available: int) -> int | None:
    """The face count to decimate to, or None to keep the mesh as it is."""
    return None if opts.full or opts.faces >= available else opts.faces


def head_source(src: str, opts) -> Source:
    """builtin:K or a FLAME file, exported as itself; its vertex colours are the albedo."""
    from ..morphable.head import MorphableHead
    from ..morphable.subject import resolve_subject

    head = MorphableHead(resolve_subject(src)).double()
    full = rig_from_head(head, src)
    fine = FineSurface(full.canonical, full.faces, lambda p, face, bary: interpolate(full.colors, full.faces, face, bary))
    n = target_faces(opts, len(full.faces))
    if n is None:
        return Source(full, fine, decimated=False, albedo=True)
    v, f = decimate_to(full.vertices, full.faces, n)
    _, face, bary = closest_surface_points(full.vertices, full.faces, v)
    return Source(transfer(full, face, bary, f), fine, decimated=True, albedo=True)


def transfer(rig: ExportRig, face: np.ndarray, bary: np.ndarray, new_faces: np.ndarray) -> ExportRig:
    """The rig's per-vertex attributes at surface points (face [N], bary [N, 3]) -> a rig on them."""
    f = rig.faces
    at = lambda a: interpolate(a, f, face, bary)  # noqa: E731
    W = at(rig.W)
    return replace(rig, vertices=at(rig.vertices), faces=new_faces, E=at(rig.E), P=at(rig.P),
                   W=W / W.sum(1, keepdims=True), colors=at(rig.colors), canonical=at(rig.canonical))


def checkpoint_source(src: str, opts) -> Source:
    """ckpt.pt: the canonical level set at --mesh-res (narrow band), decimated, with E, P, W and colours
    evaluated at the export mesh's vertices and the texture field at the full surface."""
    from ..train.model_io import load_trained_avatar, resolve_device

    trained = load_trained_avatar(src, resolve_device(opts.device), trust=opts.trust)
    avatar = trained.avatar
    if getattr(avatar, "per_condition_geometry", False):
        raise ImavatarError(f"{src}: a {trained.method} avatar's expressions live in a conditioned field, which "
                            "glTF morph targets cannot hold; use `imavatar mesh` for per-frame meshes")
    mesh = band_canonical_mesh(avatar, opts.mesh_res, progress=opts.progress)
    V, F = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    n = target_faces(opts, len(F))
    if n is None:
        x_c, faces = V, F
    else:
        v, faces = decimate_to(V, F, n)
        x_c, _, _ = closest_surface_points(V, F, v)
    # small chunks: the normals' Jacobians keep autograd graphs alive per chunk (peak memory)
    fields = avatar.bake(torch.as_tensor(x_c, dtype=avatar.dtype, device=avatar.device), chunk=BAKE_CHUNK)
    missing = [k for k in ("E", "P", "W") if k not in fields]
    if missing:
        raise ImavatarError(f"{src}: the avatar's deformer has no {missing} fields; only IMAvatar's "
                            "morphing deformer can be exported as blendshapes and skinning")
    rig = rig_from_baked(avatar.head, x_c, faces, fields, src)
    shading = getattr(avatar.texture, "shading", None)
    # avatar.bake scales a shaded texture's albedo by the light's exposure: the texels get the same factor
    exposure = None if shading is None else shading.exposure(fields["normal"]).detach()
    fine = FineSurface(V / rig.unit, F, texture_field_colors(avatar, rig.unit, exposure))
    # the exported albedo carries the exposure: the light that reproduces the renders divides it out
    light = None if shading is None else (shading.coeffs.detach().cpu().double() / exposure.cpu().double()).numpy()
    return Source(rig, fine, decimated=n is not None, albedo=shading is not None, light=light)


def texture_field_colors(avatar, unit: float, exposure: torch.Tensor | None):
    """The avatar's colour at canonical surface points as avatar.bake gives it (canonical condition):
    a shaded texture's albedo times `exposure` [3], else the texture's radiance (which reads the
    deformed normal, Eq. 6). -> color_at(points [K, 3] metres, face, bary) -> sRGB [K, 3]"""
    cond = avatar.canonical_condition()

    def color_at(points: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(points * unit, dtype=avatar.dtype, device=avatar.device)
        out = []
        for s in range(0, len(x), FIELD_CHUNK):
            c = x[s:s + FIELD_CHUNK]
            frame = torch.zeros(len(c), dtype=torch.long, device=c.device)
            if exposure is not None:
                with torch.no_grad():
                    rgb = avatar.albedo_points(c, frame, cond) * exposure
            else:
                rgb = avatar.surface_attributes(c, frame, cond, lit=False)["rgb"].detach()
            out.append(rgb.clamp(0, 1).cpu().double())
        return torch.cat(out).numpy()

    return color_at
