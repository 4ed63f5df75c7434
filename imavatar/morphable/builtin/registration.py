"""Registration: subject 0's mesh carried onto subject k, so every subject has the same vertices.

Subject k's anatomy anchors (part centres, the ends of every part's radii, eye and
mouth corners, ears) correspond to subject 0's one to one. A smooth interpolating
warp of their displacements (a 3D polyharmonic spline, kernel |r|, plus an affine
part) moves subject 0's skin vertices near subject k's skin; Newton steps along
the gradient of subject k's sdf put them on its zero level set, and a tangential
relaxation that keeps each vertex where the warped reference put it relative to its
neighbours evens out what the projection squeezed. The eyeballs are subject k's own
spheres, whose topology never changes.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .anatomy import Anatomy, anatomy_for, mirror
from .mesh import project_to_surface, relax, vertex_adjacency
from .regions import mouth_corner
from .sdf import norm, value_and_gradient
from .skin import HeadShape, ear_frame, eye_frame
from .surface import SKIN, Surface, subject_surface, with_eyeballs

# anatomy points (paired ones given on the left, +x, and mirrored)
_POINTS = ("skull_center", "face_center", "muzzle_center", "glabella", "nose_root", "nose_tip", "subnasale",
           "upper_lip_center", "lower_lip_center", "chin_center", "shoulder_center", "neck_joint", "global_joint")
_PAIRED_POINTS = ("cheek_center", "lower_cheek_center", "brow_lateral", "ala", "jaw_front", "jaw_angle", "condyle")
# parts whose radii vary: the ends of their three half axes follow the surface
_ELLIPSOIDS = (("skull_center", "skull_radii"), ("face_center", "face_radii"), ("muzzle_center", "muzzle_radii"),
               ("chin_center", "chin_radii"), ("upper_lip_center", "upper_lip_radii"),
               ("lower_lip_center", "lower_lip_radii"), ("shoulder_center", "shoulder_radii"))
_PAIRED_ELLIPSOIDS = (("cheek_center", "cheek_radii"), ("lower_cheek_center", "lower_cheek_radii"))


def anatomy_anchors(a: Anatomy) -> np.ndarray:
    """[M, 3] points that mean the same place on every subject (metres), in a fixed order."""
    pts = [np.asarray(getattr(a, n), float) for n in _POINTS]
    for n in _PAIRED_POINTS:
        pts += [np.asarray(getattr(a, n), float), mirror(getattr(a, n))]
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    for c, r in _ELLIPSOIDS:
        pts += list(np.asarray(getattr(a, c)) + axes * np.asarray(getattr(a, r)))
    # the skull's surface all round (behind the ears and over the scalp nothing else is anchored)
    dirs = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)])
    pts += list(np.asarray(a.skull_center) + np.asarray(a.skull_radii) * dirs / norm(dirs)[:, None])
    for c, r in _PAIRED_ELLIPSOIDS:
        ends = np.asarray(getattr(a, c)) + axes * np.asarray(getattr(a, r))
        pts += list(ends) + [mirror(e) for e in ends]
    for side in (1, -1):
        c, R = eye_frame(a, side)
        reach = a.eye_radius + a.lid_thickness
        for az, el in ((a.eye_open_width, 0.0), (-a.eye_open_width, 0.0), (0.0, a.eye_open_height),
                       (0.0, -a.eye_open_height), (0.0, 0.0)):  # lid corners and margins, seen from the eye
            pts.append(c + reach * (R @ np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])))
        c, R = ear_frame(a, side)  # the pinna: its rim in its plane and both of its faces
        for u, v in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (0.7, -0.7), (-0.7, -0.7)):
            rim = c + u * a.ear_half_height * R[:, 1] + v * a.ear_half_width * R[:, 2]
            pts += [rim + a.ear_half_thickness * R[:, 0], rim - a.ear_half_thickness * R[:, 0]]
        pts.append(mouth_corner(a, side))
    pts += [np.array([0.0, a.mouth_y, a.mouth_z]), np.array([0.0, a.mouth_y, a.mouth_z - a.mouth_depth])]
    return np.array(pts)


@dataclass(frozen=True)
class Warp:
    """x -> x + sum_i w_i |x - c_i| + [1, x] @ affine: interpolates displacements at the centres c."""

    centers: np.ndarray  # [M, 3]
    weights: np.ndarray  # [M, 3]
    affine: np.ndarray  # [4, 3]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """x [N, 3] -> [N, 3]."""
        K = norm(x[:, None, :] - self.centers[None])  # [N, M]
        return x + K @ self.weights + np.concatenate([np.ones((len(x), 1)), x], 1) @ self.affine


def fit_warp(src: np.ndarray, dst: np.ndarray, smoothing: float = 1e-6) -> Warp:
    """The polyharmonic spline (kernel |r|) taking src [M, 3] to dst [M, 3].

    Solves [[K + s I, P], [P^T, 0]] [w; a] = [dst - src; 0] with P = [1, src]: the
    smoothest such warp that is exactly affine when the displacements are.
    """
    M = len(src)
    K = norm(src[:, None, :] - src[None]) + smoothing * np.eye(M)
    P = np.concatenate([np.ones((M, 1)), src], 1)
    A = np.block([[K, P], [P.T, np.zeros((4, 4))]])
    rhs = np.concatenate([dst - src, np.zeros((4, 3))])
    sol = np.linalg.solve(A, rhs)
    return Warp(src, sol[:M], sol[M:])


def skin_mesh(s: Surface) -> tuple[int, np.ndarray]:
    """Number of skin vertices (they come first) and the skin's faces [Fs, 3]."""
    n_skin = int((s.part == SKIN).sum())
    assert (s.part[:n_skin] == SKIN).all(), "skin vertices come first"
    return n_skin, s.faces[(s.faces < n_skin).all(1)]


