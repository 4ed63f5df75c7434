"""Reading the input: a video file (decoded with imageio-ffmpeg) or a folder of images."""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..errors import ImavatarError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".webp")


@dataclass
class Footage:
    frames: list[np.ndarray]  # each [H, W, 3] uint8, all the same size
    times: np.ndarray  # [N] seconds from the start
    fps: float  # frames per second of `frames`
    source: str


def _shrink(img: np.ndarray, max_side: int | None) -> np.ndarray:
    H, W = img.shape[:2]
    if not max_side or max(H, W) <= max_side:
        return img
    s = max_side / max(H, W)
    return np.array(Image.fromarray(img).resize((max(1, round(W * s)), max(1, round(H * s))), Image.BILINEAR))


def _natural_key(path: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def read_image_folder(folder: Path, fps: float, max_frames: int | None = None,
                      max_side: int | None = None) -> Footage:
    """Images of `folder` in natural order (1.png, 2.png, ..., 10.png), `fps` apart in time."""
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
    if not files:
        raise ImavatarError(f"{folder}: no images found (expected {', '.join(IMAGE_SUFFIXES)} files)")
    files = files[:max_frames] if max_frames else files
    frames = []
    for p in files:
        try:
            with Image.open(p) as img:
                frames.append(_shrink(np.array(img.convert("RGB")), max_side))
        except (UnidentifiedImageError, OSError, ValueError) as err:
            raise ImavatarError(f"{p}: not a readable image ({err})") from None
        if frames[-1].shape != frames[0].shape:
            raise ImavatarError(f"{p}: image is {frames[-1].shape[1]}x{frames[-1].shape[0]} but {files[0].name} is "
                                f"{frames[0].shape[1]}x{frames[0].shape[0]} (one size per folder)")
    return Footage(frames, np.arange(len(frames)) / fps, fps, str(folder))


def read_video(path: Path, fps: float | None = None, max_frames: int | None = None,
               max_side: int | None = None) -> Footage:
    """Decode `path`, resampled to `fps` (None: the video's own rate)."""
    import imageio_ffmpeg

    output = ["-vf", f"fps={fps:g}"] if fps else None
    try:
        gen = imageio_ffmpeg.read_frames(str(path), output_params=output)
        meta = next(gen)
        W, H = meta["size"]
        rate = float(fps or meta.get("fps") or 25.0)
        frames = []
        for raw in gen:
            frames.append(_shrink(np.frombuffer(raw, np.uint8).reshape(H, W, 3), max_side))
            if max_frames and len(frames) >= max_frames:
                break
        gen.close()
    except (RuntimeError, OSError, StopIteration, ValueError) as err:
        first = str(err).strip().splitlines()
        raise ImavatarError(f"{path}: not a readable video ({first[-1] if first else type(err).__name__})") from None
    if not frames:
        raise ImavatarError(f"{path}: the video has no frames")
    return Footage(frames, np.arange(len(frames)) / rate, rate, str(path))


def read_footage(path: str | Path, fps: float | None = None, max_frames: int | None = None,
                 max_side: int | None = None) -> Footage:
    """A video file or an image folder -> Footage."""
    path = Path(path)
    if not path.exists():
        raise ImavatarError(f"{path}: input not found (expected a video file or a folder of images)")
    if fps is not None and not fps > 0:
        raise ImavatarError(f"--fps must be positive, got {fps}")
    if path.is_dir():
        return read_image_folder(path, fps or 25.0, max_frames, max_side)
    return read_video(path, fps, max_frames, max_side)
