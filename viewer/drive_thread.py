"""The live driver behind the window: capture, face mesh, fit and retargeting in a background thread,
so the render loop never waits for detection.

    session = open_drive(args)                 # the source and the face mesh open here: errors before a window
    session.start()
    ...  got = session.newest()                # each window frame, never blocks: a DriveFrame or None
    session.close()                            # ends the thread and the mediapipe process

The thread hands over only the newest result (imavatar.drive.sources.LatestSlot): when the window draws
slower than the driver steps, older results are skipped, never queued. A video file plays at its own rate
(Paced), every frame in order; a webcam gives its newest frame. Controls from the panel (mode, expression
scale, filter, neutral) are queued and applied by the thread between frames, so the Driver is only ever
touched by one thread. `drive_steps` is the loop shared with the headless mode (viewer/drive_headless.py).
"""
from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterator

import numpy as np

from imavatar.errors import ImavatarError

MAX_LATE_S = 0.25  # a video frame later than this (a stall: the identity's fit) restarts the pacing from it
JOIN_TIMEOUT_S = 5.0  # closing: how long the thread may take to finish its frame (an identity fit: seconds)
EMA = 0.1  # weight of the newest sample in the shown rates and timings
STAGES = ("capture", "detect", "fit", "retarget")


@dataclass
class DriveFrame:
    """One driver step, as the window receives it."""

    step: object  # imavatar.drive.driver.DriveStep
    image: np.ndarray  # [H, W, 3] uint8 the source frame of the step
    arrival: float  # time.perf_counter() of its capture: where capture-to-photon latency starts
    capture_ms: float


def drive_steps(frames, driver, stop=lambda: False) -> Iterator[tuple[object, object]]:
    """Every step of a source in order, with the Captured frame it came from -> (DriveStep, Captured).
    Frames held for the identity's batch fit come out with the frame that completes it; at the end of the
    source the driver is flushed. stop() is asked before each frame (frames without a step yield nothing)."""
    held = {}
    while not stop():
        cap = frames.read()
        steps = driver.step(cap.image, cap.time, cap.index) if cap is not None else driver.flush()
        if cap is not None:
            held[cap.index] = cap
        for step in steps:
            yield step, held.pop(step.index)
        if cap is None:
            return


class Paced:
    """A video file played at its own rate: read() waits until a frame is due on the wall clock (a
    window shows a file as a camera would give it); its arrival is when it became due. After a stall
    (more than MAX_LATE_S late) the playback goes on at its rate from the late frame, without catching up."""

    def __init__(self, frames):
        self.frames, self.name, self.size, self.fps = frames, frames.name, frames.size, frames.fps
        self._start: float | None = None  # wall clock of the source's time 0

    def read(self):
        cap = self.frames.read()
        if cap is None:
            return None
        now = time.perf_counter()
        if self._start is None or now - (self._start + cap.time) > MAX_LATE_S:
            self._start = now - cap.time
        due = self._start + cap.time
        if due > now:
            time.sleep(due - now)
        return replace(cap, arrival=max(due, now))

    def resume(self) -> None:
        """After a pause: the next frame follows on from now."""
        self._start = None

    def close(self) -> None:
        self.frames.close()


@dataclass
class DriveOptions:
    """What the window's driver is built from (viewer/drive_options.py parses them)."""

    source: str  # webcam, webcam:N or a video file
    config: object  # imavatar.drive.driver.DriveConfig
    driver_subject: str | None = None
    driver_data: str | None = None
    focal: float | None = None
    mediapipe_python: str | None = None


