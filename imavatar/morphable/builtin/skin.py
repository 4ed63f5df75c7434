"""The built-in head's skin surface as one smooth signed-distance field.

Masses (skull, face, cheeks, jaw, chin, nose, lips, ears, neck, shoulders) are
smoothly united; then the eye openings and the mouth slit are carved and the
shoulders stub is cut flat. Negative inside, metres.
"""
from __future__ import annotations

import numpy as np

from .anatomy import Anatomy, mirror
from .grid import Fisheye
from .sdf import (
    Step, ball_bounds, disc, ellipsoid, ellipsoid_bounds, evaluate, merge_bounds, norm, rot_x, rot_y, rot_z,
    round_cone, rounded_box, smax, smin, sphere, to_local,
)


def _ellipse_cylinder(p: np.ndarray, cx: float, cz: float, rx: float, rz: float) -> np.ndarray:
    """Vertical (along y) elliptic cylinder, distance bound."""
    q = np.stack([(p[:, 0] - cx) / rx, (p[:, 2] - cz) / rz], -1)
    k0 = norm(q)
    k1 = norm(q / np.array([rx, rz]))
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def side_frame(center, R_left: np.ndarray, side: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame of a paired part: the left (+x) one as given, the right one its mirror image.

    With these axes local coordinates mean the same on both sides (local +x away from
    the midline), so one local shape serves both.
    """
    c = np.array([side * center[0], center[1], center[2]], dtype=float)
    return c, (R_left if side > 0 else np.diag([-1.0, 1.0, 1.0]) @ R_left)


def eye_frame(a: Anatomy, side: int) -> tuple[np.ndarray, np.ndarray]:
    """Centre and axes (columns: outward, up, forward) of the eye on `side` (+1 left, -1 right)."""
    return side_frame(a.eye_center, rot_z(a.eye_tilt), side)  # outer corner raised


def almond(u: np.ndarray, v: np.ndarray, half_width: float, half_height: float, round_: float = 0.0) -> np.ndarray:
    """2D lens bounded by two circular arcs, centred at 0, corners rounded by `round_`; negative inside."""
    w, h = half_width - round_, half_height - round_
    R = (w ** 2 + h ** 2) / (2 * h)
    off = R - h
    return np.maximum(np.hypot(u, v + off) - R, np.hypot(u, v - off) - R) - round_


def eye_angles(p: np.ndarray, a: Anatomy, side: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Direction of p seen from the eye centre: (azimuth outward, elevation, distance)."""
    c, R = eye_frame(a, side)
    q = to_local(p, c, R)
    dist = norm(q)
    return np.arctan2(q[:, 0], q[:, 2]), np.arctan2(q[:, 1], np.hypot(q[:, 0], q[:, 2])), dist


def eye_opening(p: np.ndarray, a: Anatomy, side: int) -> np.ndarray:
    """The carved eye: a lens-shaped opening in the lids, a cone from the eye centre.

    The cone makes the lid margins radial walls as thick as the lids; it stops just
    outside the lids so brows and cheeks stay intact. Inside the eyeball only a small
    pit remains (hidden by the eyeball), which keeps the hidden surface small.
    """
    az, el, dist = eye_angles(p, a, side)
    cone = dist * almond(az, el, a.eye_open_width, a.eye_open_height, 0.12)
    reach = dist - (a.eye_radius + a.lid_thickness + 0.002)
    pit = dist - 0.5 * a.eye_radius
    return smin(pit, smax(cone, reach, 0.002), 0.002)


def mouth_local(p: np.ndarray, a: Anatomy) -> np.ndarray:
    """Points in a frame bent along the dental arch: x, height above the slit, depth."""
    u = p[:, 0] / a.mouth_half_width
    y = p[:, 1] - a.mouth_y - 0.0015 * u ** 2  # corners slightly raised
    z = p[:, 2] - (a.mouth_z - a.mouth_depth / 2) + a.mouth_arch * u ** 2
    return np.stack([p[:, 0], y, z], -1)


SLIT_BACK = 0.004  # how far the slit reaches behind mouth_depth (metres)
SLIT_FRONT = 0.012  # how far it reaches in front of the lips, so it cuts through them at every x


def mouth_slit(p: np.ndarray, a: Anatomy) -> np.ndarray:
    """The slit between the lips (thin rounded slab following the arch)."""
    q = mouth_local(p, a)
    q[:, 2] -= 0.5 * (SLIT_FRONT - SLIT_BACK)
    half = (a.mouth_half_width, a.slit_half_height, 0.5 * (a.mouth_depth + SLIT_FRONT + SLIT_BACK))
    return rounded_box(q, half, a.slit_half_height * 0.95)


def ear_frame(a: Anatomy, side: int) -> tuple[np.ndarray, np.ndarray]:
    """Centre and axes (columns: outward normal, up, forward) of the pinna on `side`.

    The pinna hinges at its front edge (`ear_attach`), flares its back edge away from
    the head and tilts its top backwards.
    """
    R = rot_y(-a.ear_flare) @ rot_x(-a.ear_tilt)
    center = np.asarray(a.ear_attach) - a.ear_half_width * R[:, 2]
    return side_frame(center, R, side)


def _ear(p: np.ndarray, a: Anatomy, side: int) -> np.ndarray:
    c, R = ear_frame(a, side)
    q = to_local(p, c, R)
    t, h, w = a.ear_half_thickness, a.ear_half_height, a.ear_half_width
    pinna = disc(q, (0.0, 0.0, 0.0), (h - t, w - t), t)
    pinna = smin(pinna, disc(q, (0.0, -0.72 * h, 0.15 * w), (0.32 * h, 0.5 * w), 1.15 * t), 0.004)  # lobe
    # the root joins the back of the pinna's front edge, along its whole height, to the head
    pinna = smin(pinna, ellipsoid(q, (-1.8 * t, -0.08 * h, 0.7 * w), (1.8 * t, 0.85 * h, 0.45 * w)), 0.006)
    # the helix rim stays; inside it a shallow groove (leaving more than half the pinna's
    # thickness) and the deeper concha bowl in front, backed by the root
    groove = ellipsoid(q, (1.2 * t, 0.06 * h, -0.05 * w), (t, 0.8 * h, 0.72 * w))
    concha = ellipsoid(q, (1.2 * t, -0.12 * h, 0.4 * w), (1.5 * t, 0.36 * h, 0.55 * w))
    return smax(pinna, -smin(groove, concha, 0.003), 0.0015)


def _ellipsoid_step(center, radii, k: float) -> Step:
    c, r = np.asarray(center, float), np.asarray(radii, float)
    return Step("union", lambda p: ellipsoid(p, c, r), *ellipsoid_bounds(c, r), k)


def _cone_step(a, b, ra: float, rb: float, k: float) -> Step:
    a, b = np.asarray(a, float), np.asarray(b, float)
    lo, hi = merge_bounds(ball_bounds(a, max(ra, rb)), ball_bounds(b, max(ra, rb)))
    return Step("union", lambda p: round_cone(p, a, b, ra, rb), lo, hi, k)


def _paired(make, *anchors) -> list[Step]:
    """make(*anchors) for the left part and make(*mirrored anchors) for the right one."""
    return [make(*[np.asarray(x, float) for x in anchors]), make(*[mirror(x) for x in anchors])]


def head_program(a: Anatomy) -> tuple:
    """The skin as a CSG program: (base shape, steps). See sdf.evaluate."""
    skull_c, skull_r = np.asarray(a.skull_center), np.asarray(a.skull_radii)
    base = lambda p: ellipsoid(p, skull_c, skull_r)  # noqa: E731
    # wide blends first: they set how far every later step must be evaluated (see evaluate)
    rx, rz = a.neck_radii
    neck_lo = (-rx, a.bottom_y - 0.05, a.neck_center_z - rz)
    neck_hi = (rx, a.skull_center[1], a.neck_center_z + rz)
    steps = [Step("union", lambda p: smax(_ellipse_cylinder(p, 0.0, a.neck_center_z, rx, rz),
                                          p[:, 1] - a.skull_center[1], 0.01), neck_lo, neck_hi, 0.02),
             _ellipsoid_step(a.shoulder_center, a.shoulder_radii, 0.04)]
    steps.append(_ellipsoid_step(a.face_center, a.face_radii, 0.02))
    steps += _paired(lambda c: _ellipsoid_step(c, a.lower_cheek_radii, 0.02), a.lower_cheek_center)
    steps += _paired(lambda c: _ellipsoid_step(c, a.cheek_radii, 0.02), a.cheek_center)
    # mandible: chin, body to the jaw angles, ramus up to the condyles
    steps.append(_ellipsoid_step(a.chin_center, a.chin_radii, 0.02))
    steps += _paired(lambda f, g: _cone_step(f, g, a.jaw_radius * 1.05, a.jaw_radius, 0.02), a.jaw_front, a.jaw_angle)
    steps += _paired(lambda g, c: _cone_step(g, c, a.jaw_radius, a.jaw_radius * 0.9, 0.02), a.jaw_angle, a.condyle)
    steps.append(_ellipsoid_step(a.muzzle_center, a.muzzle_radii, 0.015))
    # brow ridge
    steps += _paired(lambda g, b: _cone_step(g, b, a.brow_radius, a.brow_radius * 0.8, 0.012), a.glabella, a.brow_lateral)
    # eyelids: a shell over each eyeball, blended into the face
    lid_r = a.eye_radius + a.lid_thickness
    for side in (1, -1):
        c = eye_frame(a, side)[0]
        steps.append(Step("union", lambda p, c=c: sphere(p, c, lid_r), *ball_bounds(c, lid_r), 0.006))
    # nose: bridge, body, tip, columella, wings (the body keeps the wings joined to the bridge)
    tip = np.asarray(a.nose_tip)
    body_c = 0.45 * tip + 0.3 * np.asarray(a.subnasale) + 0.25 * np.asarray(a.nose_root) + (0, 0, -0.006)
    steps.append(_ellipsoid_step(body_c, (a.ala[0] + 0.001, 0.016, 0.014), 0.008))
    steps.append(_cone_step(a.nose_root, tip + (0, 0.004, -0.001), a.nose_bridge_radius, a.nose_tip_radius * 0.85, 0.008))
    steps.append(Step("union", lambda p: sphere(p, tip, a.nose_tip_radius), *ball_bounds(tip, a.nose_tip_radius), 0.008))
    steps.append(_cone_step(tip + (0, -0.004, -0.002), a.subnasale, 0.0045, 0.004, 0.008))
    ala_r = a.ala_radius * np.array([0.85, 0.85, 1.35])
    steps += _paired(lambda c: _ellipsoid_step(c, ala_r, 0.01), a.ala)
    # lips
    steps.append(_ellipsoid_step(a.upper_lip_center, a.upper_lip_radii, 0.009))
    steps.append(_ellipsoid_step(a.lower_lip_center, a.lower_lip_radii, 0.009))
    # ears
    ear_extent = 2 * max(a.ear_half_height, a.ear_half_width) + 0.01
    for side in (1, -1):
        c = ear_frame(a, side)[0]
        steps.append(Step("union", lambda p, side=side: _ear(p, a, side), *ball_bounds(c, ear_extent), 0.005))
    # carve the eye openings and the mouth slit
    reach = a.eye_radius + a.lid_thickness + 0.004
    for side in (1, -1):
        c = eye_frame(a, side)[0]
        steps.append(Step("carve", lambda p, side=side: eye_opening(p, a, side), *ball_bounds(c, reach), 0.0025))
    slit_lo = (-a.mouth_half_width, a.mouth_y - a.slit_half_height,
               a.mouth_z - a.mouth_depth - SLIT_BACK - a.mouth_arch)
    slit_hi = (a.mouth_half_width, a.mouth_y + a.slit_half_height + 0.0015, a.mouth_z + SLIT_FRONT)
    steps.append(Step("carve", lambda p: mouth_slit(p, a), slit_lo, slit_hi, 0.002))
    return base, steps


class HeadShape:
    """The skin's signed distance (negative inside, metres) for one anatomy."""

    def __init__(self, a: Anatomy, margin: float = 0.012):
        self.anatomy = a
        self.margin = margin  # values are exact within this distance of the surface
        self.base, self.steps = head_program(a)

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """p: [N, 3] -> [N]."""
        d = evaluate(self.base, self.steps, p, self.margin)
        return smax(d, self.anatomy.bottom_y - p[:, 1], 0.025)  # cut the stub flat


def head_box(a: Anatomy) -> tuple[np.ndarray, np.ndarray]:
    """World box that holds the whole head with a margin (metres)."""
    sx, sy, sz = a.skull_center
    rx, ry, rz = a.skull_radii
    half_x = max(a.shoulder_radii[0], a.ear_attach[0] + 2 * a.ear_half_width + 0.01, rx) + 0.01
    lo = (-half_x, a.bottom_y - 0.01, min(sz - rz, a.shoulder_center[2] - a.shoulder_radii[2]) - 0.01)
    hi = (half_x, sy + ry + 0.01, a.nose_tip[2] + a.nose_tip_radius + 0.01)
    return np.array(lo), np.array(hi)


def head_warp(a: Anatomy) -> Fisheye:
    """Meshing grid: 2.4 mm steps over the face and ears, up to 8 mm over the scalp, neck and back.

    Fine enough for the 4 mm mouth slit and the eyelid margins; decimation then thins it.
    """
    return Fisheye(center=(0.0, -0.02, 0.02), radii=(0.1, 0.075, 0.09),
                   fine=0.0024, coarse=0.008, blend=(0.95, 1.6))


def edge_target(a: Anatomy):
    """Target edge length (metres) of the skin mesh at points [N, 3] -> [N].

    Fine where the face moves and is looked at (lips, lids, nose, ears), coarse over
    the scalp, neck and the hidden pits behind the eyeballs; the target grows with
    distance from each region so the triangle size changes gradually.
    """
    regions = [  # centre, radii, length at the region
        ((0.0, -0.02, 0.05), (0.06, 0.075, 0.05), 0.0035),  # face
        ((0.0, a.mouth_y, a.mouth_z - 0.01), (0.03, 0.014, 0.025), 0.002),  # lips
        ((0.0, a.nose_tip[1] + 0.005, a.nose_tip[2] - 0.01), (0.018, 0.03, 0.02), 0.0026),  # nose
    ]
    for side in (1, -1):
        regions.append((eye_frame(a, side)[0], (0.02, 0.015, 0.02), 0.002))  # lids
        regions.append((ear_frame(a, side)[0], (0.012, 0.034, 0.022), 0.0028))  # ears
    growth = 0.3  # extra metres of edge per metre away from a region
    eyes = [eye_frame(a, side)[0] for side in (1, -1)]

    def target(p: np.ndarray) -> np.ndarray:
        t = np.full(len(p), 0.0105)
        for c, r, length in regions:
            rho = norm((p - np.asarray(c)) / np.asarray(r))
            t = np.minimum(t, length + growth * np.maximum(rho - 1.0, 0.0) * min(r))
        for c in eyes:  # the pit inside the eyeball is never seen
            t = np.where(norm(p - c) < 0.8 * a.eye_radius, 0.006, t)
        return t

    return target
