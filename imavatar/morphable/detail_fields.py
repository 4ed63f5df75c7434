"""Geometry a real subject has and its morphable head lacks, as heights along the rest normal.

Three layers, each a height field h(p) in metres over rest-pose points p [N, 3]:
  - identity: smooth bumps of 2-4.5 mm (nose tip and bridge, cheekbones, chin, brow ridge),
    the few millimetres by which a person differs from the best-fitting FLAME;
  - relief: folds and wrinkles 0.4-1.3 mm deep (forehead lines, frown lines, nasolabial
    folds, crow's feet, the chin crease, neck creases), never stacked deeper than one fold;
  - hair: a smooth cap 8-14 mm thick at the crown, thinning to nothing at the hairline and
    around the ears.
Anchors come from the head's own 68 rest-pose landmarks, so any FLAME-structured head gets
detail in the right places; amplitudes are drawn from a generator seeded by the subject.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .builtin.regions import falloff, smoothstep

MM = 1e-3  # heights are drawn in millimetres, fields are in metres
IDENTITY_MM = {"nose": (2.0, 4.0), "bridge": (0.5, 2.5), "cheekbones": (2.0, 3.5), "chin": (2.5, 4.5),
               "brow_ridge": (1.0, 3.0)}  # |amplitude| ranges
RELIEF_MM = {"forehead": (0.6, 1.1), "frown": (0.5, 1.0), "nasolabial": (0.8, 1.3), "crows_feet": (0.4, 0.8),
             "chin_crease": (0.6, 1.0), "neck": (0.5, 0.9)}  # fold depths
HAIR_MM = (8.0, 14.0)  # cap thickness at the crown
FOLD_WIDTH = 0.0018  # Gaussian sigma of a fold's profile (m): resolved by ~1.7 mm edges
HAIR_PALETTE = np.array([(0.16, 0.11, 0.08), (0.05, 0.04, 0.04), (0.55, 0.40, 0.22), (0.62, 0.28, 0.12),
                         (0.32, 0.20, 0.12), (0.10, 0.07, 0.06)])


@dataclass(frozen=True)
class Face:
    """Rest-pose anchors from the landmarks (metres)."""

    lmk: np.ndarray  # [68, 3]
    eye_y: float  # height of the eye line
    span: float  # distance between the outer eye corners (sets every size below)
    ears: np.ndarray  # [2, 3] outermost skin point of each ear (+x first)

    def at(self, i: int, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> np.ndarray:
        """Landmark i moved by (dx, dy, dz) x span."""
        return self.lmk[i] + self.span * np.array([dx, dy, dz])


def face_anchors(lmk: np.ndarray, verts: np.ndarray, skin: np.ndarray) -> Face:
    """lmk [68, 3] rest landmarks, verts [V, 3], skin [V] bool (not eyeballs) -> anchors."""
    span = float(np.linalg.norm(lmk[45] - lmk[36]))
    eye_y = float(lmk[36:48, 1].mean())
    # the ears are the skin points furthest out sideways around the eye line (below it: shoulders)
    band = skin & (np.abs(verts[:, 1] - (eye_y - 0.1 * span)) < 0.5 * span)
    ears = [verts[band][np.argmax(side * verts[band, 0])] for side in (1, -1)]
    return Face(lmk=lmk, eye_y=eye_y, span=span, ears=np.stack(ears))


def _amp(rng: np.random.Generator, lo_hi: tuple[float, float], signed: bool = True) -> float:
    a = rng.uniform(*lo_hi) * MM
    return a * rng.choice([-1.0, 1.0]) if signed else a


def identity_height(p: np.ndarray, f: Face, rng: np.random.Generator) -> np.ndarray:
    """Smooth identity bumps, [N] metres (positive = outwards)."""
    s = f.span
    nose = _amp(rng, IDENTITY_MM["nose"]) * falloff(p, f.lmk[30], (0.16 * s, 0.2 * s, 0.2 * s))
    bridge = _amp(rng, IDENTITY_MM["bridge"], signed=False) * falloff(
        p, 0.5 * (f.lmk[27] + f.lmk[30]), (0.1 * s, 0.16 * s, 0.15 * s))
    cheek = _amp(rng, IDENTITY_MM["cheekbones"])
    cheeks = sum(cheek * rng.uniform(0.85, 1.15) * falloff(p, f.at(i, side * 0.07, -0.2, -0.12),
                                                            (0.25 * s, 0.2 * s, 0.25 * s))
                 for i, side in ((45, 1), (36, -1)))
    chin = _amp(rng, IDENTITY_MM["chin"]) * falloff(p, f.at(8, 0.0, 0.12, -0.03), (0.25 * s, 0.2 * s, 0.25 * s))
    # the ridge is a max over bumps along each brow: an even ridge, not a row of lumps; outwards
    # only, since pushing the brow in would drive the upper lid into the eyeball
    brow = 0.0
    for idx in (range(17, 22), range(22, 27)):
        ridge = np.max([falloff(p, f.at(i, 0.0, 0.04, -0.02), (0.12 * s, 0.1 * s, 0.12 * s)) for i in idx], 0)
        brow = brow + _amp(rng, IDENTITY_MM["brow_ridge"], signed=False) * ridge
    return nose + bridge + cheeks + chin + brow


def _segment_distance_xy(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance [N] of points p [N, 3] to the segment a-b, seen from the front (x, y)."""
    d = (b - a)[:2]
    t = np.clip(((p[:, :2] - a[:2]) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p[:, :2] - (a[:2] + t[:, None] * d), axis=1)


def _fold(p: np.ndarray, a: np.ndarray, b: np.ndarray, depth: float) -> np.ndarray:
    return depth * np.exp(-0.5 * (_segment_distance_xy(p, a, b) / FOLD_WIDTH) ** 2)


def relief_height(p: np.ndarray, f: Face, rng: np.random.Generator) -> np.ndarray:
    """Folds and wrinkles, [N] metres (<= 0: folds go in)."""
    s, L = f.span, f.lmk
    d = lambda key: _amp(rng, RELIEF_MM[key], signed=False)  # noqa: E731
    front = lambda z0: smoothstep(z0 - 0.3 * s, z0 - 0.1 * s, p[:, 2])  # noqa: E731  (front-facing side only)
    brow_y, brow_z = float(L[17:27, 1].max()), float(L[17:27, 2].max())
    folds = []
    for k in range(int(rng.integers(3, 5))):  # forehead lines, bowed upwards to the sides
        y = brow_y + s * (0.12 + 0.09 * k + rng.uniform(-0.015, 0.015))
        half = s * rng.uniform(0.25, 0.38)
        mid = np.array([0.0, y, brow_z])
        for side in (1, -1):
            end = mid + np.array([side * half, 0.02 * s, 0.0])
            folds.append(_fold(p, mid, end, d("forehead")) * front(brow_z))
    for side in (1, -1):
        top = np.array([side * 0.06 * s, brow_y - 0.02 * s, brow_z])
        folds.append(_fold(p, top, top + s * np.array([side * 0.01, 0.12, 0.0]), d("frown")) * front(brow_z))
        wing, corner = (35, 54) if side > 0 else (31, 48)
        folds.append(_fold(p, f.at(wing, side * 0.06, 0.02), f.at(corner, side * 0.07, -0.08), d("nasolabial"))
                     * front(float(L[wing, 2])))
        eye = f.at(45 if side > 0 else 36, side * 0.06)
        for angle in np.radians([-25.0, 0.0, 25.0]):
            tip = eye + 0.12 * s * np.array([side * np.cos(angle), np.sin(angle), 0.0])
            folds.append(_fold(p, eye, tip, d("crows_feet")) * (p[:, 2] > L[45, 2] - 0.35 * s))
    chin = f.at(57, 0.0, -0.12)
    folds.append(_fold(p, chin - [0.18 * s, -0.02 * s, 0], chin + [0.18 * s, 0.02 * s, 0], d("chin_crease"))
                 * front(float(L[8, 2])))
    for k in (0.4, 0.58):  # neck creases on its front
        y = float(L[8, 1]) - k * s
        folds.append(_fold(p, np.array([-0.35 * s, y, 0]), np.array([0.35 * s, y, 0]), d("neck"))
                     * smoothstep(float(L[8, 2]) - 0.9 * s, float(L[8, 2]) - 0.6 * s, p[:, 2]))
    return -np.max(folds, 0)  # the deepest fold wins: crossing folds do not add up


def hair_hairline(p: np.ndarray, f: Face, rng: np.random.Generator) -> np.ndarray:
    """Height (y) of the hairline above each point's direction around the vertical axis, [N]."""
    s = f.span
    centre_z = float(f.lmk[36:48, 2].mean()) - 1.0 * s  # the skull's vertical axis
    theta = np.arctan2(p[:, 0], p[:, 2] - centre_z)
    front = float(f.lmk[17:27, 1].max()) + s * rng.uniform(0.42, 0.55)
    side, back = f.eye_y + 0.38 * s, f.eye_y - s * rng.uniform(0.3, 0.42)
    c0, c1, c2 = (front + 2 * side + back) / 4, (front - back) / 2, (front - 2 * side + back) / 4
    return c0 + c1 * np.cos(theta) + c2 * np.cos(2 * theta)


def hair_cover(p: np.ndarray, f: Face, rng: np.random.Generator) -> np.ndarray:
    """Where the hair cap lies, [N] in [0, 1]: 1 from 0.3 span above the hairline, 0 on the ears."""
    s = f.span
    cover = smoothstep(0.0, 0.3 * s, p[:, 1] - hair_hairline(p, f, rng))
    for ear in f.ears:  # hair stays off the pinna and its root
        rho = np.linalg.norm((p - ear) / (s * np.array([0.55, 0.5, 0.5])), axis=1)
        cover = cover * smoothstep(0.75, 1.0, rho)
    return cover


def hair_color(colors: np.ndarray | None, verts: np.ndarray, skin: np.ndarray, f: Face,
               rng: np.random.Generator) -> np.ndarray:
    """[3] the head's own crown colour when it paints hair there, else one from a palette."""
    pick = HAIR_PALETTE[int(rng.integers(len(HAIR_PALETTE)))]
    if colors is None:
        return pick
    crown = colors[np.flatnonzero(skin)[np.argmax(verts[skin, 1])]]
    forehead = colors[np.argmin(np.linalg.norm(verts - f.at(27, 0.0, 0.25), axis=1))]
    return crown if np.abs(crown - forehead).max() > 0.15 else pick
