"""Skinning weights, joint regressor and pose correctives of the built-in head."""
from __future__ import annotations

import numpy as np

from ..spec import JOINT_NAMES, N_JOINTS, N_POSE_FEATURES
from .anatomy import Anatomy
from .regions import falloff, head_share, jaw_region, lid_rotation, lower_side, smoothstep, upper_lid
from .sdf import norm
from .skin import eye_frame
from .surface import EYE_L, EYE_R, SKIN, Surface

GLOBAL, NECK, JAW, EYE_L_J, EYE_R_J = (JOINT_NAMES.index(n) for n in ("global", "neck", "jaw", "eye_l", "eye_r"))


def skinning_weights(s: Surface, a: Anatomy) -> np.ndarray:
    """[V, 5]: lower neck to global, head to neck, jaw region to jaw, eyeballs to their eyes."""
    p = s.verts
    head = head_share(p, a)
    jaw = lower_side(p, a) * jaw_region(p, a)
    w = np.zeros((len(p), N_JOINTS))
    w[:, GLOBAL] = 1 - head
    w[:, NECK] = head * (1 - jaw)
    w[:, JAW] = head * jaw
    for part, joint in ((EYE_L, EYE_L_J), (EYE_R, EYE_R_J)):
        w[s.part == part] = np.eye(N_JOINTS)[joint]
    return w


def regressor_row(verts: np.ndarray, members: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Non-negative weights [V] on `members`, summing to 1, whose average is `target`.

    The smallest change from uniform weights that reproduces the target (a small
    equality-constrained least-squares problem); members that would go negative are
    dropped and the rest re-solved. Should the target lie outside the members' hull,
    the last weights are clipped and renormalised (the joint then lands near it).
    """
    idx = np.flatnonzero(members)
    b = np.append(np.asarray(target, dtype=float), 1.0)
    for _ in range(30):
        M = np.vstack([verts[idx].T, np.ones(len(idx))])  # [4, n]
        w0 = np.full(len(idx), 1.0 / len(idx))
        lam = np.linalg.lstsq(M @ M.T, b - M @ w0, rcond=None)[0]
        w = w0 + M.T @ lam
        if (w >= 0).all() or (w > 0).sum() < 8:
            break
        idx, w = idx[w > 0], w[w > 0]
    w = np.clip(w, 0.0, None)
    row = np.zeros(len(verts))
    row[idx] = w / w.sum()
    return row


def joint_regressor(s: Surface, a: Anatomy) -> np.ndarray:
    """[5, V]: each joint an average of a vertex ring around it, exact at the rest pose."""
    p, skin = s.verts, s.part == SKIN
    neck_z = a.neck_center_z
    rows = np.zeros((N_JOINTS, len(p)))
    # global: the ring around the neck base; neck: the upper neck ring and the head around it
    g = np.asarray(a.global_joint)
    base_ring = skin & (np.abs(p[:, 1] - g[1]) < 0.008) & (np.abs(p[:, 2] - neck_z) < 0.09)
    rows[GLOBAL] = regressor_row(p, base_ring, g)
    n = np.asarray(a.neck_joint)
    around = skin & (norm(p - n) < 0.085) & (p[:, 2] < n[2] + 0.06)
    rows[NECK] = regressor_row(p, around, n)
    # jaw: the skin nearest to each condyle (in front of the ears), both sides
    tmj = np.zeros(len(p), dtype=bool)
    for side in (1, -1):
        d = np.where(skin, norm(p - np.asarray(a.condyle) * (side, 1, 1)), np.inf)
        tmj[np.argsort(d)[:40]] = True
    rows[JAW] = regressor_row(p, tmj, np.array([0.0, a.condyle[1], a.condyle[2]]))
    for part, joint, side in ((EYE_L, EYE_L_J, 1), (EYE_R, EYE_R_J, -1)):
        rows[joint] = regressor_row(p, s.part == part, eye_frame(a, side)[0])
    return rows


def _feature(joint: int, r: int, c: int) -> int:
    """Index of entry (r, c) of (R_joint - I) in the 36 pose features (joints 1..4)."""
    return 9 * (joint - 1) + 3 * r + c


def pose_correctives(s: Surface, a: Anatomy, normals: np.ndarray) -> np.ndarray:
    """[V, 36, 3] small correctives in FLAME's convention (per unit of (R - I) entries).

    - turning the neck (either way) bulges the neck's sides (feature (0, 0) = cos - 1);
    - nodding forward bunches the skin under the chin, tilting back stretches it;
    - opening the jaw hollows the cheeks slightly and keeps the skin under the chin full;
    - looking down or up makes the upper lids follow the eye.
    """
    p = s.verts
    dirs = np.zeros((len(p), N_POSE_FEATURES, 3))
    skin = (s.part == SKIN)[:, None]
    nz = a.neck_center_z
    mid_neck = 0.5 * (a.global_joint[1] + a.neck_joint[1]) - 0.015
    neck_sides = np.clip(1 - ((p[:, 1] - mid_neck) / 0.045) ** 2, 0, None) ** 3  # a band around the neck
    neck_sides *= smoothstep(0.01, 0.04, np.abs(p[:, 0])) * smoothstep(0.08, 0.06, np.abs(p[:, 2] - nz))
    dirs[:, _feature(NECK, 0, 0)] = -0.015 * neck_sides[:, None] * normals  # (cos - 1) < 0 -> outwards
    chin_under = falloff(p, (0.0, a.chin_center[1] - a.chin_radii[1] - 0.01, a.chin_center[2] - 0.035),
                         (0.045, 0.025, 0.04))
    dirs[:, _feature(NECK, 2, 1)] = 0.006 * chin_under[:, None] * normals  # sin(pitch)
    # opening the jaw folds the skin between chin and throat: keep it full
    throat = falloff(p, (0.0, a.chin_center[1] - a.chin_radii[1] - 0.012, a.chin_center[2] - 0.03), (0.05, 0.03, 0.045))
    dirs[:, _feature(JAW, 2, 1)] += 0.008 * throat[:, None] * normals
    for side in (1, -1):
        cheek = falloff(p, (side * (a.lower_cheek_center[0] + 0.008), a.mouth_y + 0.008, a.lower_cheek_center[2] + 0.015),
                        (0.02, 0.025, 0.03))
        dirs[:, _feature(JAW, 2, 1)] += -0.004 * cheek[:, None] * normals
        eye_joint = EYE_L_J if side > 0 else EYE_R_J
        dirs[:, _feature(eye_joint, 2, 1)] = 0.6 * upper_lid(p, a, side)[:, None] * lid_rotation(p, a, side)
    return dirs * skin[:, :, None]
