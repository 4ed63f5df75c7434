"""Reading the input: a video file (decoded with imageio-ffmpeg) or a folder of images."""
from __future__ import annotations

import re
import subprocess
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


# ffmpeg logs a stream's display matrix as its counter-clockwise angle ("displaymatrix: rotation of
# -90.00 degrees" in older builds, "Display Matrix: ..." in the bundled 9.0); older ffmpegs also list
# the clockwise "rotate : 90" tag it replaced. imageio-ffmpeg's meta["rotate"] reads only that tag (and
# only non-negative values), so with the bundled ffmpeg it is always 0.
_MATRIX_ANGLE = re.compile(r"display ?matrix: rotation of (-?\d+(?:\.\d+)?) degrees", re.IGNORECASE)
_LEGACY_ROTATE = re.compile(r"^\s*rotate\s*:\s*(-?\d+(?:\.\d+)?)\s*$", re.MULTILINE)
_VIDEO_STREAM = re.compile(r"^\s*Stream #.*: Video: .*$", re.MULTILINE)
_NEXT_SECTION = re.compile(r"^(?:\s*Stream #|\S)", re.MULTILINE)


def rotation_degrees(log: str) -> float:
    """Counter-clockwise display rotation of the first video stream in ffmpeg's `-i` log; 0 if unflagged."""
    stream = _VIDEO_STREAM.search(log)
    if not stream:
        return 0.0
    rest = log[stream.end():]
    end = _NEXT_SECTION.search(rest, 1)  # the stream's own metadata and side data end at the next stream
    section = rest[:end.start()] if end else rest
    if m := _MATRIX_ANGLE.search(section):
        return float(m.group(1))
    if m := _LEGACY_ROTATE.search(section):
        return -float(m.group(1))
    return 0.0


def quarter_turns(degrees: float, path) -> int:
    """`degrees` as 0..3 counter-clockwise quarter turns (-90 and 270 alike)."""
    turns = round(degrees / 90)
    if abs(degrees - 90 * turns) > 1.0:  # ffmpeg's own tolerance for a plain transpose
        raise ImavatarError(f"{path}: the video's rotation flag is {degrees:g} degrees; "
                            f"only multiples of 90 are supported")
    return turns % 4


def _probe_log(path: Path) -> str:
    """ffmpeg's description of `path`; imageio-ffmpeg keeps its side data (the display matrix) to itself."""
    import imageio_ffmpeg

    run = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)],
                         stdin=subprocess.DEVNULL, capture_output=True, timeout=60)
    return run.stderr.decode("utf-8", "replace")  # exit status 1 (no output file) is expected


def _check_rotated(meta: dict, degrees: float, path: Path) -> None:
    """A sideways flag must swap the size ffmpeg reports; an ffmpeg that did not would give sideways or
    garbled frames."""
    size, source = tuple(meta["size"]), tuple(meta.get("source_size") or meta["size"])
    if quarter_turns(degrees, path) % 2 and size[0] != size[1] and size == source:
        raise ImavatarError(f"{path}: ffmpeg did not apply the video's {degrees:g}-degree rotation flag to its "
                            f"{size[0]}x{size[1]} frames; set IMAGEIO_FFMPEG_EXE to an ffmpeg that does")


def read_video(path: Path, fps: float | None = None, max_frames: int | None = None,
               max_side: int | None = None) -> Footage:
    """Decode `path` upright (as a phone shows it), resampled to `fps` (None: the video's own rate)."""
    import imageio_ffmpeg

    output = ["-vf", f"fps={fps:g}"] if fps else None
    # ffmpeg applies the rotation flag itself (-autorotate: its default, asked for explicitly) and
    # reports the rotated size, which imageio-ffmpeg reads from the output stream. Rotating here would
    # need the whole matrix: the log gives only an angle, and a mirrored clip logs as "rotation of -180".
    # The angle is still read, to refuse what is not a quarter turn and to check ffmpeg's size.
    try:
        degrees = rotation_degrees(_probe_log(path))
    except (OSError, RuntimeError, subprocess.SubprocessError) as err:
        raise ImavatarError(f"{path}: not a readable video ({err})") from None
    quarter_turns(degrees, path)
    try:
        gen = imageio_ffmpeg.read_frames(str(path), input_params=["-autorotate"], output_params=output)
        meta = next(gen)
        _check_rotated(meta, degrees, path)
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
