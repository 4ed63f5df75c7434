"""The Driver: one video frame in, the avatar's expression and pose out.

    driver = Driver(driver_head(), K, DriveConfig(), detector=FaceMeshStream())
    for t, frame in frames:
        for step in driver.step(frame, t):      # one per frame; none while calibrating, then all of those
            show(step.expression, step.pose)

Per frame: the face mesh (stream.py, tracking mode) -> 68 (+2) keypoints in the driver head's
convention, and on the built-in topology its other points as dense points (preprocess/dense.py) -> the
per-frame fit (fit.py) from the previous frame -> retargeting (retarget.py) ->
One Euro smoothing (filters.py). A frame without a face keeps the last pose. Without a given
identity the first `identity_frames` frames with a face are held back, fitted together by the
tracker (identity.fit_identity), and then given out at once, marked as calibration frames.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import ImavatarError
from ..preprocess.dense import DenseTable, dense_table, fits_topology
from ..preprocess.landmarks import mediapipe_keypoints
from .filters import OneEuroFilter, OneEuroParams
from .fit import FitConfig, FrameFitter, frame_parameters, frame_vector
from .identity import DriverHead, Identity, fit_identity
from .retarget import Neutral, RetargetConfig, mean_neutral, retarget, zero_neutral


@dataclass
class DriveConfig:
    identity_frames: int = 25
    """frames with a face fitted together for the driver's identity (without --driver-data)"""
    smooth: bool = True
    """One Euro smoothing of what the avatar receives (--no-smooth: the retargeted values as they are)"""
    fit: FitConfig = field(default_factory=FitConfig)
    retarget: RetargetConfig = field(default_factory=RetargetConfig)
    filter: OneEuroParams = field(default_factory=OneEuroParams)

    def check(self) -> "DriveConfig":
        if self.identity_frames < 1:
            raise ImavatarError(f"--identity-frames must be >= 1, got {self.identity_frames}")
        self.fit.check()
        self.retarget.check()
        self.filter.check()
        return self


