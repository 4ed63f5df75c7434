"""The 68-point landmark embedding (iBUG-68 layout) of the built-in head.

Each landmark starts as a 3D target built from the anatomy's anchors and is
snapped to the closest point of the skin mesh; the embedding stores that
point's face and barycentric coordinates, as FLAME's static embedding does.
iBUG numbering follows the image of a face seen from the front: index 0 is on
the image's left, i.e. the subject's right (-x).
"""
from __future__ import annotations

import numpy as np

from ...mesh_utils import closest_on_triangles
from ..spec import N_LANDMARKS
from .anatomy import Anatomy
from .regions import brow_point, mouth_corner, vermilion_heights
from .skin import eye_frame
from .surface import SKIN, Surface

# iBUG-68 mirror pairs (the landmark on the other side of the face)
MIRROR = np.array(
    list(range(16, -1, -1))  # jaw line
    + list(range(26, 16, -1))  # brows
    + [27, 28, 29, 30, 35, 34, 33, 32, 31]  # nose
    + [45, 44, 43, 42, 47, 46, 39, 38, 37, 36, 41, 40]  # eyes
    + [54, 53, 52, 51, 50, 49, 48, 59, 58, 57, 56, 55]  # outer lips
    + [64, 63, 62, 61, 60, 67, 66, 65]  # inner lips
)


def _lerp(p: np.ndarray, q: np.ndarray, ts) -> list[np.ndarray]:
    return [(1 - t) * p + t * q for t in ts]


def _jaw_line(a: Anatomy) -> list[np.ndarray]:
    """Points 8..16 (chin to the left ear) of the face contour."""
    top = np.array([a.condyle[0] + 0.013, a.eye_center[1] - 0.01, a.condyle[2] + 0.02])
    angle = np.array([a.jaw_angle[0] + 0.006, a.jaw_angle[1] + 0.003, a.jaw_angle[2] + 0.035])
    chin = np.array([0.0, a.chin_center[1] - a.chin_radii[1] + 0.002, a.chin_center[2] + 0.5 * a.chin_radii[2]])
    mid_up = 0.5 * (top + angle) + (0.005, 0.0, -0.002)
    mid_low = 0.5 * (angle + chin) + (0.005, -0.006, 0.0)
    path = [chin, mid_low, angle, mid_up, top]
    pts = []
    for i in range(4):  # two landmarks per path segment, the end point once
        pts += _lerp(path[i], path[i + 1], (0.0, 0.5))
    return pts + [top]


def _eye(a: Anatomy, side: int) -> list[np.ndarray]:
    """Lid-margin points of one eye: outer corner, two upper, inner corner, two lower (local order)."""
    c, R = eye_frame(a, side)
    w, h = a.eye_open_width - 0.12, a.eye_open_height
    rad = (w ** 2 + h ** 2) / (2 * h)
    off = rad - h
    arc = lambda az: np.sqrt(rad ** 2 - az ** 2) - off  # noqa: E731 - elevation of the upper lid
    dist = a.eye_radius + 0.5 * a.lid_thickness

    def at(az, el):
        d = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
        return c + dist * (R @ d)

    third = w / 3
    return [at(w, 0.0), at(third, arc(third)), at(-third, arc(third)), at(-w, 0.0),
            at(-third, -arc(third)), at(third, -arc(third))]


