"""Procedural vertex colours (albedo) of the built-in head.

Skin tone with slightly redder cheeks, nose and ears; lips; the dark mouth
interior; eyebrows; a hair cap above a hairline; white sclera with a coloured
iris and black pupil on the eyeballs. Colours come from the Anatomy, so every
subject has its own.
"""
from __future__ import annotations

import numpy as np

from .anatomy import Anatomy
from .regions import brow_point, falloff, smoothstep, vermilion_heights
from .sdf import ellipsoid
from .skin import SLIT_BACK, ear_frame, mouth_local
from .surface import EYE_L, EYE_R, SKIN, Surface

IRIS_ANGLE = np.radians(29.5)  # half-angle of the iris seen from the eyeball centre
PUPIL_ANGLE = np.radians(8.2)
SCLERA = np.array([0.93, 0.91, 0.88])
PUPIL = np.array([0.03, 0.02, 0.02])
MOUTH_INSIDE = np.array([0.32, 0.1, 0.1])


def _mix(base: np.ndarray, color, amount: np.ndarray) -> np.ndarray:
    return base + (np.asarray(color) - base) * np.clip(amount, 0.0, 1.0)[:, None]


def hairline_height(p: np.ndarray, a: Anatomy) -> np.ndarray:
    """Height (y) of the hairline above each point's direction around the vertical axis, [N].

    H(theta) = c0 + c1 cos(theta) + c2 cos(2 theta) through the forehead (front), the
    temples (sides) and the nape (back) heights.
    """
    theta = np.arctan2(p[:, 0], p[:, 2] - a.skull_center[2])
    front, side, back = a.hairline_y, 0.035, a.hair_nape_y
    c0, c1, c2 = (front + 2 * side + back) / 4, (front - back) / 2, (front - 2 * side + back) / 4
    return c0 + c1 * np.cos(theta) + c2 * np.cos(2 * theta)


def brow_mask(p: np.ndarray, a: Anatomy) -> np.ndarray:
    """Eyebrows: a soft band along each brow, thinning towards its outer end, [N]."""
    ax = np.abs(p[:, 0])
    inner, outer = brow_point(a, 1, 0.0)[0], brow_point(a, 1, 1.0)[0]
    t = np.clip((ax - inner) / (outer - inner), 0.0, 1.0)
    # centre line of the brow at each point's |x| (brow_point is linear in t along x)
    y0, y1 = brow_point(a, 1, 0.0)[1], brow_point(a, 1, 1.0)[1]
    arch = np.array([brow_point(a, 1, float(u))[1] - ((1 - u) * y0 + u * y1) for u in np.linspace(0, 1, 21)])
    center = (1 - t) * y0 + t * y1 + np.interp(t, np.linspace(0, 1, 21), arch)
    half = 0.0042 * (1.0 - 0.45 * t)
    band = smoothstep(half + 0.0012, half - 0.0008, np.abs(p[:, 1] - center))
    ends = smoothstep(inner - 0.004, inner + 0.002, ax) * smoothstep(outer + 0.003, outer - 0.004, ax)
    front = smoothstep(a.glabella[2] - 0.035, a.glabella[2] - 0.02, p[:, 2])
    return band * ends * front


def vertex_colors(s: Surface, a: Anatomy) -> np.ndarray:
    """[V, 3] albedo in [0, 1]."""
    p = s.verts
    skin = np.asarray(a.skin)
    col = np.tile(skin, (len(p), 1))
    # gentle low-frequency variation and flushed areas
    wave = np.sin(p @ np.array([41.0, 23.0, 17.0]) + 1.3) * np.sin(p @ np.array([-19.0, 37.0, 29.0]) + 0.4)
    col *= (1 + 0.03 * wave)[:, None]
    flush = np.asarray(a.skin) * np.array([1.0, 0.82, 0.82])
    for side in (1, -1):
        col = _mix(col, flush, 0.5 * falloff(p, (side * 0.04, a.mouth_y + 0.03, 0.05), (0.022, 0.02, 0.03)))
        col = _mix(col, flush, 0.4 * falloff(p, ear_frame(a, side)[0], (0.03, 0.04, 0.035)))
    col = _mix(col, flush, 0.45 * falloff(p, a.nose_tip, (0.013, 0.013, 0.015)))
    # lips: on either lip mass, between the vermilion borders
    lips = np.minimum(ellipsoid(p, a.upper_lip_center, a.upper_lip_radii),
                      ellipsoid(p, a.lower_lip_center, a.lower_lip_radii))
    up_h, low_h = vermilion_heights(a)
    y = p[:, 1] - a.mouth_y
    red = smoothstep(0.0015, -0.0006, lips) * smoothstep(up_h + 0.001, up_h - 0.0008, y)
    col = _mix(col, a.lip, red * smoothstep(-low_h - 0.001, -low_h + 0.0008, y))
    # mouth interior: deep in the slit
    q = mouth_local(p, a)
    back = -(a.mouth_depth / 2 + SLIT_BACK)  # the slit's back end in the bent frame
    inside = smoothstep(a.mouth_depth / 2 - 0.008, a.mouth_depth / 2 - 0.016, q[:, 2])
    inside *= smoothstep(back - 0.006, back - 0.002, q[:, 2])
    inside *= smoothstep(a.slit_half_height + 0.004, a.slit_half_height + 0.001, np.abs(q[:, 1]))
    inside *= smoothstep(a.mouth_half_width + 0.002, a.mouth_half_width - 0.004, np.abs(p[:, 0]))
    col = _mix(col, MOUTH_INSIDE, inside)
    # nostrils: the underside of the nose wings
    for side in (1, -1):
        hole = falloff(p, (side * 0.0065, a.subnasale[1] + 0.002, a.subnasale[2] + 0.002), (0.0035, 0.003, 0.0045))
        col = _mix(col, skin * 0.35, smoothstep(0.05, 0.4, hole))
    col = _mix(col, a.brow_color, 0.9 * brow_mask(p, a))
    # hair cap above the hairline, never on the face, ears or neck front
    above = smoothstep(-0.003, 0.004, p[:, 1] - hairline_height(p, a))
    not_face = 1 - smoothstep(0.045, 0.065, p[:, 2]) * smoothstep(0.03, 0.05, a.hairline_y + 0.01 - p[:, 1])
    not_ears = 1 - sum(falloff(p, ear_frame(a, side)[0], (0.02, 0.04, 0.03)) > 0.02 for side in (1, -1))
    crown = smoothstep(a.skull_center[1] + 0.03, a.skull_center[1] + 0.06, p[:, 1]) * smoothstep(
        -0.06, 0.03, p[:, 2])
    hair = above * not_face * not_ears * (1 - a.bald * np.maximum(crown, a.bald > 0.75))
    col = _mix(col, a.hair, hair)
    # eyes
    for part in (EYE_L, EYE_R):
        eye = s.part == part
        ang = s.gaze_angle[eye]
        ring = smoothstep(IRIS_ANGLE - 0.06, IRIS_ANGLE, ang)  # darker limbus at the iris edge
        iris = np.asarray(a.iris) * (0.75 + 0.35 * np.clip(ang / IRIS_ANGLE, 0, 1))[:, None]
        iris = _mix(iris, np.asarray(a.iris) * 0.5, ring)
        eye_col = np.where((ang < IRIS_ANGLE)[:, None], iris, SCLERA)
        col[eye] = np.where((ang < PUPIL_ANGLE)[:, None], PUPIL, eye_col)
    col[s.part == SKIN] = np.clip(col[s.part == SKIN], 0.0, 1.0)
    return np.clip(col, 0.0, 1.0)
