"""The built-in head's mesh: the meshed skin plus two eyeball spheres, with part labels."""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .anatomy import Anatomy, anatomy_for
from .mesh import mesh_sdf, signed_volume
from .skin import HeadShape, edge_target, eye_frame, head_box, head_warp

SKIN, EYE_L, EYE_R = 0, 1, 2


@dataclass(frozen=True)
class Surface:
    verts: np.ndarray  # [V, 3] metres
    faces: np.ndarray  # [F, 3]
    part: np.ndarray  # [V] SKIN, EYE_L or EYE_R
    gaze_angle: np.ndarray  # [V] angle from the eye's gaze axis (eyeball vertices; 0 elsewhere)


def eyeball(center: np.ndarray, radius: float, n_lon: int = 18) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sphere with its pole on +z (the gaze) and rings packed near the pole for the iris.

    Returns vertices [V, 3], outward faces [F, 3] and each vertex's angle from the gaze [V].
    """
    deg = np.array([3, 6, 7.5, 9, 13, 18, 24, 28.5, 30.5, 35, 45, 60, 80, 105, 135, 160])
    theta = np.radians(deg)
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    ring = np.stack([np.sin(theta)[:, None] * np.cos(phi), np.sin(theta)[:, None] * np.sin(phi),
                     np.cos(theta)[:, None] * np.ones_like(phi)], -1).reshape(-1, 3)
    unit = np.concatenate([[[0, 0, 1.0]], ring, [[0, 0, -1.0]]])
    angle = np.concatenate([[0.0], np.repeat(theta, n_lon), [np.pi]])
    n_rings, last = len(theta), len(unit) - 1
    at = lambda r, s: 1 + r * n_lon + (s % n_lon)  # noqa: E731
    faces = [(0, at(0, s), at(0, s + 1)) for s in range(n_lon)]
    for r in range(n_rings - 1):
        for s in range(n_lon):
            faces += [(at(r, s), at(r + 1, s), at(r + 1, s + 1)), (at(r, s), at(r + 1, s + 1), at(r, s + 1))]
    faces += [(last, at(n_rings - 1, s + 1), at(n_rings - 1, s)) for s in range(n_lon)]
    faces = np.array(faces, dtype=np.int64)
    verts = np.asarray(center) + radius * unit
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces, angle


@lru_cache(maxsize=4)
def subject_surface(k: int) -> Surface:
    """build_surface of subject k, once per process (shared: callers must not modify its arrays)."""
    return build_surface(anatomy_for(k))


def build_surface(a: Anatomy) -> Surface:
    """Subject a's own mesh: its skin meshed from its sdf, and its two eyeballs."""
    return with_eyeballs(a, *mesh_sdf(HeadShape(a), *head_box(a), head_warp(a), edge_target(a)))


def with_eyeballs(a: Anatomy, skin_v: np.ndarray, skin_f: np.ndarray) -> Surface:
    """Skin vertices [Vs, 3] and faces [Fs, 3], followed by the eyeballs of anatomy a (always the same topology)."""
    verts, faces, parts, angles = [skin_v], [skin_f], [np.full(len(skin_v), SKIN)], [np.zeros(len(skin_v))]
    offset = len(skin_v)
    for label, side in ((EYE_L, 1), (EYE_R, -1)):
        v, f, ang = eyeball(eye_frame(a, side)[0], a.eye_radius)
        verts.append(v)
        faces.append(f + offset)
        parts.append(np.full(len(v), label))
        angles.append(ang)
        offset += len(v)
    return Surface(np.concatenate(verts), np.concatenate(faces), np.concatenate(parts), np.concatenate(angles))
