"""Anatomical proportions of the built-in head, and their variation across subjects.

`Anatomy` holds every landmark-like anchor the shape, rig, expressions,
landmarks and colours are built from (metres, FLAME rest pose, face looking
+z, y up, subject's left at +x). Subject 0 uses the defaults; subject k > 0
draws deterministic variations of proportions and colours from k.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

Vec = tuple[float, float, float]


@dataclass(frozen=True)
class Anatomy:
    # cranium and face masses (centre, radii)
    skull_center: Vec = (0.0, 0.028, -0.018)
    skull_radii: Vec = (0.077, 0.086, 0.098)
    face_center: Vec = (0.0, -0.018, 0.012)
    face_radii: Vec = (0.062, 0.058, 0.068)
    muzzle_center: Vec = (0.0, -0.05, 0.058)
    muzzle_radii: Vec = (0.034, 0.03, 0.028)
    cheek_center: Vec = (0.045, -0.01, 0.04)  # cheekbone, mirrored to -x
    cheek_radii: Vec = (0.02, 0.014, 0.025)
    lower_cheek_center: Vec = (0.04, -0.045, 0.02)
    lower_cheek_radii: Vec = (0.018, 0.02, 0.028)
    # brow ridge: from the glabella (midline) to the lateral end (mirrored)
    glabella: Vec = (0.0, 0.024, 0.078)
    brow_lateral: Vec = (0.048, 0.026, 0.064)
    brow_radius: float = 0.008
    # eyes: eyeball centre (left eye at +x), radius, opening half sizes, lid thickness
    eye_center: Vec = (0.0315, 0.004, 0.06)
    eye_radius: float = 0.0118
    eye_open_width: float = 0.9  # rad, half width of the opening seen from the eye centre
    eye_open_height: float = 0.46  # rad, half height
    eye_tilt: float = 0.07  # rad; outer corner higher
    lid_thickness: float = 0.0048
    # nose
    nose_root: Vec = (0.0, 0.012, 0.077)
    nose_tip: Vec = (0.0, -0.024, 0.1)
    nose_tip_radius: float = 0.0088
    nose_bridge_radius: float = 0.0062
    ala: Vec = (0.0118, -0.029, 0.0845)  # nostril wing, mirrored
    ala_radius: float = 0.0075
    subnasale: Vec = (0.0, -0.036, 0.09)
    # mouth: slit centre height, half width, front depth; lips (centre, radii)
    mouth_y: float = -0.053
    mouth_half_width: float = 0.0235
    mouth_z: float = 0.092  # front of the lips on the midline
    mouth_depth: float = 0.026  # how far the slit goes into the face
    mouth_arch: float = 0.013  # how much the slit recedes at the corners
    slit_half_height: float = 0.002
    upper_lip_center: Vec = (0.0, -0.0475, 0.0825)
    upper_lip_radii: Vec = (0.025, 0.0075, 0.0085)
    lower_lip_center: Vec = (0.0, -0.0595, 0.0805)
    lower_lip_radii: Vec = (0.023, 0.0082, 0.009)
    # chin and mandible (jaw angle and condyle mirrored)
    chin_center: Vec = (0.0, -0.078, 0.056)
    chin_radii: Vec = (0.022, 0.019, 0.02)
    jaw_front: Vec = (0.012, -0.083, 0.05)
    jaw_angle: Vec = (0.048, -0.066, -0.006)
    condyle: Vec = (0.055, -0.018, -0.006)
    jaw_radius: float = 0.013
    # ears: front edge of the pinna where it meets the head (mirrored), half sizes, angles
    ear_attach: Vec = (0.069, -0.004, -0.006)
    ear_half_height: float = 0.031
    ear_half_width: float = 0.018
    ear_half_thickness: float = 0.0046
    ear_flare: float = 0.45  # rad, back edge away from the head
    ear_tilt: float = 0.2  # rad, top tilted backwards
    # neck and shoulders stub
    neck_center_z: float = -0.022
    neck_radii: tuple[float, float] = (0.05, 0.055)  # x, z
    shoulder_center: Vec = (0.0, -0.215, -0.025)
    shoulder_radii: Vec = (0.125, 0.05, 0.07)
    bottom_y: float = -0.205
    # joints
    neck_joint: Vec = (0.0, -0.045, -0.022)  # top of the neck (atlas)
    global_joint: Vec = (0.0, -0.175, -0.022)  # base of the neck
    # appearance
    skin: Vec = (0.80, 0.62, 0.52)
    lip: Vec = (0.70, 0.38, 0.38)
    hair: Vec = (0.16, 0.11, 0.08)
    brow_color: Vec = (0.18, 0.12, 0.09)
    iris: Vec = (0.30, 0.20, 0.12)
    hairline_y: float = 0.068  # height of the hairline on the forehead
    hair_nape_y: float = -0.03  # height of the hairline at the back
    bald: float = 0.0  # 0 = full hair cap, 1 = none


def mirror(v: Vec) -> np.ndarray:
    """The anchor on the subject's right (-x side)."""
    return np.array([-v[0], v[1], v[2]])


