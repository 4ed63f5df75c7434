"""Progressive, off-thread implicit renders (the nerfstudio-viewer pattern).

The UI thread calls `update(state, camera, moving)` every frame and shows `latest()`.
A worker thread renders the newest request: at the coarsest level while the input moves
(a slider dragged, the camera orbiting, a sequence playing) and, once the input has been
still for `idle_delay` seconds, at each finer level up to the full resolution. The levels
are fixed, or a function of the view's pixel size (the window's `refinement_levels`: 32, 64,
128, then doubling up to the view's own size). A render finer than the coarsest made stale by
new input is interrupted (its cancel event is set); a coarse one is short and is allowed to
finish so a continuous drag still shows images. The worker never touches OpenGL: sources
render on the CPU (or their own device).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable

from .camera import ViewCamera
from .params import AvatarState
from .gpu_renderer import implicit_size
from .source import AvatarSource, ImplicitImage

DEFAULT_LEVELS = (32, 64, 128)  # longer image side of each refinement level; the last is "full"
IDLE_DELAY = 0.25  # seconds without input before refining past the coarse level
Levels = tuple[int, ...]


def refinement_levels(view: tuple[int, int], full: int = DEFAULT_LEVELS[-1], cap: int = 0) -> Levels:
    """Longer sides of the levels for a view of `view` pixels: full / 4, full / 2 and full, then
    doubling, and last the view's longer side itself (or `cap` when smaller, 0 = no cap); no level
    is finer than that last one."""
    top = max(1, max(view) if cap <= 0 else min(max(view), cap))
    levels = {max(8, full // 4), max(8, full // 2), full}
    side = 2 * full
    while side < top:
        levels.add(side)
        side *= 2
    return tuple(sorted({v for v in levels if v < top} | {top}))


def check_levels(levels: Levels) -> Levels:
    levels = tuple(int(v) for v in levels)
    if not levels or list(levels) != sorted(set(levels)) or levels[0] < 1:
        raise ValueError(f"levels must be increasing positive resolutions, got {levels}")
    return levels


@dataclass(frozen=True)
class Job:
    key: tuple
    level: int  # index into the levels
    of: int  # how many levels this request has
    state: AvatarState
    camera: ViewCamera  # at the size of this level
    cancel: threading.Event
    started: list  # [perf_counter time] once the worker takes it


@dataclass(frozen=True)
class Result:
    key: tuple
    level: int
    resolution: tuple[int, int]  # (w, h)
    image: ImplicitImage
    seconds: float  # render time
    final: bool = True  # the last level of its request


def request_key(state: AvatarState, camera: ViewCamera) -> tuple:
    return (state.key(), camera.world_mat.tobytes(), camera.intrinsics.tobytes(), tuple(camera.size))


class ProgressiveImplicit:
    """State machine + worker thread; see the module docstring."""

    def __init__(self, source: AvatarSource, levels: Levels | Callable[[tuple[int, int]], Levels] = DEFAULT_LEVELS,
                 idle_delay: float = IDLE_DELAY, clock: Callable[[], float] = time.monotonic,
                 on_result: Callable[[], None] | None = None):
        """levels: the longer sides, or a function of the view's (w, h) giving them."""
        self._levels_of = levels if callable(levels) else (lambda _, fixed=check_levels(levels): fixed)
        self.source, self.idle_delay, self.clock = source, idle_delay, clock
        self.levels: Levels = () if callable(levels) else check_levels(levels)  # of the newest request
        self.on_result = on_result
        self.available = source.implicit_label is not None
        self._lock = threading.Condition()
        self._pending: Job | None = None
        self._running: Job | None = None
        self._result: Result | None = None
        self._key: tuple | None = None
        self._state: AvatarState | None = None
        self._camera: ViewCamera | None = None
        self._changed_at = 0.0
        self._closed = False
        self.cancelled = 0  # renders interrupted, for the status line and tests
        self.error: str | None = None  # the last render failure, shown in the status
        self._thread = threading.Thread(target=self._work, name="implicit-render", daemon=True)
        if self.available:
            self._thread.start()

    # ------------------------------------------------------------ UI thread
    def update(self, state: AvatarState, camera: ViewCamera, moving: bool) -> None:
        """Tell the renderer what is on screen now; cheap, call once per frame."""
        if not self.available:
            return
        key = request_key(state, camera)
        now = self.clock()
        with self._lock:
            if key != self._key:
                self._key, self._state, self._camera, self._changed_at = key, state.copy(), camera, now
                self.levels = check_levels(self._levels_of(tuple(camera.size)))
            still = not moving and now - self._changed_at >= self.idle_delay
            wanted = self._next_level(key, still)
            if wanted is None:
                return
            running = self._running
            if running is not None:
                if running.key == key and running.level >= wanted:
                    return
                if running.key != key and running.level > 0:
                    running.cancel.set()  # stale and slow: interrupt it
                elif running.key == key:
                    pass  # a coarser render of this very state: let it finish, refine next
            pending = self._pending
            if pending is not None and pending.key == key and pending.level == wanted:
                return
            size = implicit_size(camera.size, self.levels[wanted])
            self._pending = Job(key, wanted, len(self.levels), self._state, camera.resized(size), threading.Event(), [])
            self._lock.notify_all()

    def _next_level(self, key: tuple, still: bool) -> int | None:
        """The level to render next for `key`, or None when nothing more is needed."""
        done = self._result.level if self._result is not None and self._result.key == key else -1
        if not still:
            return 0 if done < 0 else None
        return done + 1 if done + 1 < len(self.levels) else None

    def latest(self) -> Result | None:
        """The newest finished render (possibly of an older state; compare `is_current`)."""
        with self._lock:
            return self._result

    def is_current(self, result: Result | None) -> bool:
        with self._lock:
            return result is not None and result.key == self._key

    def status(self) -> str:
        """'ready WxH px in S s' (the last level shown), 'rendering WxH px (level k/n, S s so far); showing ...'
        while refining, 'waiting', 'unavailable' or 'failed: why'."""
        if not self.available:
            return "unavailable"
        if self.error is not None:
            return f"failed: {self.error}"
        with self._lock:
            job = self._running or self._pending
            res = self._result if self._result is not None and self._result.key == self._key else None
            shown = None if res is None else f"{_size_text(res.resolution)} in {res.seconds:.1f} s"
            if job is not None:
                so_far = f", {time.perf_counter() - job.started[0]:.1f} s so far" if job.started else ""
                text = f"rendering {_size_text(job.camera.size)} (level {job.level + 1}/{job.of}{so_far})"
                return text + (f"; showing {shown}" if shown else "")
            if res is not None:
                return f"ready {shown}" if res.final else shown
            return "waiting"

    def busy(self) -> bool:
        with self._lock:
            return self._running is not None or self._pending is not None

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until no job is pending or running (tests, benchmarks)."""
        end = time.monotonic() + timeout
        with self._lock:
            while self._running is not None or self._pending is not None:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(left)
        return True

    def close(self) -> None:
        with self._lock:
            self._closed = True
            for job in (self._running, self._pending):
                if job is not None:
                    job.cancel.set()
            self._lock.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    # -------------------------------------------------------------- worker
    def _work(self) -> None:
        while True:
            with self._lock:
                while self._pending is None and not self._closed:
                    self._lock.wait()
                if self._closed:
                    return
                job, self._pending = self._pending, None
                self._running = job
                start = time.perf_counter()
                job.started.append(start)
            try:
                image = self.source.render_implicit(job.state.expression, job.state.pose, job.camera, job.cancel)
            except Exception as err:  # a failing render must not kill the UI; report it in the status
                image = None
                self.error = f"{type(err).__name__}: {err}"
            seconds = time.perf_counter() - start
            with self._lock:
                self._running = None
                if image is None or job.cancel.is_set():
                    self.cancelled += int(job.cancel.is_set())
                else:
                    self._result = Result(job.key, job.level, job.camera.size, image, seconds, job.level == job.of - 1)
                self._lock.notify_all()
            if self.on_result is not None:
                self.on_result()


def _size_text(size: tuple[int, int]) -> str:
    return f"{size[0]}x{size[1]} px"
