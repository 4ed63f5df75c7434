"""Input checks shared by the metric modules: arrays in, one-line errors out."""
from __future__ import annotations

import numpy as np

from ..errors import ImavatarError


def where(context: str | None) -> str:
    """Message prefix naming the frame/file the caller is evaluating."""
    return f"{context}: " if context else ""


def to_numpy(x, name: str, context: str | None = None) -> np.ndarray:
    """numpy array (float64 for floats) from a numpy array, torch tensor or nested list."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # torch tensor, without importing torch here
        x = x.detach().cpu().numpy()
    try:
        arr = np.asarray(x)
    except Exception as err:  # ragged lists and the like
        raise ImavatarError(f"{where(context)}{name}: expected an array, got {type(x).__name__} ({err})") from None
    if arr.dtype.kind == "f":
        arr = arr.astype(np.float64, copy=False)
    return arr


def points(x, name: str, dim: int, context: str | None = None) -> np.ndarray:
    """Finite float64 points [N, dim]."""
    arr = to_numpy(x, name, context)
    if arr.ndim != 2 or arr.shape[1] != dim or arr.dtype.kind not in "fiu":
        raise ImavatarError(f"{where(context)}{name}: expected numbers of shape [N, {dim}], got {_desc(arr)}")
    arr = arr.astype(np.float64, copy=False)
    if not np.isfinite(arr).all():
        raise ImavatarError(f"{where(context)}{name}: contains NaN or infinite values")
    return arr


def image(x, name: str, context: str | None = None, *, unit_range: bool = True) -> np.ndarray:
    """Finite float64 image [H, W, 3]; with unit_range, values must lie in [0, 1]."""
    arr = to_numpy(x, name, context)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype.kind != "f":
        raise ImavatarError(f"{where(context)}{name}: expected a float image of shape [H, W, 3], got {_desc(arr)}")
    if not np.isfinite(arr).all():
        raise ImavatarError(f"{where(context)}{name}: contains NaN or infinite values")
    if unit_range:
        lo, hi = float(arr.min()), float(arr.max())
        # renderers may overshoot by rounding; anything more is a caller mistake (e.g. 0..255 input)
        if lo < -1e-4 or hi > 1 + 1e-4:
            raise ImavatarError(f"{where(context)}{name}: expected values in [0, 1], got range [{lo:.4g}, {hi:.4g}]")
        arr = np.clip(arr, 0.0, 1.0)
    return arr


def same_shape(a: np.ndarray, b: np.ndarray, names: tuple[str, str], context: str | None = None) -> None:
    if a.shape != b.shape:
        raise ImavatarError(
            f"{where(context)}{names[0]} and {names[1]} differ in shape: {list(a.shape)} vs {list(b.shape)}")


def region(mask, hw: tuple[int, int], context: str | None = None) -> np.ndarray:
    """Non-empty boolean region [H, W]; None means the whole image.

    Accepts bool arrays and numeric arrays holding only 0 and 1 (a float mask with
    soft values would be silently thresholded otherwise, so it is refused).
    """
    if mask is None:
        return np.ones(hw, dtype=bool)
    arr = to_numpy(mask, "mask", context)
    if arr.shape != tuple(hw):
        raise ImavatarError(f"{where(context)}mask: expected shape {list(hw)}, got {list(arr.shape)}")
    if arr.dtype != bool:
        if arr.dtype.kind not in "fiu" or not np.isin(arr, (0, 1)).all():
            raise ImavatarError(f"{where(context)}mask: expected a boolean array (or only 0/1 values), got {arr.dtype}")
        arr = arr.astype(bool)
    if not arr.any():
        raise ImavatarError(f"{where(context)}mask: the region is empty (no pixel selected)")
    return arr


def bbox(mask: np.ndarray, margin: int = 0) -> tuple[slice, slice]:
    """Row/column slices of the mask's bounding box grown by margin, clipped to the image."""
    rows, cols = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
    r0, r1 = max(rows[0] - margin, 0), min(rows[-1] + 1 + margin, mask.shape[0])
    c0, c1 = max(cols[0] - margin, 0), min(cols[-1] + 1 + margin, mask.shape[1])
    return slice(r0, r1), slice(c0, c1)


def _desc(arr: np.ndarray) -> str:
    return f"shape {list(arr.shape)} dtype {arr.dtype}"
