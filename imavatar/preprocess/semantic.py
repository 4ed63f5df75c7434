"""Per-frame semantic class maps from the person mask and the face-mesh points (no learned parser).

The face mesh outlines the face, the eyes and the lips; the rest of the person is split by
position: below the chin and between the jaw's ends down to a neck line is neck skin, what lies
below the neck line, or below the chin well beside the neck (the shoulders), is cloth, and the rest
outside the face is hair. Every labelled pixel
is inside the person mask (the face's classes are clipped to it as well), so the map's
foreground is the mask. Frames without face-mesh points are labelled "other" inside the mask.

Beards count as skin (they are inside the face oval); long hair lying on the shoulders counts as
cloth; hats, hands and other things held near the head become hair or cloth by where they are.
"""
from __future__ import annotations

import numpy as np

from ..data.semantics import BACKGROUND, CLOTH, EYES, HAIR, MOUTH, OTHER, SKIN
from ..errors import ImavatarError

# MediaPipe face-mesh topology (FACEMESH_FACE_OVAL, FACEMESH_LEFT_EYE, FACEMESH_RIGHT_EYE and the inner
# ring of FACEMESH_LIPS of mediapipe.python.solutions.face_mesh_connections), each as a closed ring of
# vertex indices; "left"/"right" are the subject's (the left eye appears on the image's right)
FACE_OVAL = np.array([10, 338, 297, 332, 284, 251, 389, 356, 454, 323, 361, 288, 397, 365, 379, 378, 400, 377,
                      152, 148, 176, 149, 150, 136, 172, 58, 132, 93, 234, 127, 162, 21, 54, 103, 67, 109])  # [36]
LEFT_EYE = np.array([362, 382, 381, 380, 374, 373, 390, 249, 263, 466, 388, 387, 386, 385, 384, 398])  # [16]
RIGHT_EYE = np.array([33, 7, 163, 144, 145, 153, 154, 155, 133, 173, 157, 158, 159, 160, 161, 246])  # [16]
INNER_LIPS = np.array([78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 415, 310, 311, 312, 13, 82, 81, 80,
                       191])  # [20]
N_MESH = 468  # vertices of the face mesh (478 with the 10 iris points of refine_landmarks)

NECK_DEPTH = 0.4  # neck line below the chin, as a fraction of the face height (chin to forehead top)
JAW_PART = 1 / 3  # the jaw is the lowest third of the face oval; its x-range bounds the neck
NECK_INSET = 0.1  # the neck is narrower than the jaw: its x-range loses this fraction of the width per side
SHOULDER_DROP = 0.1  # shoulders: below the chin by this fraction of the face height ...
SHOULDER_GAP = 0.15  # ... and beyond the jaw's x-range by this fraction of its width (a portrait's crop ends
# above the neck line, and what lies there beside the neck is the collar and the shoulders)


