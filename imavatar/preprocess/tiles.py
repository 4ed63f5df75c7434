"""Tiles for finding faces too small for the detector on the whole frame.

mediapipe's face mesh starts from a short-range face detector that sees the frame
letterboxed to a small square; it misses faces smaller than about 14% of the frame's
longer side. Square tiles, each seen on its own, make a small face a larger part of
the image. Level k has a side of min(H, W) / 2^k and a stride of half the side, so
every face no larger than half a tile lies wholly inside some tile of the level.
"""
from __future__ import annotations

import math

import numpy as np


def _starts(length: float, side: float) -> np.ndarray:
    """Tile origins along one axis: stride at most side / 2, the last tile flush with the end."""
    n = max(1, math.ceil((length - side) / (side / 2)) + 1)
    return np.linspace(0.0, max(length - side, 0.0), n)


def tile_levels(height: int, width: int, min_side: float = 96.0, levels: int = 3) -> list[np.ndarray]:
    """Square tiles of a height x width frame, coarse to fine -> per level boxes [T, 3] (cx, cy, size).

    A level whose single tile would be the whole (square) frame is left out: the
    detector has seen that already. Tiles smaller than `min_side` pixels are not made
    (a face in them would be too small to landmark anyway).
    """
    out = []
    short = float(min(height, width))
    for k in range(levels):
        side = short / 2 ** k
        if side < min_side:
            break
        xs, ys = _starts(width, side), _starts(height, side)
        if len(xs) == 1 and len(ys) == 1 and height == width:
            continue
        out.append(np.array([(x + side / 2, y + side / 2, side) for y in ys for x in xs], dtype=np.float64))
    return out


def most_central_hit(points: np.ndarray, found: np.ndarray, boxes: np.ndarray) -> int | None:
    """Among tiles with a face, the one whose face lies nearest its centre (a face cut by a
    tile edge is landmarked worse).

    points: [T, K, 2] landmarks in source pixels, found: [T] bool, boxes: [T, 3] -> index or None.
    """
    if not found.any():
        return None
    centre = points.mean(1)  # [T, 2]
    offset = np.abs(centre - boxes[:, :2]).max(1) / boxes[:, 2]  # [T], 0 = centred, 0.5 = on the edge
    offset = np.where(found, offset, np.inf)
    return int(np.argmin(offset))


def search_frames(found: np.ndarray, step: int) -> np.ndarray:
    """Frames worth a tile search: every `step`-th of those farther than `step` frames from
    any frame with a face. The boxes of the others are interpolated and the second pass
    checks them. found: [N] bool -> frame indices [M]."""
    found = np.asarray(found, dtype=bool)
    n = len(found)
    step = max(1, int(step))
    if found.any():
        t = np.arange(n)
        hits = np.flatnonzero(found)
        pos = np.clip(np.searchsorted(hits, t), 1, len(hits)) - 1
        nearest = np.minimum(np.abs(t - hits[pos]), np.abs(t - hits[np.minimum(pos + 1, len(hits) - 1)]))
        far = np.flatnonzero(nearest > step)
    else:
        far = np.arange(n)
    return far[::step]
