"""The one mp4 writer: H.264 through imageio-ffmpeg, frames streamed to the encoder as they come.

    with VideoWriter(path, fps=25) as video:
        for frame in frames:        # [H, W, 3] uint8 (or a PIL image), one size
            video.add(frame)

The encoder wants sides that are multiples of `block` pixels: frames are padded with black
to those (`fit="pad"`, never resampled) or cropped to them (`fit="crop"`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import ImavatarError

QUALITY = 8  # imageio-ffmpeg's 0-10 scale


class VideoWriter:
    def __init__(self, path, fps: float = 25.0, block: int = 16, fit: str = "pad"):
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise ImavatarError(f"{path}: writing an mp4 needs imageio-ffmpeg (pip install imavatar[video])") from None
        if fit not in ("pad", "crop"):
            raise ImavatarError(f"video: fit must be 'pad' or 'crop', got '{fit}'")
        self.path, self.fps, self.block, self.fit = Path(path), float(fps), int(block), fit
        self.count = 0
        self._writer, self._size = None, None

    def _open(self, H: int, W: int) -> None:
        import imageio_ffmpeg

        b = self.block
        self._size = (-(-H // b) * b, -(-W // b) * b) if self.fit == "pad" else (H - H % b, W - W % b)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = imageio_ffmpeg.write_frames(str(self.path), (self._size[1], self._size[0]), fps=self.fps,
                                                   quality=QUALITY, macro_block_size=b, pix_fmt_out="yuv420p")
        self._writer.send(None)

    def add(self, frame) -> None:
        img = np.asarray(frame, dtype=np.uint8)[..., :3]
        if self._writer is None:
            self._open(*img.shape[:2])
        H, W = self._size
        out = np.zeros((H, W, 3), np.uint8)
        h, w = min(H, img.shape[0]), min(W, img.shape[1])
        out[:h, :w] = img[:h, :w]
        self._writer.send(out)
        self.count += 1

    def close(self) -> Path:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        return self.path

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_mp4(path, frames, fps: float) -> int:
    """Every frame of an iterable into one mp4 (padded to multiples of 16) -> frame count."""
    with VideoWriter(path, fps) as video:
        for frame in frames:
            video.add(frame)
    return video.count