def register_skin(ref: Surface, ref_anatomy: Anatomy, a: Anatomy, iterations: int = 3) -> np.ndarray:
    """Reference skin vertices [Vs, 3] moved onto the skin of anatomy a, same order."""
    n_skin, faces = skin_mesh(ref)
    warp = fit_warp(anatomy_anchors(ref_anatomy), anatomy_anchors(a))
    x = warp(ref.verts[:n_skin])
    A = vertex_adjacency(n_skin, faces)
    offsets = A @ x - x  # the warped reference's layout, kept by the relaxation
    sdf = HeadShape(a)
    x = relax(sdf, x, faces, iterations=iterations, offsets=offsets)
    return project_to_surface(sdf, untangle(sdf, x, faces, A, skip=_reference_flips()), steps=3)


MIN_ANGLE = 3.0  # degrees; subject 0's own skin has none below 5


def untangle(sdf, x: np.ndarray, faces: np.ndarray, A, skip: np.ndarray, rounds: int = 8) -> np.ndarray:
    """Smooth away folds and needles: plain tangential smoothing of the 2-ring around every face that
    is flipped (except those in `skip` [F]) or has an angle under MIN_ANGLE, while their number falls.

    They appear where a crease deepens from subject 0 to subject k (behind a flared ear), which
    squeezes the projected vertices together; only those neighbourhoods move.
    """
    x = x.copy()
    left = len(faces) + 1
    for _ in range(rounds):
        angle, flipped = face_quality(sdf, x, faces)
        bad = (flipped & ~skip) | (angle < MIN_ANGLE)
        if bad.sum() >= left:  # none left, or what is left does not go away (faces in the mouth slit's corners)
            break
        left = int(bad.sum())
        near = np.zeros(len(x))
        near[faces[bad]] = 1.0
        for _ in range(2):
            near = np.maximum(near, (A @ near > 0).astype(float))
        idx = np.flatnonzero(near)
        for _ in range(3):
            f, g = value_and_gradient(sdf, x[idx])
            x[idx] -= (f / np.maximum((g * g).sum(-1), 1e-12))[:, None] * g
            n = g / np.maximum(norm(g), 1e-12)[:, None]
            move = A[idx] @ x - x[idx]
            x[idx] += 0.5 * (move - (move * n).sum(-1, keepdims=True) * n)
        x[idx] = project_to_surface(sdf, x[idx])
    return x


@lru_cache(maxsize=1)
def _reference_flips() -> np.ndarray:
    """[Fs] faces of subject 0's skin that the flip test counts on its own sdf (two, deep in the mouth
    corners, where the face's centroid sees the slit's far wall): not folds, left alone."""
    ref = subject_surface(0)
    return face_quality(HeadShape(anatomy_for(0)), ref.verts, skin_mesh(ref)[1])[1]


def registered_surface(k: int) -> Surface:
    """Subject k's skin and eyeballs on subject 0's topology (k = 0: subject 0's own mesh)."""
    ref = subject_surface(0)
    if k == 0:
        return ref
    a = anatomy_for(k)
    s = with_eyeballs(a, register_skin(ref, anatomy_for(0), a), skin_mesh(ref)[1])
    assert np.array_equal(s.faces, ref.faces)
    return s


def face_quality(sdf, verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest angle of each face (degrees) [F] and whether its normal points into the sdf [F]."""
    p = verts[faces]
    e = [p[:, (i + 1) % 3] - p[:, i] for i in range(3)]
    cos = [(e[i] * -e[(i + 2) % 3]).sum(-1) / np.maximum(norm(e[i]) * norm(e[(i + 2) % 3]), 1e-20) for i in range(3)]
    min_angle = np.degrees(np.arccos(np.clip(np.max(cos, 0), -1.0, 1.0)))
    _, g = value_and_gradient(sdf, p.mean(1))
    return min_angle, (np.cross(e[0], -e[2]) * g).sum(-1) <= 0


def surface_quality(s: Surface, a: Anatomy) -> dict:
    """Distance of the skin vertices to anatomy a's sdf (metres), smallest triangle angle (degrees)
    and the skin faces whose normal points into the surface."""
    n_skin, faces = skin_mesh(s)
    sdf = HeadShape(a)
    d, _ = value_and_gradient(sdf, s.verts[:n_skin])
    min_angle, flipped = face_quality(sdf, s.verts, faces)
    return {"sdf_max": float(np.abs(d).max()), "sdf_mean": float(np.abs(d).mean()),
            "min_angle": float(min_angle.min()), "flipped": int(flipped.sum())}
