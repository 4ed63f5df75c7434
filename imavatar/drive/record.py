"""What a drive leaves behind, one entry per source frame:

    DIR/flame_params.json   the driver's fitted parameters in the authors' format (world_mat [I | t],
                            expression, pose, observed keypoints, the identity's shape_params, the camera),
                            so `imavatar render --data DIR` and `imavatar-view --sequence DIR` replay them;
                            with DIR/image/<k>.png (the input frames) and DIR/mask/<k>.png (person masks)
    DIR/retargeted.json     what the avatar received (expression and pose after retargeting and smoothing),
                            in the same format; world_mat and keypoints are the driver frame's
    DIR/timing.json         per-frame milliseconds of each stage, their summary and the frame rate

Frames without a face hold the last fitted frame (frames before the first face, the first one) and say
so (`face_found`). The json files are written whole or not at all (a temporary file renamed over).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..data import images as io
from ..data.format import JSON_NAME, Frame, Sequence, bbox_from_keypoints, write_sequence
from ..data.output import replace_own_folder
from ..errors import ImavatarError
from .driver import DriveStep
from .fit import frame_parameters

MARKER = "drive"  # top-level json key that marks a folder written by `imavatar drive`
RETARGETED = "retargeted.json"
TIMING = "timing.json"
STAGES = ("capture", "detect", "fit", "retarget", "render")
N_SHAPE_MIN = 100  # shape_params are written with at least the format's 100 values


def prepare_out(out: Path, overwrite: bool) -> None:
    """Create the output folder; replace only an earlier drive's, and only with overwrite."""
    replace_own_folder(out, overwrite, out / JSON_NAME, MARKER, "`imavatar drive`")


def write_json(path: Path, data) -> None:
    """JSON written to a temporary file and renamed over `path`: readers never see half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _stats(values: list[float]) -> dict:
    a = np.asarray([v for v in values if v is not None], np.float64)
    if not len(a):
        return {"mean": None, "p50": None, "p95": None}
    return {"mean": float(a.mean()), "p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95))}


def timing_summary(rows: list[dict], wall_s: float) -> dict:
    """Per-stage statistics (milliseconds) over the frames fitted one by one (calibration frames wait for
    the identity's batch fit, so their latency is not the live path's) and the overall frame rate."""
    live = [r for r in rows if not r["calibration"]]
    out = {f"{s}_ms": _stats([r[f"{s}_ms"] for r in live]) for s in STAGES}
    out["capture_to_output_ms"] = _stats([r["capture_to_output_ms"] for r in live])
    out["frames"], out["frames_timed"] = len(rows), len(live)
    out["frames_with_face"] = sum(r["face_found"] for r in rows)
    out["wall_s"] = float(wall_s)
    out["fps"] = len(rows) / wall_s if wall_s > 0 else None
    return out


def _filled(steps: list[DriveStep]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(params [65], keypoints [K, 2]) per step, each frame without them holding the last (before the first
    face: the first) -> the entries of a sequence that has one frame per source frame."""
    first = next((s for s in steps if s.params is not None and s.keypoints is not None), None)
    if first is None:
        raise ImavatarError("drive: no face was found in any frame, nothing to write")
    params, kps, out = first.params, first.keypoints, []
    for s in steps:
        params = s.params if s.params is not None else params
        kps = s.keypoints if s.keypoints is not None else kps
        out.append((params, kps))
    return out


class DriveRecord:
    """Collects the steps of a drive and writes DIR's files (module docstring)."""

    def __init__(self, out: Path, size: tuple[int, int], intrinsics: np.ndarray, meta: dict, images: bool = True):
        """size (W, H) of the source frames; intrinsics [4] normalised; meta: the top-level 'drive' record."""
        self.out, self.size, self.intrinsics, self.meta, self.images = Path(out), size, intrinsics, meta, images
        self.steps: list[DriveStep] = []
        self.rows: list[dict] = []
        self.summary: dict | None = None  # timing_summary, once finished

    def add(self, step: DriveStep, capture_ms: float, render_ms: float, latency_ms: float,
            image: np.ndarray | None = None, mask: np.ndarray | None = None) -> None:
        """One frame's step, its timings and (with images) its input frame and person mask [H, W] uint8."""
        self.steps.append(step)
        self.rows.append({"index": step.index, "time": step.time, "face_found": step.found,
                          "calibration": step.calibration, "capture_ms": capture_ms,
                          "detect_ms": step.ms.get("detect"), "fit_ms": step.ms.get("fit"),
                          "retarget_ms": step.ms.get("retarget"), "render_ms": render_ms,
                          "capture_to_output_ms": latency_ms, "fit_error_px": step.error_px})
        if self.images:
            if image is None or mask is None:
                raise ImavatarError(f"drive record: frame {step.index} needs its image and mask (or images=False)")
            k = len(self.steps)
            io.write_png(self.out / "image" / f"{k}.png", image)
            io.write_png(self.out / "mask" / f"{k}.png", mask)

    def _sequence(self, shape_params: np.ndarray, avatar: bool) -> Sequence:
        W, H = self.size
        scale = np.array([W, H], np.float64)
        frames = []
        for k, (step, (params, kps)) in enumerate(zip(self.steps, _filled(self.steps)), start=1):
            expression, pose, translation = frame_parameters(params)
            if avatar:
                expression, pose = step.expression, step.pose
            world = np.concatenate([np.eye(3), translation[:, None]], 1)
            kp = 2 * np.asarray(kps, np.float64) / scale - 1
            extra = {"time": step.time, "face_found": step.found, "calibration": step.calibration}
            if step.error_px is not None:
                extra["fit_error_px"] = step.error_px
            frames.append(Frame(f"./image/{k}", world, expression, pose, bbox_from_keypoints(kp[:68]), kp, extra))
        return Sequence(root=self.out, frames=frames, intrinsics=self.intrinsics, shape_params=shape_params,
                        extra={MARKER: dict(self.meta, content="retargeted" if avatar else "driver")},
                        json_name=(RETARGETED if avatar else JSON_NAME) + ".tmp")

    def finish(self, shape: np.ndarray, wall_s: float, timing_extra: dict | None = None) -> list[Path]:
        """Write the json files for the frames added so far -> their paths."""
        shape_params = np.zeros(max(N_SHAPE_MIN, len(shape)), np.float32)
        shape_params[:len(shape)] = shape
        paths = []
        for avatar, name in ((False, JSON_NAME), (True, RETARGETED)):
            tmp = write_sequence(self._sequence(shape_params, avatar))
            os.replace(tmp, self.out / name)
            paths.append(self.out / name)
        self.summary = dict(timing_summary(self.rows, wall_s), **(timing_extra or {}))
        write_json(self.out / TIMING, {"summary": self.summary, "frames": self.rows})
        paths.append(self.out / TIMING)
        return paths