def landmark_targets(a: Anatomy) -> np.ndarray:
    """[68, 3] iBUG-68 targets near the skin (before snapping)."""
    left_jaw = _jaw_line(a)  # 8 .. 16
    flip = np.array([-1.0, 1.0, 1.0])
    jaw = [q * flip for q in left_jaw[:0:-1]] + left_jaw  # 0 .. 16
    fwd = np.array([0.0, 0.0, 0.01])
    brows = [brow_point(a, -1, t) + fwd for t in (0.95, 0.72, 0.5, 0.28, 0.06)]
    brows += [brow_point(a, 1, t) + fwd for t in (0.06, 0.28, 0.5, 0.72, 0.95)]
    root = np.array([0.0, a.eye_center[1] + 0.006, a.nose_root[2] + a.nose_bridge_radius + 0.004])
    tip = np.asarray(a.nose_tip) + (0, 0, a.nose_tip_radius + 0.003)
    nose = _lerp(root, tip, (0.0, 1 / 3, 2 / 3, 1.0))
    sub = np.asarray(a.subnasale) + (0, 0.0, 0.002)
    ala = np.asarray(a.ala) + (0.001, -0.004, -0.002)
    mid = np.array([0.0065, sub[1] + 0.001, sub[2] + 0.003])
    nose += [ala * flip, mid * flip, sub, mid, ala]
    # eyes: subject's right eye (-x) first, from its outer corner; then the left from its inner corner
    r_eye, l_eye = _eye(a, -1), _eye(a, 1)
    eyes = r_eye + [l_eye[i] for i in (3, 2, 1, 0, 5, 4)]
    # lips
    hw = a.mouth_half_width

    def front(x: float) -> float:
        return a.mouth_z - a.mouth_arch * (x / hw) ** 2 + 0.004

    up_h, low_h = vermilion_heights(a)

    def upper(x, f=1.0):  # on the upper vermilion border
        return np.array([x, a.mouth_y + f * up_h * np.sqrt(max(1 - (x / hw) ** 2, 0.05)), front(x)])

    def lower(x, f=1.0):
        return np.array([x, a.mouth_y - f * low_h * np.sqrt(max(1 - (x / hw) ** 2, 0.05)), front(x)])

    def inner(x, sign):
        u = x / hw
        y = a.mouth_y + 0.0015 * u ** 2 + sign * (a.slit_half_height + 0.0003)
        return np.array([x, y, a.mouth_z - a.mouth_arch * u ** 2 - 0.004])

    lips = [mouth_corner(a, -1), upper(-0.6 * hw), upper(-0.25 * hw, 1.08), upper(0.0, 0.95), upper(0.25 * hw, 1.08),
            upper(0.6 * hw), mouth_corner(a, 1), lower(0.6 * hw), lower(0.25 * hw), lower(0.0), lower(-0.25 * hw),
            lower(-0.6 * hw)]
    ic = mouth_corner(a, 1) - (0.002, 0, 0)
    lips += [ic * flip, inner(-0.4 * hw, 1), inner(0.0, 1), inner(0.4 * hw, 1), ic,
             inner(0.4 * hw, -1), inner(0.0, -1), inner(-0.4 * hw, -1)]
    out = np.array(jaw + brows + nose + eyes + lips)
    assert out.shape == (N_LANDMARKS, 3)
    return out


def snap_to_mesh(points: np.ndarray, verts: np.ndarray, faces: np.ndarray,
                 candidates: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """Closest mesh point of each point: face index [N] and barycentrics [N, 3].

    Exact among the `candidates` faces whose centroids are nearest (plenty for
    meshes whose triangles are much smaller than the distances involved).
    """
    cent = verts[faces].mean(1)
    d2 = ((points[:, None, :] - cent[None]) ** 2).sum(-1)
    near = np.argpartition(d2, min(candidates, len(faces) - 1), axis=1)[:, :candidates]
    dist, bary = closest_on_triangles(points, verts[faces[near]])
    best = dist.argmin(1)
    rows = np.arange(len(points))
    return near[rows, best], bary[rows, best]


def embed_landmarks(s: Surface, a: Anatomy) -> tuple[np.ndarray, np.ndarray]:
    """lmk_faces [68] (indices into s.faces) and lmk_bary [68, 3] on the skin."""
    skin_faces = np.flatnonzero((s.part[s.faces] == SKIN).all(1))
    f, bary = snap_to_mesh(landmark_targets(a), s.verts, s.faces[skin_faces])
    return skin_faces[f], bary
