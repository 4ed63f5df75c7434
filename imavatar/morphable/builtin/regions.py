"""Smooth anatomical region functions of rest-pose points, shared by the rig,
the expressions and the colours of the built-in head.

All take points p [N, 3] (metres) and an Anatomy, and return values per point.
"""
from __future__ import annotations

import numpy as np

from .anatomy import Anatomy
from .sdf import norm
from .skin import SLIT_BACK, eye_angles, eye_frame, mouth_local


def smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    """0 below e0, 1 above e1 (or the reverse when e0 > e1), smooth in between."""
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def falloff(p: np.ndarray, center, radii) -> np.ndarray:
    """Compactly supported bump: 1 at center, 0 outside the ellipsoid `radii`. -> [N]"""
    rho2 = (((p - np.asarray(center)) / np.asarray(radii)) ** 2).sum(-1)
    return np.clip(1.0 - rho2, 0.0, None) ** 3


def mouth_corner(a: Anatomy, side: int) -> np.ndarray:
    """Commissure of the lips on `side` (+1 left, -1 right)."""
    return np.array([side * a.mouth_half_width, a.mouth_y + 0.0015, a.mouth_z - a.mouth_arch - 0.004])


def vermilion_heights(a: Anatomy) -> tuple[float, float]:
    """Heights of the upper and lower red lip borders above/below the mouth line (metres)."""
    upper = 0.6 * (a.upper_lip_center[1] + a.upper_lip_radii[1] - a.mouth_y)
    lower = 0.6 * (a.mouth_y - a.lower_lip_center[1] + a.lower_lip_radii[1])
    return upper, lower


def mouth_center(a: Anatomy) -> np.ndarray:
    return np.array([0.0, a.mouth_y, a.mouth_z - 0.006])


def lower_side(p: np.ndarray, a: Anatomy) -> np.ndarray:
    """1 below the mouth line (lower lip, chin), 0 above it (upper lip), [N].

    Between the lips the switch happens inside the slit, so the upper lip never follows
    the jaw; towards the corners both lips share a little (the mouth opens as an oval),
    and beyond the corners it softens into a wide blend across the cheeks.
    """
    q = mouth_local(p, a)
    ax = np.abs(p[:, 0])
    beyond_corner = np.maximum(ax - a.mouth_half_width, 0.0)
    slit_back = -(a.mouth_depth / 2 + SLIT_BACK)  # local depth of the slit's back end
    behind = np.maximum(slit_back + 0.004 - q[:, 2], 0.0)  # from 4 mm before the back end
    # near the corners both lips share the jaw a little, so the mouth opens as an oval
    corner = 0.003 * smoothstep(0.55 * a.mouth_half_width, a.mouth_half_width, ax)
    # within the slit the ramp is narrower than the gap: both lips' inner faces are exactly 0 or 1
    width = 0.6 * a.slit_half_height + corner + 0.4 * beyond_corner + 0.3 * behind
    return smoothstep(width, -width, q[:, 1])


def jaw_region(p: np.ndarray, a: Anatomy) -> np.ndarray:
    """Where the mandible carries the skin, ignoring the upper/lower lip split, [N].

    Full over the chin, the lower lip and the jaw body; fading behind the ramus
    (towards the ear and neck) and down the throat below the mandible.
    """
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    front = smoothstep(a.condyle[2] - 0.025, a.condyle[2] + 0.015, z)
    # the lower border of the mandible, from the chin back to the jaw angle
    t = np.clip((a.chin_center[2] - z) / (a.chin_center[2] - a.jaw_angle[2]), 0.0, 1.0)
    border = (1 - t) * (a.chin_center[1] - a.chin_radii[1]) + t * (a.jaw_angle[1] - a.jaw_radius)
    below = smoothstep(border - 0.05, border, y)
    # the upper cheek stays with the skull: fade above a line from the mouth to the condyle
    s = np.clip((a.mouth_z - a.mouth_arch - z) / (a.mouth_z - a.mouth_arch - a.condyle[2]), 0.0, 1.0)
    line = (1 - s) * (a.mouth_y + 0.004) + s * a.condyle[1]
    cheek = smoothstep(line + 0.012, line - 0.006, y)
    lateral = smoothstep(0.5 * a.mouth_half_width, a.mouth_half_width, np.abs(x))  # between the lips the slit decides
    return front * below * (1 - lateral + lateral * cheek)


def head_share(p: np.ndarray, a: Anatomy) -> np.ndarray:
    """How much a point belongs to the head (vs. the neck base / global joint), [N]."""
    z = p[:, 2]
    # boundary of the head above the neck: under the chin at the front, the nape at the back
    t = np.clip((z - a.neck_center_z + a.neck_radii[1]) / (2 * a.neck_radii[1]), 0.0, 1.0)
    top = (1 - t) * (a.hair_nape_y - 0.03) + t * (a.chin_center[1] - a.chin_radii[1])
    return smoothstep(a.global_joint[1] + 0.01, top, p[:, 1])


def upper_lid(p: np.ndarray, a: Anatomy, side: int) -> np.ndarray:
    """The upper eyelid of `side`: 1 at its margin, fading up to the brow, [N]."""
    az, el, dist = eye_angles(p, a, side)
    shell = smoothstep(a.eye_radius + a.lid_thickness + 0.009, a.eye_radius + a.lid_thickness + 0.001, dist)
    return shell * smoothstep(-0.05, 0.15, el) * smoothstep(1.5, 1.1, np.abs(az))


def lower_lid(p: np.ndarray, a: Anatomy, side: int) -> np.ndarray:
    """The lower eyelid of `side`, [N]."""
    az, el, dist = eye_angles(p, a, side)
    shell = smoothstep(a.eye_radius + a.lid_thickness + 0.007, a.eye_radius + a.lid_thickness + 0.001, dist)
    return shell * smoothstep(0.05, -0.15, el) * smoothstep(1.5, 1.1, np.abs(az))


def lid_rotation(p: np.ndarray, a: Anatomy, side: int) -> np.ndarray:
    """Velocity field of a rotation of the lids about the eye's horizontal axis, [N, 3].

    A positive rotation moves the front of the eye downwards (like jaw opening).
    Linearised: omega x (p - c) with omega the eye's horizontal axis.
    """
    c, R = eye_frame(a, side)
    axis = np.array([R[0, 0] * side, R[1, 0] * side, 0.0])  # mirrored pseudo-vector on the right
    return np.cross(axis / norm(axis), p - c)


def brow_point(a: Anatomy, side: int, t: float) -> np.ndarray:
    """Point along the brow of `side`, t = 0 inner end, 1 outer end (on the skin surface's height)."""
    x = 0.012 + t * (a.brow_lateral[0] + 0.002 - 0.012)
    y = a.glabella[1] + 0.004 + 0.008 * np.sin(np.pi * min(t * 1.15, 1.0)) - 0.004 * t
    return np.array([side * x, y, a.glabella[2]])
