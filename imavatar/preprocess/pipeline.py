"""`imavatar preprocess`: a video (or image folder) of a person -> an IMAvatar dataset.

    decode -> detect (mediapipe, separate interpreter) -> smoothed square crop -> masks
    -> 68 (+2 iris) keypoints -> fit the morphable head -> <out>/train, <out>/test, preview.png

Frames where no face is found are reported and left out of the json.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ..data import images as io
from ..data.camera import intrinsics_matrix, project
from ..data.format import JSON_NAME, Frame, Sequence, bbox_from_keypoints, write_sequence
from ..data.output import replace_own_folder
from ..errors import ImavatarError
from ..morphable.head import MorphableHead
from ..morphable.spec import HeadSpec
from .crop import crop_image, face_box, points_to_crop, smooth_boxes
from .detect import Detection, find_mediapipe_python, run_detection
from .landmarks import mediapipe_to_ibug
from .masks import clean_mask
from .preview import draw_cell, grid
from .tracking import LandmarkModel, Track, TrackingConfig, fit_landmarks
from .video import Footage, read_footage

MARKER = "preprocess"  # top-level json key that marks a folder written by this command
DEFAULT_FOCAL = 2.4  # fx / S of the crop: a phone camera (~65 deg field of view) framing a head at arm's length


@dataclass
class PreprocessConfig:
    fps: float | None = 25.0  # resample the video to this rate (None: keep the video's)
    resolution: int = 256
    focal: float = DEFAULT_FOCAL  # fx / S = fy / S of the crop, principal point at the centre
    intrinsics: tuple[float, float, float, float] | None = None  # (fx, fy, cx, cy) / S, overrides focal
    test_from: float | None = None  # seconds; None: the last 10% of the kept frames
    max_frames: int | None = None
    max_side: int = 1280  # decoded frames are shrunk to this longer side
    crop_scale: float = 2.0  # crop size / landmark extent
    smooth: float = 3.0  # Gaussian sigma (frames) of the crop box
    preview_cells: int = 12
    tracking: TrackingConfig = field(default_factory=TrackingConfig)

    def normalised_intrinsics(self) -> np.ndarray:
        """[-fx/S, fy/S, cx/S, cy/S] (docs/conventions.md)."""
        if self.intrinsics is not None:
            fx, fy, cx, cy = self.intrinsics
        else:
            fx = fy = self.focal
            cx = cy = 0.5
        if not (fx > 0 and fy > 0):
            raise ImavatarError(f"--focal/--intrinsics: focal lengths must be positive, got fx={fx}, fy={fy}")
        return np.array([-fx, fy, cx, cy], np.float32)


def prepare_out(out: Path, overwrite: bool) -> None:
    """Refuse to clobber a folder this command did not write."""
    replace_own_folder(out, overwrite, out / "train" / JSON_NAME, MARKER, "`imavatar preprocess`")


def split_by_time(times: np.ndarray, test_from: float | None) -> np.ndarray:
    """times [N] (seconds, increasing) -> bool [N], True for test frames."""
    n = len(times)
    if n < 2:
        raise ImavatarError(f"need at least 2 frames with a face for a train and a test sequence, got {n}")
    if test_from is None:
        test = np.zeros(n, bool)
        test[n - max(1, n // 10):] = True
        return test
    test = times >= test_from
    if test.all() or not test.any():
        raise ImavatarError(f"--test-from {test_from:g}: the frames with a face span {times[0]:.2f}..{times[-1]:.2f} s; "
                            "choose a time that leaves frames on both sides")
    return test


@dataclass
class Crops:
    images: np.ndarray  # [M, S, S, 3] uint8
    masks: np.ndarray  # [M, S, S] bool
    keypoints: np.ndarray  # [M, 70, 2] pixels of the crop
    boxes: np.ndarray  # [M, 3] (cx, cy, size) in source pixels


def crop_frames(footage: Footage, det: Detection, keep: np.ndarray, cfg: PreprocessConfig) -> Crops:
    """Crops of the kept frames, the box following the face smoothly over all frames."""
    pts = mediapipe_to_ibug(det.landmarks[..., :2])  # [N, 70, 2] source pixels
    boxes = np.zeros((len(pts), 3))
    for i in np.flatnonzero(keep):
        boxes[i] = face_box(pts[i, :68], cfg.crop_scale)
    boxes = smooth_boxes(boxes, keep, cfg.smooth)[keep]
    S = cfg.resolution
    idx = np.flatnonzero(keep)
    images = np.stack([crop_image(footage.frames[i], b, S, fill=(0, 0, 0)) for i, b in zip(idx, boxes)])
    masks = np.stack([clean_mask(crop_image(det.mask[i], b, S)) for i, b in zip(idx, boxes)])
    kps = np.stack([points_to_crop(pts[i], b, S) for i, b in zip(idx, boxes)])
    return Crops(images, masks, kps.astype(np.float32), boxes)


def write_split(root: Path, positions: np.ndarray, crops: Crops, track: Track, intrinsics: np.ndarray,
                source_index: np.ndarray, times: np.ndarray, meta: dict) -> Sequence:
    S = crops.images.shape[1]
    world = track.world_mats()
    frames = []
    for k, p in enumerate(positions, start=1):
        io.write_png(root / "image" / f"{k}.png", crops.images[p])
        io.write_png(root / "mask" / f"{k}.png", crops.masks[p].astype(np.uint8) * 255)
        kp = 2 * crops.keypoints[p] / S - 1
        frames.append(Frame(file_path=f"./image/{k}", world_mat=world[p], expression=track.expression[p],
                            pose=track.pose[p], bbox=bbox_from_keypoints(kp[:68]), flame_keypoints=kp,
                            extra={"source_frame": int(source_index[p]), "time": float(times[p]),
                                   "fit_error_px": float(track.error_px[p])}))
    seq = Sequence(root=root, frames=frames, intrinsics=intrinsics, shape_params=np.zeros(100, np.float32),
                   extra={MARKER: meta}, resolution=(S, S))
    write_sequence(seq)
    return seq


def render_preview(path: Path, head: MorphableHead, crops: Crops, track: Track, K: np.ndarray,
                   count: int) -> None:
    M = len(crops.images)
    pick = np.unique(np.linspace(0, M - 1, min(count, M)).round().astype(int))
    with torch.no_grad():
        verts = head(torch.from_numpy(track.expression[pick]), torch.from_numpy(track.pose[pick])).vertices
        wm = torch.from_numpy(track.world_mats()[pick])
        uv = project(verts, wm, torch.from_numpy(K).float().expand(len(pick), 3, 3)).numpy()
    faces = head.faces.numpy()
    z = max(1, 256 // crops.images.shape[1])  # small crops are enlarged so the overlay stays legible
    big = lambda img: np.array(Image.fromarray(img).resize((img.shape[1] * z,) * 2, Image.BILINEAR))  # noqa: E731
    cells = [draw_cell(big(crops.images[p]), uv[j] * z, faces, crops.keypoints[p] * z, track.landmarks[p] * z)
             for j, p in enumerate(pick)]
    path.parent.mkdir(parents=True, exist_ok=True)
    grid(cells).save(path)


def preprocess(source: str | Path, out: str | Path, spec: HeadSpec, cfg: PreprocessConfig | None = None,
               mediapipe_python: str | None = None, overwrite: bool = False, progress: bool = True,
               subject: str | None = None) -> dict:
    """Run the whole pipeline; -> a summary (counts, dropped frame indices, fit error, paths, seconds)."""
    cfg = cfg or PreprocessConfig()
    if cfg.resolution < 32:
        raise ImavatarError(f"--res must be >= 32 pixels, got {cfg.resolution}")
    t0 = time.perf_counter()
    out = Path(out)
    intrinsics = cfg.normalised_intrinsics()
    footage = read_footage(source, cfg.fps, cfg.max_frames, cfg.max_side)
    python = find_mediapipe_python(mediapipe_python)
    det = run_detection(footage.frames, python, static=Path(source).is_dir(), progress=progress)
    keep = det.found.copy()
    dropped = np.flatnonzero(~keep)
    if not keep.any():
        raise ImavatarError(f"{source}: no face detected in any of the {len(keep)} frames")
    idx = np.flatnonzero(keep)
    times = footage.times[idx]
    test = split_by_time(times, cfg.test_from)
    prepare_out(out, overwrite)

    crops = crop_frames(footage, det, keep, cfg)
    S = cfg.resolution
    K = intrinsics_matrix(torch.from_numpy(intrinsics), S).numpy()
    head = MorphableHead(spec).float()
    track = fit_landmarks(LandmarkModel(head), crops.keypoints, K, S, cfg.tracking, progress=progress)

    meta = {"source": str(source), "subject": subject or spec.name, "fps": footage.fps, "resolution": S,
            "frames_decoded": int(len(keep)), "frames_without_face": dropped.tolist(),
            "global_rotation": "fixed to zero; the neck carries the head rotation"}
    summary = {"out": str(out), "frames": int(len(keep)), "kept": int(keep.sum()),
               "dropped": dropped.tolist(), "splits": {}, "fit_error_px": float(track.error_px.mean()),
               "fit_error_px_max": float(track.error_px.max())}
    for name, sel in (("train", ~test), ("test", test)):
        pos = np.flatnonzero(sel)
        write_split(out / name, pos, crops, track, intrinsics, idx, times, dict(meta, split=name))
        summary["splits"][name] = {"path": str(out / name), "frames": int(len(pos)),
                                   "seconds": [float(times[pos[0]]), float(times[pos[-1]])]}
    render_preview(out / "preview.png", head, crops, track, K, cfg.preview_cells)
    summary["preview"] = str(out / "preview.png")
    summary["seconds"] = time.perf_counter() - t0
    return summary