@dataclass
class DriveStep:
    """One frame's result."""

    index: int  # frame number in the source (0-based)
    time: float  # seconds, the source's clock
    found: bool  # a face was detected in this frame
    keypoints: np.ndarray | None  # [68 or 70, 2] observed, pixels (None: no face)
    params: np.ndarray | None  # [65] the driver's fitted parameters (fit.PARTS order; None before any face)
    expression: np.ndarray  # [50] what the avatar receives
    pose: np.ndarray  # [15]
    error_px: float | None  # RMS reprojection error of the fit (None: no fit this frame)
    calibration: bool  # fitted by the identity's batch fit (given out after it)
    ms: dict = field(default_factory=dict)  # detect, fit, retarget milliseconds

    def driver_parameters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(expression [50], pose [15], translation [3]) of the driver, or None before any face."""
        return None if self.params is None else frame_parameters(self.params)


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


class Driver:
    """See the module docstring."""

    def __init__(self, head: DriverHead, K: np.ndarray, cfg: DriveConfig | None = None,
                 identity: Identity | None = None, detector=None, avatar_neutral: Neutral | None = None,
                 progress: bool = False):
        """K [3, 3]: the source's pixel intrinsics; identity: fixed shape (None: calibrate on the first frames);
        detector: has detect(frame) -> stream.FaceMeshHit (needed by step(), not by step_keypoints());
        progress: a progress bar for the identity's batch fit (seconds; a window runs step() off its UI thread)."""
        self.head, self.K, self.cfg = head, np.asarray(K, np.float64), (cfg or DriveConfig()).check()
        self.progress = progress
        self.detector = detector
        self.avatar_neutral = avatar_neutral or zero_neutral()
        self.dense = self._dense_table()
        self.identity: Identity | None = None
        self.fitter: FrameFitter | None = None
        self.calibration_ms: float | None = None  # the identity's batch fit
        self._pending: list[tuple[int, float, np.ndarray | None, float]] = []
        self._last: np.ndarray | None = None  # [65] the last fitted parameters
        self._filter = OneEuroFilter(self.cfg.filter) if self.cfg.smooth else None
        self._neutral_start: float | None = None
        self._neutral_frames: list[tuple[np.ndarray, np.ndarray]] = []
        self.neutral: Neutral | None = None  # the driver's, once its window has passed
        self.count = 0
        if identity is not None:
            self._use(identity)

    @property
    def calibrating(self) -> bool:
        return self.fitter is None

    def _dense_table(self) -> DenseTable | None:
        """The dense points' table when the fit uses them and the head is on its topology, else None."""
        if self.cfg.fit.dense_weight <= 0 or self.head.convention != "builtin":
            return None
        table = dense_table()
        return table if fits_topology(table, self.head.spec.num_vertices) else None

    def _use(self, identity: Identity, count: int = 70) -> None:
        self.identity = identity
        dense = None if self.dense is None else (self.dense.index, self.dense.weight)
        self.fitter = FrameFitter(identity.landmark_model(dense), self.K, count, self.cfg.fit)

    # ------------------------------------------------------------------ frames in
    def keypoints(self, hit) -> np.ndarray | None:
        """A face-mesh hit -> the driver head's 68 + 2 keypoints [70, 2] pixels (None: no face)."""
        return mediapipe_keypoints(hit.points[:, :2], self.head.convention) if hit.found else None

    def dense_points(self, hit) -> np.ndarray | None:
        """A face-mesh hit -> the dense points [D, 2] pixels the fit uses (None: no face, or none used)."""
        return self.dense.observe(hit.points[:, :2]) if hit.found and self.dense is not None else None

    def step(self, frame: np.ndarray, t: float, index: int | None = None) -> list[DriveStep]:
        """A frame [H, W, 3] uint8 RGB at time t (seconds) -> the steps completed by it."""
        if self.detector is None:
            raise ImavatarError("driver: no face detector given (pass detector=FaceMeshStream())")
        t0 = time.perf_counter()
        hit = self.detector.detect(frame)
        kp, dense = self.keypoints(hit), self.dense_points(hit)
        return self.step_keypoints(kp, t, _ms(t0), index, dense)

    def step_keypoints(self, keypoints: np.ndarray | None, t: float, detect_ms: float = 0.0,
                       index: int | None = None, dense: np.ndarray | None = None) -> list[DriveStep]:
        """Keypoints [70, 2] pixels of a frame at time t (None: no face), its dense points [D, 2] (None: the
        keypoints alone; the identity's batch fit uses the keypoints only) -> the steps completed by it."""
        index = self.count if index is None else int(index)
        self.count += 1
        if self.fitter is None:
            self._pending.append((index, float(t), keypoints, detect_ms))
            if sum(kp is not None for _, _, kp, _ in self._pending) < self.cfg.identity_frames:
                return []
            return self._calibrate()
        t0 = time.perf_counter()
        error = None
        if keypoints is not None:
            fit = self.fitter.fit(keypoints, self._last, dense=dense)
            self._last, error = fit.x, fit.error_px
        ms = {"detect": detect_ms, "fit": _ms(t0)}
        return [self._emit(index, float(t), keypoints, error, False, ms)]

    def _calibrate(self) -> list[DriveStep]:
        t0 = time.perf_counter()
        obs = np.stack([kp for _, _, kp, _ in self._pending if kp is not None])
        identity, track = fit_identity(self.head, obs, self.K, self.cfg.fit.tracking, self.progress)
        self._use(identity, obs.shape[1])
        self.calibration_ms = _ms(t0)
        params = [frame_vector(e, p, tr) for e, p, tr in zip(track.expression, track.pose, track.translation)]
        steps, j = [], 0  # j: the batch fit's frame (the frames with a face, in order)
        for index, t, kp, detect_ms in self._pending:
            error = None
            if kp is not None:
                self._last, error = params[j], float(track.error_px[j])
                j += 1
            steps.append(self._emit(index, t, kp, error, True, {"detect": detect_ms, "fit": 0.0}))
        self._pending = []
        return steps

    # ------------------------------------------------------------------ live controls (a window's panel)
    def restart_neutral(self) -> None:
        """Take the driver's neutral again: the mean over the next neutral_seconds of frames with a face."""
        self.neutral, self._neutral_start, self._neutral_frames = None, None, []

    def set_filter(self, params: OneEuroParams) -> None:
        """New One Euro parameters from the next frame on (the filter keeps its state)."""
        self.cfg.filter = params.check()
        if self._filter is not None:
            self._filter.params = self.cfg.filter

    # ------------------------------------------------------------------ out to the avatar
    def driver_neutral(self) -> Neutral:
        """The driver's neutral: the mean over its first neutral_seconds with a face (while that
        window is still open, the mean so far)."""
        if self.neutral is not None:
            return self.neutral
        if not self._neutral_frames:
            return zero_neutral()
        return mean_neutral(*map(np.stack, zip(*self._neutral_frames)))

    def _observe_neutral(self, t: float, expression: np.ndarray, pose: np.ndarray) -> None:
        if self.neutral is not None:
            return
        if self._neutral_start is None:
            self._neutral_start = t
        if t - self._neutral_start < self.cfg.retarget.neutral_seconds:
            self._neutral_frames.append((expression, pose))
        else:
            self.neutral = self.driver_neutral()

    def _emit(self, index: int, t: float, keypoints, error, calibration: bool, ms: dict) -> DriveStep:
        t0 = time.perf_counter()
        if self._last is None:
            expression, pose = self.avatar_neutral.expression.copy(), self.avatar_neutral.pose.copy()
        else:
            d_expr, d_pose, _ = frame_parameters(self._last)
            if keypoints is not None:
                self._observe_neutral(t, d_expr, d_pose)
            expression, pose = retarget(d_expr, d_pose, self.cfg.retarget, self.driver_neutral(), self.avatar_neutral)
        if self._filter is not None:
            y = self._filter(np.concatenate([expression, pose]), t).astype(np.float32)
            expression, pose = y[:len(expression)], y[len(expression):]
            pose[:3] = 0.0  # the filter never moves what retargeting holds at zero
        ms["retarget"] = _ms(t0)
        return DriveStep(index, t, keypoints is not None, keypoints, None if self._last is None else self._last.copy(),
                         np.asarray(expression, np.float32), np.asarray(pose, np.float32), error, calibration, ms)

    def flush(self) -> list[DriveStep]:
        """At the end of a source: the frames still held for the identity come out, fitted with the faces
        there are (fewer than identity_frames), or with the avatar at its neutral when there is none."""
        if any(kp is not None for _, _, kp, _ in self._pending):
            return self._calibrate()
        steps = [self._emit(i, t, kp, None, True, {"detect": d, "fit": 0.0}) for i, t, kp, d in self._pending]
        self._pending = []
        return steps
