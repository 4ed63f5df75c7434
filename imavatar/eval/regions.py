"""Evaluation regions, silhouette overlap and per-pixel normal error.

The paper evaluates image metrics on the face interior: the convex hull of the 68
facial keypoints. Keypoints are in pixels (u right, v down, pixel centres at
integer + 0.5, see docs/conventions.md); `keypoints_to_pixels` converts the
[-1, 1] values stored in flame_params.json.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from skimage.draw import polygon

from ..data import semantics as sem
from ..errors import ImavatarError
from . import _inputs

N_FACE_KEYPOINTS = 68  # a 70-point set appends the two pupils, which lie inside the hull anyway


def keypoints_to_pixels(keypoints, size: int, *, context: str | None = None) -> np.ndarray:
    """[-1, 1] keypoints [K, 2] of an S x S image -> pixel coordinates [K, 2] (k = 2 (u, v) / S - 1)."""
    k = _inputs.points(keypoints, "keypoints", 2, context)
    return (k + 1.0) * (size / 2.0)


def face_interior_mask(keypoints_px, H: int, W: int, *, context: str | None = None) -> np.ndarray:
    """Boolean [H, W] mask of the pixels whose centre lies in the hull of the 68 keypoints.

    keypoints_px: [68 or 70, 2] (u, v) pixel coordinates. Pixels on the hull's border
    count as inside. The mask may be empty when the face lies outside the image; the
    metrics then raise.
    """
    k = _inputs.points(keypoints_px, "keypoints", 2, context)
    if k.shape[0] not in (68, 70):
        raise ImavatarError(f"{_inputs.where(context)}keypoints: expected 68 or 70 points, got {k.shape[0]}")
    if H <= 0 or W <= 0:
        raise ImavatarError(f"{_inputs.where(context)}image size: expected positive H, W, got {H}x{W}")
    k = k[:N_FACE_KEYPOINTS]
    try:
        hull = ConvexHull(k)
    except QhullError:
        raise ImavatarError(f"{_inputs.where(context)}keypoints: the 68 points are degenerate "
                            "(collinear or coincident), no face region") from None
    u, v = k[hull.vertices, 0], k[hull.vertices, 1]
    # skimage works in index coordinates where pixel (r, c) sits at (r, c): shift by half a pixel
    rr, cc = polygon(v - 0.5, u - 0.5, shape=(H, W))
    mask = np.zeros((H, W), dtype=bool)
    mask[rr, cc] = True
    return mask


def normal_angular_error_deg(pred, gt, mask=None, *, context: str | None = None) -> float:
    """Mean angle in degrees between predicted and GT normals over the region.

    pred, gt: [H, W, 3] normal vectors (components in [-1, 1], any positive length;
    decode 8-bit PNG normals with n = 2 c - 1 first); mask: bool [H, W] or None.
    """
    p = _inputs.image(pred, "pred normals", context, unit_range=False)
    g = _inputs.image(gt, "gt normals", context, unit_range=False)
    _inputs.same_shape(p, g, ("pred normals", "gt normals"), context)
    m = _inputs.region(mask, p.shape[:2], context)
    p, g = p[m], g[m]  # [N, 3]
    for name, n in (("pred normals", p), ("gt normals", g)):
        if (np.linalg.norm(n, axis=-1) < 1e-8).any():
            raise ImavatarError(f"{_inputs.where(context)}{name}: zero-length normal inside the region")
    # atan2(|a x b|, a . b) keeps precision for small angles, where arccos of the dot product does not
    angle = np.arctan2(np.linalg.norm(np.cross(p, g), axis=-1), (p * g).sum(-1))
    return float(np.degrees(angle).mean())


def _bool_mask(mask, name: str, hw: tuple[int, int] | None, context: str | None) -> np.ndarray:
    """A boolean [H, W] mask (bool or only 0/1 values), which may be empty; hw: the shape it must have."""
    arr = _inputs.to_numpy(mask, name, context)
    if arr.ndim != 2 or (hw is not None and arr.shape != tuple(hw)):
        want = "[H, W]" if hw is None else str(list(hw))
        raise ImavatarError(f"{_inputs.where(context)}{name}: expected a mask of shape {want}, got {list(arr.shape)}")
    if arr.dtype != bool:
        if arr.dtype.kind not in "fiu" or not np.isin(arr, (0, 1)).all():
            raise ImavatarError(f"{_inputs.where(context)}{name}: expected a boolean mask, got {arr.dtype}")
        arr = arr.astype(bool)
    return arr


def silhouette_iou(pred_mask, gt_mask, *, context: str | None = None) -> float | None:
    """|pred & gt| / |pred | gt| of two silhouettes [H, W] bool; None when both are empty (no overlap to measure)."""
    g = _bool_mask(gt_mask, "gt mask", None, context)
    p = _bool_mask(pred_mask, "pred mask", g.shape, context)
    union = int((p | g).sum())
    return None if union == 0 else int((p & g).sum()) / union


def class_regions(semantic, gt_mask, min_pixels: int, *, context: str | None = None) -> dict[str, np.ndarray]:
    """The GT pixels [H, W] bool of each foreground class (data/semantics.py) that has at least min_pixels of them.

    semantic: [H, W] integer classes; gt_mask: [H, W] bool. Pixels outside the GT mask are left out: the
    image there is the white background, whatever label the face parser gave them.
    """
    g = _bool_mask(gt_mask, "gt mask", None, context)
    s = _inputs.to_numpy(semantic, "semantic map", context)
    if s.shape != g.shape or s.dtype.kind not in "iu":
        raise ImavatarError(f"{_inputs.where(context)}semantic map: expected integer classes of shape {list(g.shape)}, "
                            f"got shape {list(s.shape)} dtype {s.dtype}")
    bad = s[(s < 0) | (s >= len(sem.CLASSES))]
    if bad.size:
        raise ImavatarError(f"{_inputs.where(context)}semantic map: class {int(bad[0])} out of range "
                            f"0-{len(sem.CLASSES) - 1}")
    regions = {}
    for name in sem.FOREGROUND:
        region = (s == sem.CLASSES.index(name)) & g
        if int(region.sum()) >= min_pixels:
            regions[name] = region
    return regions
