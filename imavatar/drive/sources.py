"""Where the driver's frames come from: a video file (every frame, in order) or a webcam (the newest
frame only, so the delay never grows when processing is slower than the camera).

    open_frames("talk.mp4") | open_frames("webcam") | open_frames("webcam:1")  -> a FrameSource
    with source:
        while (frame := source.read()) is not None:      # Captured: image, time, arrival
            ...

Both decode with imageio-ffmpeg (the webcam through video4linux, /dev/videoN).
"""
from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ImavatarError

WEBCAM = re.compile(r"^webcam(?::(\d+))?$")
WEBCAM_SIZE = (640, 480)
WEBCAM_FPS = 30
FIRST_FRAME_TIMEOUT_S = 10.0


@dataclass
class Captured:
    image: np.ndarray  # [H, W, 3] uint8 RGB
    index: int  # frame number in the source (0-based; a webcam's count includes dropped frames)
    time: float  # seconds on the source's clock (a video's frame time; a webcam's arrival since it opened)
    arrival: float  # time.perf_counter() when the frame was taken from the source: where latency starts
    capture_ms: float  # what read() spent: decoding (a file) or waiting for a new frame (a webcam)


def _last_line(err: BaseException) -> str:
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip() and not ln.startswith("===")]
    return lines[-1] if lines else type(err).__name__


class LatestSlot:
    """A one-item mailbox between a producer thread and a consumer: put() replaces an item not yet
    taken (counted in `dropped`), take() waits for a fresh one."""

    def __init__(self):
        self._cond = threading.Condition()
        self._item = None
        self.dropped = 0
        self.closed = False
        self.error: str | None = None

    def put(self, item) -> None:
        with self._cond:
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self._cond.notify_all()

    def take(self, timeout: float | None = None):
        """The newest item not taken yet; None when the slot was closed (or the wait timed out)."""
        with self._cond:
            self._cond.wait_for(lambda: self._item is not None or self.closed, timeout)
            item, self._item = self._item, None
            return item

    def close(self, error: str | None = None) -> None:
        with self._cond:
            self.closed, self.error = True, self.error or error
            self._cond.notify_all()


class FrameSource:
    name: str = "source"
    fps: float = 25.0
    size: tuple[int, int] = (0, 0)  # (W, H)
    live: bool = False
    frame_count: int | None = None  # an estimate when known

    def read(self) -> Captured | None:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class VideoSource(FrameSource):
    """Every frame of a video file, decoded as it is read."""

    def __init__(self, path: str | Path, max_frames: int | None = None):
        import imageio_ffmpeg

        path = Path(path)
        if not path.is_file():
            raise ImavatarError(f"--source {path}: video not found (or pass webcam, webcam:N)")
        self.name, self.max_frames = str(path), max_frames
        try:
            # ffmpeg applies a phone's rotation flag itself (-autorotate), as `imavatar preprocess` reads videos
            self._gen = imageio_ffmpeg.read_frames(str(path), input_params=["-autorotate"])
            meta = next(self._gen)
        except (RuntimeError, OSError, StopIteration, ValueError) as err:
            raise ImavatarError(f"--source {path}: not a readable video ({_last_line(err)})") from None
        self.size = tuple(int(v) for v in meta["size"])
        self.fps = float(meta.get("fps") or 25.0)
        duration = meta.get("duration")
        if duration:
            self.frame_count = max(1, round(float(duration) * self.fps))
            if max_frames:
                self.frame_count = min(self.frame_count, max_frames)
        self._index = 0

    def read(self) -> Captured | None:
        if self._gen is None or (self.max_frames and self._index >= self.max_frames):
            return None
        t0 = time.perf_counter()
        try:
            raw = next(self._gen)
        except StopIteration:
            self.close()
            return None
        except (RuntimeError, OSError) as err:
            raise ImavatarError(f"--source {self.name}: frame {self._index} cannot be decoded "
                                f"({_last_line(err)})") from None
        W, H = self.size
        image = np.frombuffer(raw, np.uint8).reshape(H, W, 3)
        out = Captured(image, self._index, self._index / self.fps, t0, (time.perf_counter() - t0) * 1000)
        self._index += 1
        return out

    def close(self) -> None:
        if self._gen is not None:
            self._gen.close()
            self._gen = None


class WebcamSource(FrameSource):
    """A video4linux camera read by a thread that keeps only the newest frame."""

    live = True

    def __init__(self, index: int = 0, size: tuple[int, int] = WEBCAM_SIZE, fps: int = WEBCAM_FPS,
                 max_frames: int | None = None, device: str | None = None):
        import imageio_ffmpeg

        self.max_frames, self._read = max_frames, 0
        self.device = device or f"/dev/video{index}"
        self.name = f"webcam:{index}"
        if not Path(self.device).exists():
            raise ImavatarError(f"{self.name}: no camera at {self.device} (none attached, or not visible here)")
        self.fps, self.size = float(fps), tuple(size)
        params = ["-f", "v4l2", "-framerate", str(fps), "-video_size", f"{size[0]}x{size[1]}"]
        try:
            self._gen = imageio_ffmpeg.read_frames(self.device, input_params=params)
            meta = next(self._gen)
        except (RuntimeError, OSError, StopIteration, ValueError) as err:
            raise ImavatarError(f"{self.name}: cannot open {self.device} ({_last_line(err)}; is another program "
                                "using it?)") from None
        self.size = tuple(int(v) for v in meta["size"])
        self.slot = LatestSlot()
        self._start = time.perf_counter()
        self._count = 0
        self._thread = threading.Thread(target=self._pump, name="webcam", daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        """The reader thread: every frame into the slot, until the camera stops or the source closes."""
        W, H = self.size
        try:
            for raw in self._gen:
                if self.slot.closed:
                    break
                self.slot.put((np.frombuffer(raw, np.uint8).reshape(H, W, 3), self._count, time.perf_counter()))
                self._count += 1
        except (RuntimeError, OSError) as err:
            self.slot.close(f"{self.name}: the camera stopped ({_last_line(err)})")
        finally:
            self._gen.close()  # the generator belongs to this thread: it stops ffmpeg
            self.slot.close()

    @property
    def dropped(self) -> int:
        return self.slot.dropped

    def read(self) -> Captured | None:
        if self.max_frames and self._read >= self.max_frames:
            return None
        t0 = time.perf_counter()
        item = self.slot.take(FIRST_FRAME_TIMEOUT_S)
        if item is None:
            if self.slot.error:
                raise ImavatarError(self.slot.error)
            if not self.slot.closed:
                raise ImavatarError(f"{self.name}: no frame for {FIRST_FRAME_TIMEOUT_S:g} s")
            return None
        image, index, arrival = item
        self._read += 1
        return Captured(image, index, arrival - self._start, arrival, (time.perf_counter() - t0) * 1000)

    def close(self) -> None:
        self.slot.close()
        self._thread.join(timeout=5.0)


def open_frames(text: str, max_frames: int | None = None) -> FrameSource:
    """--source: a video file, 'webcam' (the first camera) or 'webcam:N'."""
    m = WEBCAM.match(str(text))
    if m:
        return WebcamSource(int(m.group(1) or 0), max_frames=max_frames)
    return VideoSource(text, max_frames)