def open_driver(options: DriveOptions, frames, mesh):
    """The Driver of a source (its camera and the driver's head) -> (Driver, intrinsics [4] normalised, head)."""
    from imavatar.drive.driver import Driver
    from imavatar.drive.identity import (DEFAULT_FOCAL, camera_intrinsics, driver_head, identity_from_data,
                                         pixel_intrinsics)

    head = driver_head(options.driver_subject)
    identity = identity_from_data(head, options.driver_data) if options.driver_data else None
    W, H = frames.size
    intrinsics = camera_intrinsics(W, H, options.focal or DEFAULT_FOCAL)
    driver = Driver(head, pixel_intrinsics(intrinsics, W, H), options.config, identity, detector=mesh)
    return driver, intrinsics, head


class DriveSession:
    """The background thread and what the window reads from it (module docstring)."""

    def __init__(self, frames, mesh, driver, intrinsics: np.ndarray, meta: dict):
        from imavatar.drive.sources import LatestSlot

        self.frames, self.mesh, self.driver = frames, mesh, driver
        self.intrinsics, self.meta = intrinsics, meta
        self.live = bool(getattr(frames, "live", False))
        self.source = frames if self.live else Paced(frames)
        self.slot = LatestSlot()
        self._commands: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._resume = threading.Event()
        self._resume.set()
        self._thread = threading.Thread(target=self._run, name="drive", daemon=True)
        self._record_lock = threading.Lock()
        self.on_result = None  # called by the thread after each new step (the window: wake the render loop)
        self.record = None  # imavatar.drive.record.DriveRecord while recording
        self._record_start = 0.0
        # what the panel shows (written by the thread, read by the window: plain floats and strings)
        self.steps = 0
        self.fps = 0.0
        self.ms = {s: 0.0 for s in STAGES}
        self.error: str | None = None
        self.ended = False
        self._last_step: float | None = None

    # ------------------------------------------------------------------ the thread
    def start(self) -> "DriveSession":
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            for step, cap in drive_steps(self.source, self.driver, self._gate):
                self.publish(step, cap)
        except Exception as err:  # shown in the panel and the status; the window goes on with the last pose
            if not self._stop.is_set():  # closing breaks the pipe under a frame in flight: no error then
                self.error = str(err) if isinstance(err, ImavatarError) else f"{type(err).__name__}: {err}"
        finally:
            self.ended = True
            self.slot.close()
            wake = self.on_result  # the window shows that the source ended
            if wake is not None:
                wake()

    def _gate(self) -> bool:
        """Before each frame: the panel's commands, the wait while paused -> whether to stop."""
        while not self._resume.is_set() and not self._stop.is_set():
            self._resume.wait(0.05)
            self._apply_commands()
        self._apply_commands()
        return self._stop.is_set()

    def _apply_commands(self) -> None:
        while True:
            try:
                command = self._commands.get_nowait()
            except queue.Empty:
                return
            command(self.driver)

    def publish(self, step, cap) -> None:
        """A step done: its timings, the recording, and the slot the window takes it from."""
        now = time.perf_counter()
        if self._last_step is not None and not step.calibration:
            rate = 1.0 / max(now - self._last_step, 1e-6)
            self.fps = rate if not self.fps else (1 - EMA) * self.fps + EMA * rate
        self._last_step = now
        if not step.calibration:
            for stage, ms in dict(step.ms, capture=cap.capture_ms).items():
                if stage in self.ms:
                    self.ms[stage] = (1 - EMA) * self.ms[stage] + EMA * ms if self.steps else ms
        self.steps += 1
        with self._record_lock:
            if self.record is not None:  # the window's photon time is unknown here: output = handed over
                self.record.add(step, cap.capture_ms, None, (now - cap.arrival) * 1000)
        self.slot.put(DriveFrame(step, cap.image, cap.arrival, cap.capture_ms))
        wake = self.on_result
        if wake is not None:
            wake()

    # ------------------------------------------------------------------ the window's side
    def newest(self) -> DriveFrame | None:
        """The newest step not taken yet (None: nothing new); never waits."""
        return self.slot.take(0)

    @property
    def paused(self) -> bool:
        return not self._resume.is_set()

    def set_paused(self, paused: bool) -> None:
        if paused:
            self._resume.clear()
        else:
            if isinstance(self.source, Paced):
                self.source.resume()
            self._resume.set()

    def send(self, command) -> None:
        """command(driver), run by the thread before its next frame."""
        self._commands.put(command)

    def restart_neutral(self) -> None:
        self.send(lambda d: d.restart_neutral())

    def set_mode(self, mode: str) -> None:
        self.send(lambda d: setattr(d.cfg.retarget, "mode", mode))

    def set_expression_scale(self, scale: float) -> None:
        self.send(lambda d: setattr(d.cfg.retarget, "expression_scale", float(scale)))

    def set_filter(self, min_cutoff: float, beta: float) -> None:
        params = replace(self.driver.cfg.filter, min_cutoff=float(min_cutoff), beta=float(beta)).check()
        self.send(lambda d: d.set_filter(params))

    @property
    def calibrating(self) -> bool:
        return self.driver.calibrating

    @property
    def worker_pid(self) -> int | None:
        return self.mesh.proc.pid if self.mesh.proc is not None else None

    # ------------------------------------------------------------------ recording
    def start_recording(self, folder: Path) -> Path:
        """Record every step from now on into `folder` (a new drive folder) -> the folder."""
        from imavatar.drive.record import DriveRecord, prepare_out

        prepare_out(Path(folder), False)
        record = DriveRecord(Path(folder), tuple(self.frames.size), self.intrinsics, self.meta, images=False)
        with self._record_lock:
            self.record, self._record_start = record, time.perf_counter()
        return Path(folder)

    def stop_recording(self) -> list[Path]:
        """Write what was recorded -> the files (retargeted.json is what `imavatar-view --sequence` replays)."""
        with self._record_lock:
            record, self.record = self.record, None
        if record is None:
            return []
        if not record.steps:
            raise ImavatarError(f"recording {record.out}: no frame was driven while recording")
        return record.finish(self.driver.identity.shape, time.perf_counter() - self._record_start,
                             {"worker_python": self.mesh.python})

    # ------------------------------------------------------------------ the end
    def close(self) -> None:
        """Stop the thread, the source and the face-mesh process (idempotent); a recording in progress is
        written first."""
        self._stop.set()
        self._resume.set()
        self.on_result = None  # the window may be gone by the time a late step is done
        try:
            if self.record is not None:
                self.stop_recording()
        finally:
            if self.live:  # a webcam read waits on its camera thread: closing the camera ends the wait
                self.frames.close()
            if self._thread.is_alive():
                self._thread.join(JOIN_TIMEOUT_S)
            self.mesh.close()  # the worker exits at the end of its input, even if the thread is still fitting
            if not self._thread.is_alive():  # a generator in use by the thread cannot be closed from here
                self.frames.close()


def open_drive(options: DriveOptions, avatar: str) -> DriveSession:
    """Open the source, the face mesh and the driver (not started): a missing camera or mediapipe fails here,
    with the drive command's one-line errors, before any window opens."""
    from imavatar.drive.sources import open_frames
    from imavatar.drive.stream import FaceMeshStream

    frames = open_frames(options.source)
    try:
        mesh = FaceMeshStream(options.mediapipe_python)
    except BaseException:
        frames.close()
        raise
    try:
        driver, intrinsics, head = open_driver(options, frames, mesh)
    except BaseException:
        mesh.close()
        frames.close()
        raise
    cfg = options.config
    meta = {"source": frames.name, "avatar": avatar, "driver_subject": head.subject, "keypoints": head.convention,
            "identity": options.driver_data or "batch fit", "mode": cfg.retarget.mode,
            "expression_scale": cfg.retarget.expression_scale, "smooth": cfg.smooth, "recorded_by": "imavatar-view",
            "global_rotation": "fixed to zero; the neck carries the head rotation"}
    return DriveSession(frames, mesh, driver, intrinsics, meta)
