"""How much of a synthetic subject's own geometry an avatar learned, measured on the surface itself.

A subject written by `imavatar synth --detail full` is its base head plus heights along the rest
normal (morphable/detail.py: identity bumps, skin relief, hair), and its dataset records the base
head, as a tracker would. At a point v of the base head's canonical surface the subject's surface
lies h(v) outwards, so a canonical sdf that learned it has sdf(v) = -h(v); the avatar's learned
height is -sdf(v). Rendered normals mix geometry with the deformation and the tracer; this compares
the canonical surface alone, over the vertices the identity layer moves (nose, cheeks, chin, brows),
beside the same numbers for the untrained template start, which an avatar must beat. The surface's
slopes are compared too: the angle between the sdf's gradient at the subject's own canonical vertices
and the subject's vertex normals there (what shading sees, free of the deformation and the tracer).
"""
from __future__ import annotations

import numpy as np
import torch

from ..data.splits import Split
from ..mesh_utils import vertex_normals
from ..morphable.head import FLAME_SCALE


def detailed_subject(split: Split, levels: tuple = ("full",)):
    """The detailed subject a synthetic split was rendered from (morphable/detail.py's DetailedHead for
    `--detail full`; with "volume" in levels also morphable/volume.py's VolumeSubject, hair and torso
    included), or None when the split records none of those (real data, `--detail none`, a head that
    cannot be rebuilt here)."""
    from ..errors import ImavatarError
    from ..morphable.detail import DetailedHead
    from ..morphable.volume import VolumeSubject
    from ..train.trainer import training_subject

    meta = split.sequences[0].extra.get("synthetic")
    detail = meta.get("detail") if isinstance(meta, dict) else None
    if not isinstance(detail, dict) or detail.get("level") not in levels or "seed" not in detail:
        return None
    try:  # the head the dataset records, resolved as training resolves it
        spec, _ = training_subject(split, None, None)
    except ImavatarError:
        return None
    kind = VolumeSubject if detail["level"] == "volume" else DetailedHead
    return kind(spec, seed=int(detail["seed"])).float()


def subject_heights(subject) -> tuple[np.ndarray, dict]:
    """subject (DetailedHead) -> where [V] bool (the base vertices the identity layer moves) and
    {'identity', 'all_detail'}: the subject's outward heights there, mm [V']."""
    layers = subject.layers
    where = layers.identity != 0
    return where, {"identity": layers.identity[where] * 1000.0,
                   "all_detail": (layers.identity + layers.relief + layers.hair)[where] * 1000.0}


def _fit(learned: np.ndarray, truth: np.ndarray) -> dict:
    """learned, truth: [V] heights (mm) -> rms and mean error (a surface grown or shrunk everywhere alike),
    correlation, least-squares slope of learned on truth."""
    err = float(np.sqrt(((learned - truth) ** 2).mean()))
    spread = learned.std() * truth.std()
    corr = float(((learned - learned.mean()) * (truth - truth.mean())).mean() / spread) if spread > 0 else 0.0
    slope = float((learned * truth).sum() / max(float((truth * truth).sum()), 1e-12))
    return {"rms_error_mm": err, "mean_error_mm": float((learned - truth).mean()), "correlation": corr, "slope": slope}


def _normal_error_deg(sdf, points, normals) -> float:
    """Mean angle (deg) between grad sdf at points [N, 3] and unit normals [N, 3]."""
    with torch.enable_grad():
        x = points.detach().requires_grad_(True)
        grad, = torch.autograd.grad(sdf(x).sum(), x)
    cos = torch.nn.functional.cosine_similarity(grad, normals.to(grad), dim=-1).clamp(-1, 1)
    return float(torch.rad2deg(torch.acos(cos)).mean())


@torch.no_grad()
def detail_fit(avatar, subject) -> dict | None:
    """avatar (a canonical `geometry` sdf field in the base head's canonical space), subject (DetailedHead)
    -> {'vertices', 'truth_rms_mm', 'identity': fit, 'all_detail': fit, 'normal_error_deg',
    'template_start': {the same three} (only with a template sdf)}; each fit is rms_error_mm /
    mean_error_mm / correlation / slope. None for avatars without a canonical sdf or built on another
    head (their canonical space is not the subject's). The template itself scores rms_error_mm =
    truth_rms_mm, correlation 0."""
    geometry, head = getattr(avatar, "geometry", None), getattr(avatar, "head", None)
    if geometry is None or not hasattr(geometry, "sdf") or (head is not None and head.spec.name != subject.spec.name):
        return None
    where, heights = subject_heights(subject)
    v = subject.base.canonical_mesh()[torch.from_numpy(where)]  # [V', 3] the base head's canonical surface
    param = next(geometry.parameters())
    v = v.to(param.device, param.dtype)
    to_mm = 1000.0 / FLAME_SCALE
    out = {"vertices": int(where.sum()), "truth_rms_mm": float(np.sqrt((heights["all_detail"] ** 2).mean()))}
    own = subject.canonical_mesh()  # [V, 3] the subject's surface, and its normals
    own_normals = torch.from_numpy(vertex_normals(own.double().numpy(), subject.faces.numpy()))
    own, own_normals = own[torch.from_numpy(where)].to(v), own_normals[torch.from_numpy(where)]

    def scores(sdf) -> dict:
        learned = -sdf(v).double().cpu().numpy() * to_mm
        return {**{name: _fit(learned, h) for name, h in heights.items()},
                "normal_error_deg": _normal_error_deg(sdf, own, own_normals)}

    out.update(scores(geometry.sdf))
    if getattr(geometry, "prior", None) is not None:
        out["template_start"] = scores(geometry.prior)
    return out
