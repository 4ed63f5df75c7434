"""The 50 expression components of the built-in head.

Each component is a smooth displacement field over an anatomical region (metres
per unit coefficient: 1 is a clear, plausible expression, 3 a strong one). They
are listed strongest first; a final pass makes their surface energy
non-increasing, as in FLAME's PCA ordering. Eyeballs never move with expressions.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..spec import N_EXPR
from .anatomy import Anatomy
from .regions import (
    brow_point, falloff, lid_rotation, lower_lid, lower_side, mouth_center, mouth_corner, upper_lid,
)
from .surface import SKIN, Surface


@dataclass
class Ctx:
    """What the component fields are built from (all [V, ...])."""

    p: np.ndarray  # [V, 3] rest positions
    n: np.ndarray  # [V, 3] unit normals
    a: Anatomy
    lower: np.ndarray  # [V, 1] 1 on the lower lip side of the mouth, 0 above

    def bump(self, center, radii) -> np.ndarray:
        return falloff(self.p, center, radii)[:, None]

    def corner(self, side: int, r: float = 0.018) -> np.ndarray:
        return self.bump(mouth_corner(self.a, side), (r, r, 1.2 * r))

    def brow(self, side: int, t: float, r=(0.014, 0.014, 0.02)) -> np.ndarray:
        return self.bump(brow_point(self.a, side, t), r)


def _v(x: float, y: float, z: float) -> np.ndarray:
    return np.array([x, y, z]) * 1e-3  # millimetres -> metres


def _sides(fn, which=(1, -1)):
    """Sum a per-side field over both sides (or one)."""
    return lambda c: sum(fn(c, s) for s in which)


# --- per-side building blocks (s = +1 left, -1 right) -----------------------------
def _smile(c: Ctx, s: int) -> np.ndarray:
    cheek = c.bump((s * 0.036, c.a.mouth_y + 0.02, c.a.mouth_z - 0.025), (0.018, 0.016, 0.02))
    return c.corner(s, 0.02) * _v(2.5 * s, 3.5, -2.5) + cheek * _v(0.5 * s, 1.5, 0.5)


def _frown(c: Ctx, s: int) -> np.ndarray:
    chin_side = c.bump((s * 0.02, c.a.mouth_y - 0.014, c.a.mouth_z - 0.012), (0.014, 0.012, 0.02))
    return c.corner(s, 0.018) * _v(0.3 * s, -3.0, -0.4) + chin_side * _v(0, -0.8, 0.3)


def _stretch(c: Ctx, s: int) -> np.ndarray:
    return c.corner(s, 0.02) * _v(4.0 * s, -0.4, -1.5)


def _brow_raise(c: Ctx, s: int) -> np.ndarray:
    band = sum(c.brow(s, t) for t in (0.1, 0.5, 0.9)) / 1.6
    forehead = c.bump((s * 0.03, c.a.glabella[1] + 0.025, c.a.glabella[2] - 0.005), (0.03, 0.025, 0.03))
    return np.clip(band, 0, 1) * _v(0, 4.0, 0.4) + forehead * _v(0, 1.5, 0)


def _inner_brow(c: Ctx, s: int) -> np.ndarray:
    return c.brow(s, 0.1, (0.013, 0.013, 0.02)) * _v(0, 3.0, 0.3)


def _outer_brow(c: Ctx, s: int) -> np.ndarray:
    return c.brow(s, 0.95, (0.015, 0.013, 0.02)) * _v(0, 3.0, 0)


def _furrow(c: Ctx, s: int) -> np.ndarray:
    return c.brow(s, 0.15, (0.016, 0.013, 0.02)) * _v(-2.0 * s, -2.5, 0.8)


def _close(c: Ctx, s: int, up: float = 0.17, down: float = 0.05) -> np.ndarray:
    rot = lid_rotation(c.p, c.a, s)
    return up * upper_lid(c.p, c.a, s)[:, None] * rot - down * lower_lid(c.p, c.a, s)[:, None] * rot


def _squint(c: Ctx, s: int) -> np.ndarray:
    cheek = c.bump((s * c.a.cheek_center[0], c.a.cheek_center[1], c.a.cheek_center[2] + 0.015), (0.022, 0.016, 0.02))
    return _close(c, s, 0.0, 0.12) + cheek * _v(0, 2.0, 0.5)


def _puff(c: Ctx, s: int) -> np.ndarray:
    region = c.bump((s * 0.042, c.a.mouth_y + 0.005, c.a.mouth_z - 0.04), (0.022, 0.025, 0.026))
    return 4e-3 * region * c.n


def _suck(c: Ctx, s: int) -> np.ndarray:
    region = c.bump((s * 0.046, c.a.mouth_y - 0.004, c.a.mouth_z - 0.05), (0.016, 0.02, 0.02))
    return -3e-3 * region * c.n


def _sneer(c: Ctx, s: int) -> np.ndarray:
    ala = c.bump(np.asarray(c.a.ala) * (s, 1, 1) + (0, 0.002, 0), (0.012, 0.014, 0.014))
    lip_side = c.bump((s * 0.012, c.a.mouth_y + 0.006, c.a.mouth_z - 0.004), (0.013, 0.01, 0.02))
    return ala * _v(0.3 * s, 2.0, 0.3) + lip_side * (1 - c.lower) * _v(0, 2.0, 0.5)


def _upper_raise(c: Ctx, s: int) -> np.ndarray:
    region = c.bump((s * 0.01, c.a.mouth_y + 0.004, c.a.mouth_z - 0.004), (0.016, 0.014, 0.025))
    return region * (1 - c.lower) * _v(0, 2.5, 0.6)


def _dimple(c: Ctx, s: int) -> np.ndarray:
    return c.corner(s, 0.012) * _v(-0.6 * s, 0.2, -2.5)


def _flare(c: Ctx, s: int) -> np.ndarray:
    ala = c.bump(np.asarray(c.a.ala) * (s, 1, 1), (0.015, 0.013, 0.015))
    return 1.6e-3 * ala * c.n


def _masseter(c: Ctx, s: int) -> np.ndarray:
    region = c.bump((s * (c.a.jaw_angle[0] + 0.012), c.a.jaw_angle[1] + 0.025, c.a.jaw_angle[2] + 0.01),
                    (0.016, 0.022, 0.02))
    return 1.8e-3 * region * c.n


# --- whole-mouth fields ---------------------------------------------------------
def _open_lips(c: Ctx) -> np.ndarray:
    mouth = c.bump(mouth_center(c.a), (c.a.mouth_half_width + 0.006, 0.022, 0.03))
    return mouth * ((1 - c.lower) * _v(0, 3.0, 0.2) + c.lower * _v(0, -4.5, 0.6))


def _pucker(c: Ctx) -> np.ndarray:
    m = c.bump(mouth_center(c.a), (c.a.mouth_half_width + 0.012, 0.024, 0.032))
    inward = np.stack([-0.18 * c.p[:, 0], -0.1 * (c.p[:, 1] - c.a.mouth_y), np.full(len(c.p), 4e-3)], -1)
    return m * inward


def _funnel(c: Ctx) -> np.ndarray:
    m = c.bump(mouth_center(c.a), (c.a.mouth_half_width + 0.008, 0.022, 0.03))
    return m * (_v(0, 0, 2.5) + (1 - c.lower) * _v(0, 1.5, 0.5) + c.lower * _v(0, -1.8, 0.5))


def _press(c: Ctx) -> np.ndarray:
    m = c.bump(mouth_center(c.a), (c.a.mouth_half_width + 0.004, 0.016, 0.03))
    return m * ((1 - c.lower) * _v(0, -1.2, -0.3) + c.lower * _v(0, 1.2, -0.3))


def _lower_depress(c: Ctx) -> np.ndarray:
    region = c.bump((0.0, c.a.mouth_y - 0.008, c.a.mouth_z - 0.006), (0.022, 0.016, 0.03))
    return region * c.lower * _v(0, -2.5, 1.0)


def _mouth_shift(c: Ctx) -> np.ndarray:
    return c.bump(mouth_center(c.a), (c.a.mouth_half_width + 0.014, 0.026, 0.034)) * _v(3.0, 0, 0)


def _chin_raise(c: Ctx) -> np.ndarray:
    chin = c.bump((0.0, c.a.chin_center[1] + 0.004, c.a.chin_center[2] + 0.012), (0.02, 0.018, 0.02))
    lip = c.bump((0.0, c.a.mouth_y - 0.008, c.a.mouth_z - 0.005), (0.02, 0.012, 0.025)) * c.lower
    return chin * _v(0, 2.0, 0.8) + lip * _v(0, 1.2, 1.2)


def _upper_curl(c: Ctx) -> np.ndarray:
    region = c.bump((0.0, c.a.mouth_y + 0.005, c.a.mouth_z - 0.002), (0.02, 0.01, 0.02))
    return region * (1 - c.lower) * _v(0, 1.0, 1.8)


def _lower_roll(c: Ctx) -> np.ndarray:
    region = c.bump((0.0, c.a.mouth_y - 0.006, c.a.mouth_z - 0.002), (0.02, 0.01, 0.02))
    return region * c.lower * _v(0, -1.0, 1.8)


def _tighten(c: Ctx) -> np.ndarray:
    return sum(c.corner(s, 0.014) * _v(-1.5 * s, 0, 0.5) for s in (1, -1))


def _nose_tip_up(c: Ctx) -> np.ndarray:
    return c.bump(c.a.nose_tip, (0.02, 0.02, 0.02)) * _v(0, 2.0, -0.5)


def _forehead(c: Ctx) -> np.ndarray:
    return c.bump((0.0, c.a.glabella[1] + 0.03, c.a.glabella[2] - 0.004), (0.05, 0.025, 0.03)) * _v(0, 1.8, 0)


def _chin_dimple(c: Ctx) -> np.ndarray:
    return c.bump((0.0, c.a.chin_center[1], c.a.chin_center[2] + 0.018), (0.012, 0.012, 0.012)) * _v(0, 0.8, -1.6)


def _neck_tense(c: Ctx) -> np.ndarray:
    region = c.bump((0.0, c.a.chin_center[1] - 0.035, c.a.neck_center_z + 0.04), (0.045, 0.03, 0.03))
    return region * _v(0, 0.6, -1.2)


def _eyes_wide(c: Ctx) -> np.ndarray:
    return sum(-0.08 * upper_lid(c.p, c.a, s)[:, None] * lid_rotation(c.p, c.a, s) for s in (1, -1))


def _lower_lid_up(c: Ctx) -> np.ndarray:
    return sum(-0.1 * lower_lid(c.p, c.a, s)[:, None] * lid_rotation(c.p, c.a, s) for s in (1, -1))


L, R = (1,), (-1,)
# (name, field) strongest first (surface energy of subject 0); left = subject's left (+x)
COMPONENTS: tuple[tuple[str, Callable[[Ctx], np.ndarray]], ...] = (
    ("smile", _sides(_smile)),
    ("pucker", _pucker),
    ("lips apart", _open_lips),
    ("lip stretch", _sides(_stretch)),
    ("smile left", _sides(_smile, L)),
    ("smile right", _sides(_smile, R)),
    ("mouth left", _mouth_shift),
    ("lip funnel", _funnel),
    ("cheek puff", _sides(_puff)),
    ("lip stretch left", _sides(_stretch, L)),
    ("lip stretch right", _sides(_stretch, R)),
    ("eyes close", _sides(_close)),
    ("frown", _sides(_frown)),
    ("brow raise", _sides(_brow_raise)),
    ("cheek puff left", _sides(_puff, L)),
    ("cheek puff right", _sides(_puff, R)),
    ("wink left", _sides(_close, L)),
    ("wink right", _sides(_close, R)),
    ("frown left", _sides(_frown, L)),
    ("frown right", _sides(_frown, R)),
    ("cheek squint", _sides(_squint)),
    ("cheek suck", _sides(_suck)),
    ("brow raise left", _sides(_brow_raise, L)),
    ("brow raise right", _sides(_brow_raise, R)),
    ("upper lip raise", _sides(_upper_raise)),
    ("brow furrow", _sides(_furrow)),
    ("forehead raise", _forehead),
    ("lower lids raise", _lower_lid_up),
    ("lower lip depress", _lower_depress),
    ("dimpler", _sides(_dimple)),
    ("inner brow raise", _sides(_inner_brow)),
    ("eyes wide", _eyes_wide),
    ("nose wrinkle", _sides(_sneer)),
    ("upper lip raise left", _sides(_upper_raise, L)),
    ("upper lip raise right", _sides(_upper_raise, R)),
    ("lip corner tighten", _tighten),
    ("lip press", _press),
    ("dimple left", _sides(_dimple, L)),
    ("dimple right", _sides(_dimple, R)),
    ("outer brow raise", _sides(_outer_brow)),
    ("upper lip curl", _upper_curl),
    ("sneer left", _sides(_sneer, L)),
    ("sneer right", _sides(_sneer, R)),
    ("lower lip roll", _lower_roll),
    ("chin raise", _chin_raise),
    ("jaw clench", _sides(_masseter)),
    ("neck tense", _neck_tense),
    ("chin dimple", _chin_dimple),
    ("nose tip up", _nose_tip_up),
    ("nostril flare", _sides(_flare)),
)
assert len(COMPONENTS) == N_EXPR
EXPRESSION_NAMES = tuple(name for name, _ in COMPONENTS)


def vertex_areas(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """A third of the area of the faces around each vertex, [V]."""
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
    out = np.zeros(len(verts))
    for k in range(3):
        np.add.at(out, faces[:, k], area / 3)
    return out


def energies(dirs: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """Surface energy sqrt(sum_v area_v |d_v|^2) of each component of dirs [V, K, 3] -> [K]."""
    return np.sqrt(np.einsum("v,vkd,vkd->k", areas, dirs, dirs))


def expression_dirs(s: Surface, a: Anatomy, normals: np.ndarray) -> np.ndarray:
    """[V, 50, 3] expression blendshapes; eyeball rows are zero."""
    ctx = Ctx(s.verts, normals, a, lower_side(s.verts, a)[:, None])
    skin = (s.part == SKIN)[:, None]
    dirs = np.stack([field(ctx) * skin for _, field in COMPONENTS], 1)  # [V, 50, 3]
    # the list is ordered for subject 0; other proportions may swap neighbours slightly,
    # so scale any component down to the energy of the one before it
    e = energies(dirs, vertex_areas(s.verts, s.faces))
    for k in range(1, N_EXPR):
        if e[k] > e[k - 1]:
            dirs[:, k] *= e[k - 1] / e[k]
            e[k] = e[k - 1]
    return dirs
