"""Reading, writing and resizing the per-frame image files (PNG, .npy).

Every reader takes a `where` string (file and frame) so a bad file raises one
clear ImavatarError instead of a decoder traceback.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..errors import ImavatarError

MASK_THRESHOLD = 127  # foreground where the 8-bit mask is > 127 (docs/conventions.md)


def _open(path: Path, where: str, what: str) -> Image.Image:
    if not path.is_file():
        raise ImavatarError(f"{where}: {what} file {path} not found")
    try:
        img = Image.open(path)
        img.load()
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as err:
        raise ImavatarError(f"{where}: {what} file {path} is not a readable image ({err})") from None
    return img


def image_size(path: Path, where: str, what: str = "image") -> tuple[int, int]:
    """(H, W) from the file header only (cheap; does not decode the pixels)."""
    if not path.is_file():
        raise ImavatarError(f"{where}: {what} file {path} not found")
    try:
        with Image.open(path) as img:
            W, H = img.size
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as err:
        raise ImavatarError(f"{where}: {what} file {path} is not a readable image ({err})") from None
    return H, W


def read_rgb(path: Path, where: str) -> np.ndarray:
    """-> [H, W, 3] uint8 (grey images are expanded, alpha is dropped)."""
    return np.array(_open(path, where, "image").convert("RGB"))


def read_mask(path: Path, where: str) -> np.ndarray:
    """-> [H, W] uint8 grey levels (RGB masks are converted to luminance)."""
    return np.array(_open(path, where, "mask").convert("L"))


def read_normal(path: Path, where: str) -> np.ndarray:
    """-> [H, W, 3] uint8 encoded normals ((n + 1) / 2, background 0)."""
    return np.array(_open(path, where, "normal map").convert("RGB"))


def read_depth(path: Path, where: str) -> np.ndarray:
    """-> [H, W] float32 z-distance (0 = background)."""
    if not path.is_file():
        raise ImavatarError(f"{where}: depth file {path} not found")
    try:
        depth = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        raise ImavatarError(f"{where}: depth file {path} is not a readable .npy array ({err})") from None
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise ImavatarError(f"{where}: depth file {path} must hold a float [H, W] array, "
                            f"got {depth.dtype} {list(depth.shape)}")
    if not np.isfinite(depth).all():
        raise ImavatarError(f"{where}: depth file {path} contains NaN or inf")
    return depth.astype(np.float32)


def write_png(path: Path, array: np.ndarray) -> None:
    """uint8 [H, W] or [H, W, 3] -> PNG (deterministic bytes: no timestamps or text chunks)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(array)).save(path, format="PNG", compress_level=1)  # fast; files ~1.5x larger


def to_uint8(values: np.ndarray) -> np.ndarray:
    """Floats in [0, 1] -> uint8 with rounding."""
    return np.clip(np.rint(np.asarray(values, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


def encode_normals(normals: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Unit normals [H, W, 3] and a [H, W] bool mask -> uint8 (n + 1) / 2, background 0."""
    out = to_uint8((np.asarray(normals) + 1.0) * 0.5)
    out[~valid] = 0
    return out


def decode_normals(encoded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """uint8 [H, W, 3] -> unit normals [H, W, 3] float32 and a valid mask [H, W].

    A unit normal never encodes to (0, 0, 0), so an all-zero pixel is background.
    """
    valid = encoded.max(-1) > 0
    n = encoded.astype(np.float32) / 255.0 * 2.0 - 1.0
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(valid[..., None], n / np.maximum(norm, 1e-6), 0.0).astype(np.float32)
    return n, valid


def resize_rgb(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """[H, W, 3] uint8 -> [h, w, 3] uint8, bilinear with antialiasing when shrinking."""
    if img.shape[:2] == tuple(size):
        return img
    return np.array(Image.fromarray(img).resize((size[1], size[0]), Image.BILINEAR))


def resize_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """[H, W] uint8 grey -> [h, w] bool foreground (resize the grey levels, then threshold)."""
    if mask.shape[:2] != tuple(size):
        mask = np.array(Image.fromarray(mask).resize((size[1], size[0]), Image.BILINEAR))
    return mask > MASK_THRESHOLD


def resize_nearest(array: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of [H, W, ...]: normals and depth must not blend with the background."""
    H, W = array.shape[:2]
    h, w = size
    if (H, W) == (h, w):
        return array
    rows = np.minimum(((np.arange(h) + 0.5) * H / h).astype(np.int64), H - 1)
    cols = np.minimum(((np.arange(w) + 0.5) * W / w).astype(np.int64), W - 1)
    return array[rows][:, cols]
