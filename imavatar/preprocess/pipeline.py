"""`imavatar preprocess`: a video (or image folder) of a person -> an IMAvatar dataset.

    decode -> detect (passes.py: whole frames, tile search for small faces, then again on
    the smoothed square crops; mediapipe in a separate interpreter) -> masks -> 68 (+2 iris)
    keypoints and semantic class maps -> fit the morphable head (one shape, per-frame
    expression/pose/translation) -> <out>/train, <out>/test, preview.png and/or preview.mp4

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
from ..data.camera import intrinsics_matrix
from ..data.format import JSON_NAME, Frame, Sequence, bbox_from_keypoints, write_sequence
from ..data.output import replace_own_folder
from ..data.semantics import FOLDER as SEMANTIC_FOLDER, SUFFIX as SEMANTIC_SUFFIX, write_semantic
from ..errors import ImavatarError, check_choices, choice
from ..morphable.flame import with_shape
from ..morphable.head import MorphableHead
from ..morphable.spec import HeadSpec
from ..morphable.subject import SPACE_SUBJECT
from .crop import crop_image
from .dense import dense_table, fits_topology
from .detect import find_mediapipe_python
from .landmarks import CONVENTIONS, keypoint_convention
from .masks import clean_mask
from .overlay import PREVIEW_KINDS, write_previews
from .passes import DetectConfig, FaceTrack, detect_faces
from .semantic import NECK_DEPTH, semantic_classes
from .tracking import LandmarkModel, Track, TrackingConfig, fit_landmarks
from .video import Footage, read_footage

MARKER = "preprocess"  # top-level json key that marks a folder written by this command
DEFAULT_FOCAL = 2.4  # fx / S of the crop: a phone camera (~65 deg field of view) framing a head at arm's length


@dataclass
class PreprocessConfig:
    fps: float | None = 25.0
    """frames per second taken from the video (None: the video's own)"""
    resolution: int = 256
    """crop size in pixels (square)"""
    focal: float = DEFAULT_FOCAL  # fx / S = fy / S of the crop, principal point at the centre
    intrinsics: tuple[float, float, float, float] | None = None  # (fx, fy, cx, cy) / S, overrides focal
    test_from: float | None = None
    """frames from this time on (seconds) form the test sequence (default: the last 10% of the kept frames)"""
    max_frames: int | None = None
    """use only the first N frames"""
    max_side: int = 1280  # decoded frames are shrunk to this longer side
    preview: str = choice("png", PREVIEW_KINDS)
    """png: a grid of a few frames; mp4: every frame as a video; both"""
    preview_cells: int = 12
    n_shape_min: int = 100  # shape_params are written with at least this many values (the format's 100)
    # 'ibug', 'builtin' (calibrated to the built-in head) or 'auto' (by the subject)
    keypoints: str = choice("auto", ("auto",) + CONVENTIONS)
    dense: bool = False
    """fit the built-in head (builtin:space, builtin:0) to all 468 face-mesh points too (calibrated dense
    correspondences), not only the 68 (+2) keypoints, which are written unchanged"""
    neck_depth: float = NECK_DEPTH
    """semantic maps: the neck line (neck skin above, cloth below) this fraction of the face height under the chin"""
    detect: DetectConfig = field(default_factory=DetectConfig)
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
    mesh: np.ndarray | None  # [M, 478, 2] the face-mesh points behind them, pixels of the crop (None: not kept)
    boxes: np.ndarray  # [M, 3] (cx, cy, size) in source pixels
    second_pass: np.ndarray  # [M] bool: keypoints from the detection on the crop (else on the whole frame)
    semantic: np.ndarray  # [M, S, S] uint8 classes of data/semantics.py


def crop_frames(footage: Footage, faces: FaceTrack, keep: np.ndarray, S: int, convention: str = "ibug",
                neck_depth: float = NECK_DEPTH) -> Crops:
    """S x S crops, masks, keypoints (in `convention`) and semantic class maps of the kept frames."""
    idx = np.flatnonzero(keep)
    boxes = faces.boxes[idx]
    images = np.stack([crop_image(footage.frames[i], b, S, fill=(0, 0, 0)) for i, b in zip(idx, boxes)])
    R = faces.resolution
    # the segmentation ran on the R x R crop of the same box: resizing it is cropping at S
    resize = (lambda m: m) if R == S else (lambda m: np.array(Image.fromarray(m).resize((S, S), Image.BILINEAR)))  # noqa: E731
    masks = np.stack([clean_mask(resize(faces.mask[i])) for i in idx])
    kps = faces.keypoints(S, convention)[idx]
    mesh = faces.mesh(S)[idx].astype(np.float32) if faces.crop_mesh is not None else None
    # the same face-mesh points as the keypoints (second pass, else the first's mapped), in crop pixels at S
    semantic = np.stack([semantic_classes(m, None if mesh is None else mesh[j], f"frame {i}", neck_depth)
                         for j, (i, m) in enumerate(zip(idx, masks))])
    return Crops(images, masks, kps.astype(np.float32), mesh, boxes, faces.crop_found[idx].copy(), semantic)


def shape_params_of(track: Track, minimum: int) -> np.ndarray:
    """The fitted shape, zero-padded to at least `minimum` values (the format's 100)."""
    out = np.zeros(max(minimum, len(track.shape)), np.float32)
    out[:len(track.shape)] = track.shape
    return out


def write_split(root: Path, positions: np.ndarray, crops: Crops, track: Track, intrinsics: np.ndarray,
                source_index: np.ndarray, times: np.ndarray, meta: dict, shape_params: np.ndarray) -> Sequence:
    S = crops.images.shape[1]
    world = track.world_mats()
    frames = []
    for k, p in enumerate(positions, start=1):
        io.write_png(root / "image" / f"{k}.png", crops.images[p])
        io.write_png(root / "mask" / f"{k}.png", crops.masks[p].astype(np.uint8) * 255)
        write_semantic(root / SEMANTIC_FOLDER / f"{k}{SEMANTIC_SUFFIX}", crops.semantic[p])
        kp = 2 * crops.keypoints[p] / S - 1
        frames.append(Frame(file_path=f"./image/{k}", world_mat=world[p], expression=track.expression[p],
                            pose=track.pose[p], bbox=bbox_from_keypoints(kp[:68]), flame_keypoints=kp,
                            extra={"source_frame": int(source_index[p]), "time": float(times[p]),
                                   "fit_error_px": float(track.error_px[p]),
                                   "landmark_pass": 2 if crops.second_pass[p] else 1}))
    seq = Sequence(root=root, frames=frames, intrinsics=intrinsics, shape_params=shape_params,
                   extra={MARKER: meta}, resolution=(S, S))
    write_sequence(seq)
    return seq


def shape_note(spec: HeadSpec, shape_dirs: np.ndarray | None, track: Track) -> str:
    """One line on what was fitted of the identity."""
    if shape_dirs is None:
        return (f"head '{spec.name}' has no shape space: identity not fitted (proportions go into the "
                f"expressions; the head size is absorbed by the camera distance); {SPACE_SUBJECT} (the default) "
                "or --flame fits a shape")
    kind = "built-in" if spec.name == SPACE_SUBJECT else "FLAME"
    if len(track.shape) == 0:
        return f"{kind} shape not fitted (mean shape of '{spec.name}')"
    return (f"fitted {len(track.shape)} {kind} shape components of '{spec.name}' "
            f"(|beta| max {float(np.abs(track.shape).max()):.2f}); the overall head size is set by the prior")


def preprocess(source: str | Path, out: str | Path, spec: HeadSpec, cfg: PreprocessConfig | None = None,
               mediapipe_python: str | None = None, overwrite: bool = False, progress: bool = True,
               subject: str | None = None, shape_dirs: np.ndarray | None = None) -> dict:
    """Run the whole pipeline; -> a summary (counts, dropped frame indices, fit error, paths, seconds).

    shape_dirs: [V, S, 3] identity components of `spec` (a FLAME model's, from
    load_flame_shape_space, or the built-in space's, builtin_shape_space) to fit one shape for
    the video; None: the identity stays fixed.
    """
    cfg = cfg or PreprocessConfig()
    if cfg.resolution < 32:
        raise ImavatarError(f"--res must be >= 32 pixels, got {cfg.resolution}")
    if not cfg.neck_depth >= 0:
        raise ImavatarError(f"neck_depth (semantic maps) must be >= 0 (a fraction of the face height), "
                            f"got {cfg.neck_depth}")
    check_choices(cfg)
    t0 = time.perf_counter()
    out = Path(out)
    if out.exists() and not overwrite:
        prepare_out(out, overwrite)  # refuse before the slow part (it only creates or refuses here)
    intrinsics = cfg.normalised_intrinsics()
    footage = read_footage(source, cfg.fps, cfg.max_frames, cfg.max_side)
    python = find_mediapipe_python(mediapipe_python)
    faces = detect_faces(footage.frames, python, cfg.detect, static=Path(source).is_dir(), progress=progress,
                         source=str(source))
    keep = faces.found
    dropped = np.flatnonzero(~keep)
    idx = np.flatnonzero(keep)
    times = footage.times[idx]
    test = split_by_time(times, cfg.test_from)
    prepare_out(out, overwrite)

    S = cfg.resolution
    convention = keypoint_convention(subject or spec.name) if cfg.keypoints == "auto" else cfg.keypoints
    crops = crop_frames(footage, faces, keep, S, convention, cfg.neck_depth)
    K = intrinsics_matrix(torch.from_numpy(intrinsics), S).numpy()
    head = MorphableHead(spec).float()
    table = dense_table() if cfg.dense and convention == "builtin" and faces.crop_mesh is not None else None
    if table is not None and not fits_topology(table, spec.num_vertices):
        table = None  # a fixed person builtin:K (K > 0) has its own mesh: the 68 (+2) points only
    model = LandmarkModel(head, shape_dirs, None if table is None else (table.index, table.weight))
    track = fit_landmarks(model, crops.keypoints, K, S, cfg.tracking, progress=progress,
                          dense=None if table is None else table.observe(crops.mesh),
                          dense_weights=None if table is None else table.reliability())
    shaped = with_shape(spec, shape_dirs[:, :len(track.shape)], track.shape) if shape_dirs is not None else spec
    note = shape_note(spec, shape_dirs, track)

    meta = {"source": str(source), "subject": subject or spec.name, "fps": footage.fps, "resolution": S,
            "keypoints": convention, "dense_points": 0 if table is None else len(table.point),
            "frames_decoded": int(len(keep)), "frames_without_face": dropped.tolist(),
            "global_rotation": "fixed to zero; the neck carries the head rotation",
            "shape": {"fitted": int(len(track.shape)), "note": note},
            "semantic": {"method": "face-mesh oval, eyes and inner lips; neck and cloth split by a neck line",
                         "neck_depth": cfg.neck_depth}}
    err = track.error_px
    summary = {"out": str(out), "frames": int(len(keep)), "kept": int(keep.sum()),
               "dropped": dropped.tolist(), "splits": {}, "fit_error_px": float(err.mean()),
               "fit_error_px_p95": float(np.percentile(err, 95)), "fit_error_px_max": float(err.max()),
               "second_pass": int(crops.second_pass.sum()), "searched": int(faces.searched[idx].sum()),
               "shape_params": track.shape.tolist(), "shape_note": note,
               "dense_points": 0 if table is None else len(table.point)}
    if track.dense_error_px is not None:
        summary["dense_error_px"] = float(track.dense_error_px.mean())
    shape_params = shape_params_of(track, cfg.n_shape_min)
    for name, sel in (("train", ~test), ("test", test)):
        pos = np.flatnonzero(sel)
        write_split(out / name, pos, crops, track, intrinsics, idx, times, dict(meta, split=name), shape_params)
        summary["splits"][name] = {"path": str(out / name), "frames": int(len(pos)),
                                   "seconds": [float(times[pos[0]]), float(times[pos[-1]])]}
    previews = write_previews(out, cfg.preview, MorphableHead(shaped).float(), crops.images, crops.keypoints, track,
                              K, footage.fps, cfg.preview_cells, progress, semantic=crops.semantic)
    summary["previews"] = [str(p) for p in previews]
    summary["seconds"] = time.perf_counter() - t0
    return summary
