"""MediaPipe face mesh (478 points) -> the 68-point iBUG layout (+ 2 irises) of `flame_keypoints`.

iBUG order: jaw 0-16 (from the subject's right, i.e. image left), brows 17-26, nose
27-35, eyes 36-47, outer lips 48-59, inner lips 60-67. Points 68 and 69 are the iris
centres of the subject's right and left eye (image left first), the same left-to-right
order as the 68 points. Each iBUG point takes the face-mesh vertex that sits at the
same anatomical place; the face mesh's contour lies slightly inside the iBUG jaw line,
which the tracker allows for by weighting the jaw points less.

The built-in head's 68 landmarks are its own fixed surface points, which follow another
convention than those vertices (jaw line, brows). For it the 68 points are instead fixed affine
combinations of a few face-mesh points each (`builtin_landmarks.npz`, fitted on renders of
built-in subjects of the identity space's training range by scripts/calibrate_builtin_landmarks.py),
so the mapped detections reproduce the head's landmarks: `mediapipe_keypoints(points, "builtin")`.
`keypoint_convention` picks the convention for a subject: 'builtin' for every built-in head
(builtin:space, builtin:K), 'ibug' for FLAME (whose embedding follows iBUG).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import ImavatarError

N_MEDIAPIPE = 478  # 468 mesh vertices + 2 x 5 iris points (refine_landmarks=True)
N_IBUG = 68

IBUG_FROM_MEDIAPIPE = np.array([
    # jaw line 0-16, subject's right ear to left ear through the chin (152)
    127, 234, 93, 132, 58, 172, 136, 149, 152, 378, 365, 397, 288, 361, 323, 454, 356,
    # right brow 17-21 (outer -> inner), left brow 22-26 (inner -> outer)
    70, 63, 105, 66, 107, 336, 296, 334, 293, 300,
    # nose bridge 27-30 (top -> tip), nostrils 31-35 (right -> left)
    168, 197, 5, 4, 75, 97, 2, 326, 305,
    # right eye 36-41 (outer corner, upper lid x2, inner corner, lower lid x2)
    33, 160, 158, 133, 153, 144,
    # left eye 42-47 (inner corner, upper lid x2, outer corner, lower lid x2)
    362, 385, 387, 263, 373, 380,
    # outer lips 48-59 (right corner, upper lip, left corner, lower lip)
    61, 39, 37, 0, 267, 269, 291, 405, 314, 17, 84, 181,
    # inner lips 60-67
    78, 82, 13, 312, 308, 317, 14, 87,
], dtype=np.int64)

IRIS_CENTRES = np.array([468, 473], dtype=np.int64)  # subject's right eye, left eye
JAW = np.arange(0, 17)
IRISES = np.array([68, 69])


def mediapipe_to_ibug(points: np.ndarray, irises: bool = True) -> np.ndarray:
    """Face-mesh points [..., 478, D] -> iBUG points [..., 68 (+2), D] (same units, same D)."""
    points = np.asarray(points)
    if points.ndim < 2 or points.shape[-2] != N_MEDIAPIPE:
        raise ImavatarError(f"face mesh landmarks must be [..., {N_MEDIAPIPE}, D], got {list(points.shape)}")
    index = np.concatenate([IBUG_FROM_MEDIAPIPE, IRIS_CENTRES]) if irises else IBUG_FROM_MEDIAPIPE
    return points[..., index, :]


CONVENTIONS = ("ibug", "builtin")
BUILTIN_TABLE = Path(__file__).with_name("builtin_landmarks.npz")


@lru_cache(maxsize=None)
def builtin_table() -> tuple[np.ndarray, np.ndarray]:
    """The calibrated built-in convention: index [68, n] (face-mesh rows) and weight [68, n]
    (float64, each row sums to 1) with iBUG point i = sum_j weight[i, j] * points[index[i, j]]."""
    try:
        with np.load(BUILTIN_TABLE, allow_pickle=False) as z:
            index, weight = z["index"].astype(np.int64), z["weight"].astype(np.float64)
    except (OSError, KeyError, ValueError) as e:
        raise ImavatarError(f"{BUILTIN_TABLE}: cannot read the built-in landmark table ({e}); "
                            "regenerate it with scripts/calibrate_builtin_landmarks.py") from e
    if (index.ndim != 2 or index.shape[0] != N_IBUG or weight.shape != index.shape
            or index.min() < 0 or index.max() >= N_MEDIAPIPE or not np.allclose(weight.sum(1), 1, atol=1e-5)):
        raise ImavatarError(f"{BUILTIN_TABLE}: expected index and weight [68, n] (rows of weight summing to 1, "
                            f"rows of index in 0..{N_MEDIAPIPE - 1}), got {list(index.shape)} and {list(weight.shape)}")
    index.setflags(write=False)
    weight.setflags(write=False)
    return index, weight


def mediapipe_to_builtin(points: np.ndarray, irises: bool = True) -> np.ndarray:
    """Face-mesh points [..., 478, D] -> the built-in head's 68 landmarks (+2 iris centres)
    [..., 68 (+2), D], float64, by the calibrated table (`builtin_table`)."""
    points = np.asarray(points)
    if points.ndim < 2 or points.shape[-2] != N_MEDIAPIPE:
        raise ImavatarError(f"face mesh landmarks must be [..., {N_MEDIAPIPE}, D], got {list(points.shape)}")
    index, weight = builtin_table()
    out = np.einsum("...lnd,ln->...ld", points[..., index, :].astype(np.float64), weight)
    if irises:
        out = np.concatenate([out, points[..., IRIS_CENTRES, :].astype(np.float64)], axis=-2)
    return out


def mediapipe_keypoints(points: np.ndarray, convention: str = "ibug", irises: bool = True) -> np.ndarray:
    """Face-mesh points [..., 478, D] -> 68 (+2) keypoints in `convention` ('ibug' or 'builtin')."""
    if convention == "ibug":
        return mediapipe_to_ibug(points, irises)
    if convention == "builtin":
        return mediapipe_to_builtin(points, irises)
    raise ImavatarError(f"keypoint convention: expected one of {', '.join(CONVENTIONS)}, got '{convention}'")


def keypoint_convention(subject: str) -> str:
    """The convention whose 68 points a head's landmark embedding follows: 'builtin' for the
    built-in heads (subjects 'builtin:...'), else 'ibug' (FLAME)."""
    return "builtin" if str(subject).startswith("builtin") else "ibug"


def landmark_weights(count: int, jaw: float = 0.5, iris: float = 1.0) -> np.ndarray:
    """Per-point weights [count] of the reprojection loss (count 68 or 70)."""
    if count not in (68, 70):
        raise ImavatarError(f"landmark weights: expected 68 or 70 points, got {count}")
    w = np.ones(count, dtype=np.float32)
    w[JAW] = jaw
    if count == 70:
        w[IRISES] = iris
    return w
