"""Who drives: the morphable head the driver's face is fitted with, its identity and the camera.

The identity (shape coefficients) stays fixed while driving. It comes either from a short batch fit
of the first frames with a face (preprocess/tracking.py's tracker, the same as `imavatar preprocess`
runs) or from a preprocessed dataset of the driver (`--driver-data`: its flame_params.json's
shape_params). The camera is a pinhole with its principal point at the frame's centre and the focal
length `focal` x the frame's shorter side (square pixels), or the intrinsics given.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from ..data.camera import intrinsics_matrix
from ..data.locate import open_split, subject_of
from ..errors import ImavatarError
from ..morphable.flame import load_flame_shape_space, with_shape
from ..morphable.head import MorphableHead
from ..morphable.spec import SPACE_SUBJECT, HeadSpec
from ..morphable.subject import resolve_subject
from ..preprocess.crop import face_box
from ..preprocess.landmarks import keypoint_convention
from ..preprocess.tracking import LandmarkModel, Track, TrackingConfig, fit_landmarks
from .fit import CROP_SCALE

DEFAULT_FOCAL = 1.1  # fx / shorter side: a webcam of about 60 degrees across a 4:3 frame
N_SHAPE_FLAME = 100  # FLAME shape components fitted, as `imavatar preprocess` does


@dataclass
class DriverHead:
    """The head the driver is fitted with: a fixed person, or a mean head and its identity space."""

    spec: HeadSpec  # the mean head (or the fixed person)
    shape_dirs: np.ndarray | None  # [V, S, 3] identity components, metres per unit (None: fixed person)
    subject: str  # 'builtin:space', 'builtin:K' or 'flame:PATH'
    shape_prior: float | None = None  # the tracker's prior on beta for this space (None: TrackingConfig's)

    @property
    def convention(self) -> str:
        """The keypoint convention of the head's landmarks (preprocess/landmarks.py)."""
        return keypoint_convention(self.subject)

    @property
    def n_shape(self) -> int:
        return 0 if self.shape_dirs is None else int(self.shape_dirs.shape[1])

    def shaped(self, shape: np.ndarray) -> HeadSpec:
        """The head of coefficients shape [S] (S <= n_shape; a fixed person ignores an all-zero shape)."""
        beta = np.asarray(shape, np.float64).reshape(-1)
        if self.shape_dirs is None:
            if np.abs(beta).max(initial=0.0) > 0:
                raise ImavatarError(f"driver head {self.subject} is a fixed person: it takes no shape_params")
            return self.spec
        return with_shape(self.spec, self.shape_dirs[:, :len(beta)], beta)


def driver_head(subject: str | None = None, flame: str | None = None) -> DriverHead:
    """--driver-subject / --flame -> DriverHead: builtin:space (default) with its identity space,
    builtin:K (fixed), or a FLAME model with its first 100 shape components."""
    if flame is not None:
        spec, dirs = load_flame_shape_space(flame, N_SHAPE_FLAME)
        return DriverHead(spec, dirs, f"flame:{os.path.abspath(flame)}")  # as `imavatar preprocess` records it
    subject = subject or SPACE_SUBJECT
    if subject == SPACE_SUBJECT:
        from ..morphable.builtin.shape_space import FIT_PRIOR, builtin_shape_space

        space = builtin_shape_space()
        return DriverHead(space.head, space.shape_dirs, SPACE_SUBJECT, FIT_PRIOR)
    return DriverHead(resolve_subject(subject), None, subject)


def camera_intrinsics(width: int, height: int, focal: float = DEFAULT_FOCAL) -> np.ndarray:
    """Normalised intrinsics [4] = [-fx/W, fy/H, cx/W, cy/H] (the data format's) of a centred camera
    with fx = fy = focal x min(W, H)."""
    if not (np.isfinite(focal) and focal > 0):
        raise ImavatarError(f"--focal must be a positive number (focal length / shorter frame side), got {focal}")
    f = focal * min(width, height)
    return np.array([-f / width, f / height, 0.5, 0.5], np.float32)


def pixel_intrinsics(intrinsics: np.ndarray, width: int, height: int) -> np.ndarray:
    """Normalised intrinsics [4] -> K [3, 3] in pixels of a width x height frame (K00 < 0)."""
    return intrinsics_matrix(torch.as_tensor(np.asarray(intrinsics, np.float32)), (height, width)).numpy()


@dataclass
class Identity:
    shape: np.ndarray  # [S] the driver's shape coefficients
    spec: HeadSpec  # the driver's head with them baked in
    source: str  # where they came from (for the record)

    def landmark_model(self, dense: tuple[np.ndarray, np.ndarray] | None = None) -> LandmarkModel:
        """dense: (index [D, n], weight [D, n]) extra surface points (preprocess/dense.py), or None."""
        return LandmarkModel(MorphableHead(self.spec).float(), None, dense)


def crop_size(keypoints: np.ndarray) -> float:
    """The residual scale of frames' keypoints [N, 68+, 2]: the median size of the crop preprocess would take."""
    return float(np.median([face_box(k[:68], CROP_SCALE)[2] for k in keypoints]))


def fit_identity(head: DriverHead, keypoints: np.ndarray, K: np.ndarray, cfg: TrackingConfig | None = None,
                 progress: bool = False) -> tuple[Identity, Track]:
    """A batch fit (the tracker) of frames' keypoints [N, 70, 2] (pixels, in time order) -> the identity and
    the frames' Track. A fixed person fits no shape."""
    cfg = cfg or TrackingConfig()
    if head.shape_prior is not None:
        cfg = replace(cfg, shape_prior=head.shape_prior)
    model = LandmarkModel(MorphableHead(head.spec).float(), head.shape_dirs)
    track = fit_landmarks(model, keypoints, K, crop_size(keypoints), cfg, progress=progress)
    return Identity(track.shape, head.shaped(track.shape), f"batch fit of {len(keypoints)} frames"), track


def identity_from_data(head: DriverHead, path: str | Path) -> Identity:
    """The shape_params of a preprocessed dataset of the driver (its train split, or a sequence folder)."""
    split = open_split(path, "train")
    recorded = subject_of(split)
    if recorded is not None and recorded != head.subject:
        raise ImavatarError(f"--driver-data {path}: was fitted with {recorded}, but the driver head is "
                            f"{head.subject}; pass the same head (--driver-subject or --flame)")
    shape = np.asarray(split.sequences[0].shape_params, np.float64)
    extra = shape[head.n_shape:]
    if np.abs(extra).max(initial=0.0) > 0:
        raise ImavatarError(f"--driver-data {path}: shape_params has nonzero values beyond the "
                            f"{head.n_shape} components of {head.subject}")
    shape = shape[:head.n_shape]
    return Identity(shape, head.shaped(shape), f"shape_params of {split.sequences[0].json_path}")