def polygon_mask(points: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Ring points [K, 2] (x, y in pixels, pixel centres at +0.5) -> bool [H, W] of the pixels inside."""
    from skimage.draw import polygon

    out = np.zeros(shape, bool)
    # skimage tests integer pixel coordinates: shift the points onto them
    rr, cc = polygon(points[:, 1] - 0.5, points[:, 0] - 0.5, shape)
    out[rr, cc] = True
    return out


def neck_region(oval: np.ndarray, oval_points: np.ndarray, shape: tuple[int, int], depth: float = NECK_DEPTH,
                inset: float = NECK_INSET) -> tuple[np.ndarray, float]:
    """The neck's box below the face: oval bool [H, W] (pixels inside the face oval), oval_points [36, 2]
    -> (bool [H, W] of pixels outside the oval, below the face's middle, within the narrowed x-range of
    the jaw and above the neck line; the neck line's y in pixels)."""
    top, chin = float(oval_points[:, 1].min()), float(oval_points[:, 1].max())
    height = chin - top
    jaw = oval_points[oval_points[:, 1] >= chin - JAW_PART * height]  # [J, 2]
    x0, x1 = float(jaw[:, 0].min()), float(jaw[:, 0].max())
    x0, x1 = x0 + inset * (x1 - x0), x1 - inset * (x1 - x0)
    neck_line = chin + depth * height
    H, W = shape
    y = np.arange(H)[:, None] + 0.5  # [H, 1] pixel centres
    x = np.arange(W)[None, :] + 0.5  # [1, W]
    box = (x >= x0) & (x <= x1) & (y > top + 0.5 * height) & (y <= neck_line)
    return box & ~oval, neck_line


def shoulder_region(oval_points: np.ndarray, shape: tuple[int, int], drop: float = SHOULDER_DROP,
                    gap: float = SHOULDER_GAP) -> np.ndarray:
    """bool [H, W]: below the chin (by `drop` face heights) and beside the neck (beyond the jaw's x-range by
    `gap` of its width): the shoulders and the collar, whatever the neck line says. oval_points [36, 2]."""
    top, chin = float(oval_points[:, 1].min()), float(oval_points[:, 1].max())
    height = chin - top
    jaw = oval_points[oval_points[:, 1] >= chin - JAW_PART * height]  # [J, 2]
    x0, x1 = float(jaw[:, 0].min()), float(jaw[:, 0].max())
    margin = gap * (x1 - x0)
    H, W = shape
    y = np.arange(H)[:, None] + 0.5
    x = np.arange(W)[None, :] + 0.5
    return (y > chin + drop * height) & ((x < x0 - margin) | (x > x1 + margin))


def semantic_classes(mask: np.ndarray, mesh: np.ndarray | None, where: str = "frame",
                     neck_depth: float = NECK_DEPTH) -> np.ndarray:
    """One frame's classes (data/semantics.py) [H, W] uint8 from its person mask [H, W] bool and its
    face-mesh points [468 or 478, 2] (x, y in pixels of the same image; None: no face, the person is
    "other"). `where` names the frame in errors."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ImavatarError(f"{where}: semantic map: expected a person mask [H, W], got shape {list(mask.shape)}")
    if not neck_depth >= 0:
        raise ImavatarError(f"{where}: semantic map: the neck depth must be >= 0 (a fraction of the face height), "
                            f"got {neck_depth}")
    mask = mask.astype(bool)
    shape = mask.shape
    out = np.full(shape, BACKGROUND, np.uint8)
    if mesh is None:
        out[mask] = OTHER
        return out
    mesh = np.asarray(mesh, dtype=np.float64)
    if mesh.ndim != 2 or mesh.shape[0] < N_MESH or mesh.shape[1] < 2:
        raise ImavatarError(f"{where}: semantic map: expected face-mesh points [{N_MESH} or 478, 2], "
                            f"got shape {list(mesh.shape)}")
    if not np.isfinite(mesh[:N_MESH, :2]).all():
        raise ImavatarError(f"{where}: semantic map: the face-mesh points are not all finite")
    pts = mesh[:, :2]
    oval_points = pts[FACE_OVAL]
    if np.ptp(oval_points[:, 1]) < 1:  # no face height to place the neck line by
        raise ImavatarError(f"{where}: semantic map: the face oval of the face-mesh points is degenerate "
                            f"(spans {np.ptp(oval_points, 0).round(2).tolist()} px in a {shape[1]}x{shape[0]} image)")
    oval = polygon_mask(oval_points, shape)
    neck, neck_line = neck_region(oval, oval_points, shape, neck_depth)
    below = np.arange(shape[0])[:, None] + 0.5 > neck_line  # [H, 1] rows under the neck line
    out[mask] = HAIR
    out[mask & (below | shoulder_region(oval_points, shape))] = CLOTH
    out[mask & (neck | oval)] = SKIN
    out[mask & (polygon_mask(pts[LEFT_EYE], shape) | polygon_mask(pts[RIGHT_EYE], shape))] = EYES
    out[mask & polygon_mask(pts[INNER_LIPS], shape)] = MOUTH
    return out
