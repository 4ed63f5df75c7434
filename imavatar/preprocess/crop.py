"""The square crop that follows the face: per-frame boxes from landmarks, smoothed over time.

A box is (cx, cy, size) in pixels of the source frame. Jittery boxes would move the
whole image under a static head, so the centre and size are low-pass filtered over
time; frames without a face take the box interpolated from their neighbours.
"""
from __future__ import annotations

import numpy as np
from PIL import Image

from ..errors import ImavatarError


def face_box(points: np.ndarray, scale: float = 2.0, lift: float = 0.1) -> np.ndarray:
    """Landmarks [K, 2] in pixels -> box [3] (cx, cy, size): a square `scale` x the larger
    landmark extent, its centre raised by `lift` x the size so hair and forehead fit."""
    lo, hi = points.min(0), points.max(0)
    size = float((hi - lo).max()) * scale
    centre = (lo + hi) / 2
    return np.array([centre[0], centre[1] - lift * size, size], dtype=np.float64)


def gaussian_weights(sigma: float) -> np.ndarray:
    """Normalised Gaussian kernel [2r+1], r = ceil(3 sigma)."""
    r = int(np.ceil(3 * sigma))
    x = np.arange(-r, r + 1, dtype=np.float64)
    w = np.exp(-0.5 * (x / sigma) ** 2)
    return w / w.sum()


def smooth_boxes(boxes: np.ndarray, valid: np.ndarray, sigma: float) -> np.ndarray:
    """boxes [N, 3] (rows of invalid frames are ignored), valid [N] bool -> smoothed [N, 3].

    A normalised Gaussian average over the valid frames near each frame, so the edges of
    the video and the gaps are not pulled towards zero; sigma <= 0 only fills the gaps.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if boxes.ndim != 2 or boxes.shape[1] != 3 or valid.shape != (len(boxes),):
        raise ImavatarError(f"smooth_boxes: expected boxes [N, 3] and valid [N], got {list(boxes.shape)} "
                            f"and {list(valid.shape)}")
    if not valid.any():
        raise ImavatarError("smooth_boxes: no frame has a face")
    n = len(boxes)
    t = np.arange(n)
    filled = np.stack([np.interp(t, t[valid], boxes[valid, c]) for c in range(3)], 1)
    if sigma <= 0:
        return filled
    w = gaussian_weights(sigma)
    r = len(w) // 2
    ones = np.pad(np.ones(n), r)  # normalise by the kernel mass inside the video
    padded = np.pad(filled, ((r, r), (0, 0)))
    num = np.stack([np.convolve(padded[:, c], w, mode="valid") for c in range(3)], 1)
    den = np.convolve(ones, w, mode="valid")[:, None]
    return num / den


def box_transform(box: np.ndarray, res: int) -> tuple[float, np.ndarray]:
    """Box (cx, cy, size) -> (scale, offset [2]) with crop pixel = scale * (source pixel - offset)."""
    cx, cy, size = (float(v) for v in box)
    return res / size, np.array([cx - size / 2, cy - size / 2])


def points_to_crop(points: np.ndarray, box: np.ndarray, res: int) -> np.ndarray:
    """Source pixels [..., 2] -> pixels of the res x res crop of `box`."""
    s, o = box_transform(box, res)
    return (np.asarray(points, dtype=np.float64) - o) * s


def crop_image(image: np.ndarray, box: np.ndarray, res: int, resample=Image.BILINEAR,
               fill: int | tuple = 0) -> np.ndarray:
    """image [H, W(, C)] uint8 -> the res x res crop of `box` (outside the frame: `fill`)."""
    s, o = box_transform(box, res)
    size = float(box[2])
    img = Image.fromarray(np.ascontiguousarray(image))
    if size > 2 * res and resample != Image.NEAREST:
        # shrink in two steps so the bilinear sampling does not alias
        k = int(size // (2 * res))
        img = img.reduce(k)
        s, o = s * k, o / k
        size = size / k
    # PIL's affine maps output pixel (x, y) to input (a x + b y + c, d x + e y + f)
    data = (1 / s, 0.0, o[0], 0.0, 1 / s, o[1])
    out = img.transform((res, res), Image.AFFINE, data, resample=resample, fillcolor=fill)
    return np.array(out)
