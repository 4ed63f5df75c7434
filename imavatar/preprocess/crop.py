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

    Gaps are filled by linear interpolation (the ends hold the nearest valid box), then
    each frame takes a Gaussian-weighted local linear fit over the frames of the video
    near it. Inside the video that is the plain Gaussian average; near its first and last
    frames, where the kernel is cut off, the linear term keeps a steadily moving face
    centred instead of lagging behind it. sigma <= 0 only fills the gaps.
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
    if sigma <= 0 or n == 1:
        return filled
    w = gaussian_weights(sigma)
    r = len(w) // 2
    # weighted sums over the offsets d = j - i that stay inside the video
    s0, s1, s2 = np.zeros(n), np.zeros(n), np.zeros(n)
    t0, t1 = np.zeros((n, 3)), np.zeros((n, 3))
    for d in range(-r, r + 1):
        i = t[(t + d >= 0) & (t + d < n)]
        wd = w[d + r]
        s0[i] += wd
        s1[i] += wd * d
        s2[i] += wd * d * d
        t0[i] += wd * filled[i + d]
        t1[i] += wd * d * filled[i + d]
    # value at d = 0 of the weighted least-squares line a + b d
    det = s0 * s2 - s1 ** 2
    return (s2[:, None] * t0 - s1[:, None] * t1) / det[:, None]


def box_transform(box: np.ndarray, res: int) -> tuple[float, np.ndarray]:
    """Box (cx, cy, size) -> (scale, offset [2]) with crop pixel = scale * (source pixel - offset)."""
    cx, cy, size = (float(v) for v in box)
    return res / size, np.array([cx - size / 2, cy - size / 2])


def points_to_crop(points: np.ndarray, box: np.ndarray, res: int) -> np.ndarray:
    """Source pixels [..., 2] -> pixels of the res x res crop of `box`."""
    s, o = box_transform(box, res)
    return (np.asarray(points, dtype=np.float64) - o) * s


def points_from_crop(points: np.ndarray, box: np.ndarray, res: int) -> np.ndarray:
    """Pixels [..., 2] of the res x res crop of `box` -> source pixels (inverse of points_to_crop)."""
    s, o = box_transform(box, res)
    return np.asarray(points, dtype=np.float64) / s + o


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
