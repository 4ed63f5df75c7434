"""The built-in procedural head: a FLAME-structured morphable head made by our own code.

FLAME itself may not be redistributed, so demos, tests, synthetic data and the
viewer use this head by default. `build_builtin_head(k)` gives subject k
(k = 0 is the default face; every k >= 0 is a different, deterministic person):

1. anatomy (builtin_anatomy): proportions and colours of subject k;
2. skin (builtin_shape, builtin_mesh, builtin_decimate): a smooth SDF of skull,
   face, jaw, nose, lips, ears and neck with carved eye openings and a mouth slit,
   meshed by marching cubes and decimated towards anatomical edge lengths; two
   eyeball spheres (builtin_surface);
3. rig (builtin_rig): smooth skinning weights, joint regressor, pose correctives;
4. 50 expression components (builtin_expressions), landmarks (builtin_landmarks),
   colours (builtin_appearance).

Everything is in metres, FLAME rest pose, face looking +z, y up, subject's left at +x.
"""
from __future__ import annotations

from dataclasses import fields, replace
from functools import lru_cache

import numpy as np

from ..errors import ImavatarError
from .builtin_anatomy import anatomy_for
from .builtin_appearance import vertex_colors
from .builtin_expressions import expression_dirs
from .builtin_landmarks import embed_landmarks
from .builtin_mesh import vertex_normals
from .builtin_rig import joint_regressor, pose_correctives, skinning_weights
from .builtin_surface import build_surface
from .spec import HeadSpec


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
    s = build_surface(a)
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