# identity variation: (group of fields, relative std) applied as a common scale
_SHAPE_GROUPS = (
    (("skull_radii",), 0.045),
    (("face_radii", "muzzle_radii"), 0.05),
    (("cheek_radii", "lower_cheek_radii"), 0.12),
    (("chin_radii",), 0.15),
    (("nose_tip_radius", "ala_radius"), 0.12),
    (("upper_lip_radii", "lower_lip_radii"), 0.1),
    (("ear_half_height", "ear_half_width"), 0.1),
    (("neck_radii",), 0.08),
    (("brow_radius",), 0.15),
    (("eye_open_width", "eye_open_height"), 0.07),
)

_SKIN_TONES = np.array([
    (0.80, 0.62, 0.52), (0.93, 0.76, 0.66), (0.62, 0.44, 0.33), (0.42, 0.28, 0.20),
    (0.86, 0.68, 0.55), (0.72, 0.53, 0.40), (0.30, 0.20, 0.15), (0.95, 0.80, 0.72),
    (0.68, 0.50, 0.42), (0.55, 0.38, 0.28),
])
_HAIR_COLORS = np.array([
    (0.16, 0.11, 0.08), (0.05, 0.04, 0.04), (0.55, 0.40, 0.22), (0.62, 0.28, 0.12),
    (0.85, 0.74, 0.52), (0.55, 0.55, 0.56), (0.32, 0.20, 0.12), (0.10, 0.07, 0.06),
    (0.75, 0.60, 0.38), (0.40, 0.26, 0.16),
])
_IRIS_COLORS = np.array([
    (0.30, 0.20, 0.12), (0.25, 0.40, 0.60), (0.30, 0.45, 0.30), (0.15, 0.10, 0.07),
    (0.45, 0.50, 0.55), (0.40, 0.30, 0.15),
])


def _scaled(value, s: float):
    return tuple(float(x) * s for x in value) if isinstance(value, tuple) else float(value) * s


