"""Foreground masks from the person-segmentation probability: threshold, keep the
largest connected region (the person), fill its holes."""
from __future__ import annotations

import numpy as np
from scipy import ndimage


def clean_mask(prob: np.ndarray, threshold: int = 127) -> np.ndarray:
    """prob [H, W] uint8 (probability x 255) -> bool [H, W]."""
    fg = prob > threshold
    labels, n = ndimage.label(fg)
    if n > 1:
        sizes = ndimage.sum(fg, labels, index=np.arange(1, n + 1))
        fg = labels == (1 + int(np.argmax(sizes)))
    return ndimage.binary_fill_holes(fg)
