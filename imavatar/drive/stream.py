"""The caller's side of the streaming face mesh (stream_worker.py): one persistent process, frames
through a pipe, landmarks back, the tracker's state kept between frames.

    with FaceMeshStream() as mesh:
        for frame in frames:                    # [H, W, 3] uint8 RGB
            hit = mesh.detect(frame)            # FaceMeshHit: points [478, 3] pixels, found

The worker reads its standard input until it ends, so closing the pipe (close(), or this process
exiting in any way, SIGKILL included) ends it; close() waits for it and kills it only if it hangs.
"""
from __future__ import annotations

import os
import select
import subprocess
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ImavatarError
from ..preprocess.detect import SETUP_HINT, candidate_pythons
from .stream_worker import HEADER, N_POINTS

WORKER = Path(__file__).with_name("stream_worker.py")
START_TIMEOUT_S = 120.0  # importing mediapipe and loading its models; seconds on a busy machine
MISSING = 3  # the worker's exit status when mediapipe is missing


@dataclass
class FaceMeshHit:
    points: np.ndarray  # [478, 3] float32, x/y in pixels of the frame (zeros when not found)
    found: bool


def _stop(proc: subprocess.Popen, timeout: float) -> None:
    """End a worker: close its input (it exits at the end of input), wait, kill if it hangs."""
    for stream in (proc.stdin, proc.stdout):
        try:
            if stream is not None:
                stream.close()
        except OSError:
            pass
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class FaceMeshStream:
    """A running stream_worker.py; see the module docstring."""

    def __init__(self, python: str | None = None, static: bool = False, start_timeout: float = START_TIMEOUT_S):
        """python: an interpreter with mediapipe (None: $IMAVATAR_MEDIAPIPE_PYTHON, this one, .venv-preprocess,
        the first that starts); static: every frame on its own, without tracking."""
        if python is not None and not Path(python).exists():
            raise ImavatarError(f"--mediapipe-python {python}: file not found")
        tried = [python] if python is not None else candidate_pythons()
        self._err = tempfile.TemporaryFile(mode="w+", prefix="imavatar-stream-")
        self.proc = None
        try:
            for candidate in tried:
                self.proc = self._start(candidate, static, start_timeout)
                if self.proc is not None:
                    self.python = candidate
                    break
        except BaseException:
            self._err.close()
            raise
        if self.proc is None:
            self._err.close()
            where = f"{python} cannot import mediapipe" if python else "no interpreter with mediapipe was found"
            raise ImavatarError(f"face mesh: {where}; {SETUP_HINT}")
        self._finalizer = weakref.finalize(self, _stop, self.proc, 5.0)
        self.frames = 0

    def _start(self, python: str, static: bool, timeout: float) -> subprocess.Popen | None:
        """A started worker, or None when `python` lacks mediapipe."""
        env = dict(os.environ, GLOG_minloglevel="2", TF_CPP_MIN_LOG_LEVEL="2")
        proc = subprocess.Popen([python, str(WORKER)] + (["--static"] if static else []), stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=self._err, env=env)
        ready, _, _ = select.select([proc.stdout], [], [], timeout)
        magic = proc.stdout.read(4) if ready else b""
        if magic == b"RDY1":
            return proc
        _stop(proc, 5.0)
        if proc.returncode == MISSING:
            return None
        why = "did not start in time" if not ready else f"stopped with exit status {proc.returncode}"
        raise ImavatarError(f"face mesh worker ({python} {WORKER.name}) {why}: {self._last_error()}")

    def _last_error(self) -> str:
        self._err.seek(0)
        lines = [ln for ln in self._err.read().splitlines() if ln.strip()]
        return lines[-1] if lines else "no message"

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self, n: int) -> bytes:
        buf = bytearray(n)
        view, got = memoryview(buf), 0
        while got < n:
            k = self.proc.stdout.readinto(view[got:])
            if not k:
                self._died()
            got += k
        return bytes(buf)

    def _died(self):
        try:
            rc = self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            rc = "none (still running)"
        raise ImavatarError(f"face mesh worker stopped (exit status {rc}): {self._last_error()}")

    def _send(self, data) -> None:
        try:
            self.proc.stdin.write(data)
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            self._died()

    def _check_open(self) -> None:
        if self.proc is None:
            raise ImavatarError("face mesh: the worker is closed")

    def detect(self, frame: np.ndarray) -> FaceMeshHit:
        """frame [H, W, 3] uint8 RGB -> its face mesh (tracked from the previous frame's face)."""
        self._check_open()
        img = np.ascontiguousarray(frame, dtype=np.uint8)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ImavatarError(f"face mesh: frame {self.frames} must be [H, W, 3] uint8, got {list(img.shape)}")
        H, W = img.shape[:2]
        self._send(HEADER.pack(b"FRM1", self.frames, H, W))
        self._send(memoryview(img).cast("B"))
        kind, fid, found, _ = HEADER.unpack(self._read(HEADER.size))
        if kind != b"RES1" or fid != self.frames:
            raise ImavatarError(f"face mesh worker: unexpected reply to frame {self.frames} ({kind!r}, id {fid})")
        points = np.frombuffer(self._read(N_POINTS * 3 * 4), np.float32).reshape(N_POINTS, 3).copy()
        self.frames += 1
        return FaceMeshHit(points, bool(found))

    def segment_last(self) -> np.ndarray:
        """The person segmentation of the last frame given to detect(): [H, W] uint8 probability x 255."""
        self._check_open()
        if self.frames == 0:
            raise ImavatarError("face mesh: segment_last() before any frame")
        self._send(HEADER.pack(b"SEG1", self.frames - 1, 0, 0))
        kind, fid, H, W = HEADER.unpack(self._read(HEADER.size))
        if kind != b"MSK1" or fid != self.frames - 1:
            raise ImavatarError(f"face mesh worker: unexpected reply to the mask of frame {self.frames - 1} "
                                f"({kind!r}, id {fid})")
        return np.frombuffer(self._read(H * W), np.uint8).reshape(H, W).copy()

    def close(self) -> None:
        """End the worker (idempotent): close its input, wait for it to exit, kill it if it hangs."""
        if self.proc is not None:
            self._finalizer()
            self._err.close()
            self.proc = None

    def __enter__(self) -> "FaceMeshStream":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

