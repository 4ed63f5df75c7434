"""Assembling subject k of the built-in head: mesh, rig, expressions, landmarks, colours."""
from __future__ import annotations

from dataclasses import fields, replace
from functools import lru_cache

import numpy as np

from ...errors import ImavatarError
from ...mesh_utils import vertex_normals
from ..spec import HeadSpec
from .anatomy import anatomy_for
from .appearance import vertex_colors
from .expressions import expression_dirs
from .landmarks import embed_landmarks
from .rig import joint_regressor, pose_correctives, skinning_weights
from .surface import subject_surface


def build_builtin_head(k: int = 0) -> HeadSpec:
    """The procedural head of subject k: deterministic, built once per process and k.

    Every call returns its own copy of the arrays (a few milliseconds), so callers
    may modify them without affecting one another.
    """
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise ImavatarError(f"builtin head: subject must be an integer >= 0, got {k!r}")
    spec = _build(int(k))
    return replace(spec, **{f.name: getattr(spec, f.name).copy() for f in fields(spec)
                            if isinstance(getattr(spec, f.name), np.ndarray)})


@lru_cache(maxsize=16)
def _build(k: int) -> HeadSpec:
    a = anatomy_for(k)
    s = subject_surface(k)
    normals = vertex_normals(s.verts, s.faces)
    lmk_faces, lmk_bary = embed_landmarks(s, a)
    f32 = lambda x: np.ascontiguousarray(x, dtype=np.float32)  # noqa: E731
    return HeadSpec(
        v_template=f32(s.verts),
        faces=s.faces.astype(np.int64),
        expr_dirs=f32(expression_dirs(s, a, normals)),
        pose_dirs=f32(pose_correctives(s, a, normals)),
        weights=f32(skinning_weights(s, a)),
        j_regressor=f32(joint_regressor(s, a)),
        lmk_faces=lmk_faces.astype(np.int64),
        lmk_bary=f32(lmk_bary),
        colors=f32(vertex_colors(s, a)),
        name=f"builtin:{k}",
    )