def anatomy_for(k: int) -> Anatomy:
    """Deterministic anatomy of subject k (k = 0 is the default head)."""
    base = Anatomy()
    if k == 0:
        return base
    rng = np.random.default_rng([20220, int(k)])
    changes: dict = {}
    for names, std in _SHAPE_GROUPS:
        s = float(np.clip(1.0 + std * rng.standard_normal(), 1 - 2.5 * std, 1 + 2.5 * std))
        for name in names:
            changes[name] = _scaled(getattr(base, name), s)
    # proportions that move anchors: face length, nose length/projection, jaw width, eye spacing
    face_len = float(np.clip(1 + 0.06 * rng.standard_normal(), 0.88, 1.12))
    nose_proj = float(np.clip(0.010 * rng.standard_normal(), -0.012, 0.012))
    nose_len = float(np.clip(0.004 * rng.standard_normal(), -0.007, 0.007))
    jaw_w = float(np.clip(1 + 0.08 * rng.standard_normal(), 0.85, 1.15))
    eye_dx = float(np.clip(0.0018 * rng.standard_normal(), -0.003, 0.003))
    mouth_w = float(np.clip(1 + 0.08 * rng.standard_normal(), 0.85, 1.15))
    ear_out = float(np.clip(0.2 * rng.standard_normal(), -0.15, 0.35))

    def lower(v: Vec, dz: float = 0.0) -> Vec:
        # lower-face anchors scale in y about the eye line
        return (v[0], base.eye_center[1] + (v[1] - base.eye_center[1]) * face_len, v[2] + dz)

    for name in ("chin_center", "jaw_front", "jaw_angle", "lower_lip_center", "upper_lip_center",
                 "muzzle_center", "lower_cheek_center", "subnasale", "ala"):
        changes[name] = lower(getattr(base, name))
    changes["mouth_y"] = base.eye_center[1] + (base.mouth_y - base.eye_center[1]) * face_len
    changes["jaw_front"] = (base.jaw_front[0] * jaw_w,) + changes["jaw_front"][1:]
    changes["jaw_angle"] = (base.jaw_angle[0] * jaw_w,) + changes["jaw_angle"][1:]
    tip = lower(base.nose_tip)
    changes["nose_tip"] = (0.0, tip[1] - nose_len, tip[2] + nose_proj)
    changes["ala"] = changes["ala"][:2] + (changes["ala"][2] + 0.4 * nose_proj,)
    changes["eye_center"] = (base.eye_center[0] + eye_dx,) + base.eye_center[1:]
    # the ears sit on the side of the skull, wherever its width puts it
    skull_scale = changes["skull_radii"][0] / base.skull_radii[0]
    changes["ear_attach"] = (base.ear_attach[0] * skull_scale,) + base.ear_attach[1:]
    changes["mouth_half_width"] = hw = base.mouth_half_width * mouth_w
    # the lips always span the slit (their ends would otherwise leave it cutting into the cheeks)
    for name, extra in (("upper_lip_radii", 0.0015), ("lower_lip_radii", -0.0005)):
        changes[name] = (hw + extra,) + changes[name][1:]
    # keep a philtrum: the upper lip's top stays at least 6 mm below the nose
    uc, ur = changes["upper_lip_center"], changes["upper_lip_radii"]
    top = min(uc[1] + ur[1], changes["subnasale"][1] - 0.006)
    changes["upper_lip_radii"] = (ur[0], top - uc[1], ur[2])
    changes["ear_flare"] = base.ear_flare + ear_out
    # appearance: palettes walked in a k-dependent order so consecutive subjects differ
    changes["skin"] = tuple(_SKIN_TONES[k % len(_SKIN_TONES)] * rng.uniform(0.96, 1.04))
    changes["hair"] = tuple(_HAIR_COLORS[(3 * k) % len(_HAIR_COLORS)])
    changes["iris"] = tuple(_IRIS_COLORS[(5 * k) % len(_IRIS_COLORS)])
    skin = np.array(changes["skin"])
    changes["lip"] = tuple(np.clip(skin * np.array([0.9, 0.6, 0.65]) + rng.uniform(-0.03, 0.03), 0, 1))
    hair = np.array(changes["hair"])
    changes["brow_color"] = tuple(np.clip(0.7 * hair + 0.3 * skin * 0.4, 0, 1))
    changes["hairline_y"] = float(base.hairline_y + rng.uniform(-0.012, 0.02))
    changes["hair_nape_y"] = float(base.hair_nape_y + rng.uniform(-0.02, 0.02))
    changes["bald"] = float(rng.choice([0.0, 0.0, 0.0, 0.0, 0.5, 1.0]))
    names = {f.name for f in fields(Anatomy)}
    assert set(changes) <= names
    return replace(base, **changes)
