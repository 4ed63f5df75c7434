"""Where the face is in every frame: a first detection pass on the whole frames, a tile
search for faces too small for it, and a second pass on the smoothed square crops.

1. face mesh on the whole frames (landmarks only);
2. frames far from any first-pass face are searched tile by tile (tiles.py);
3. crop boxes from those landmarks, smoothed over time (crop.py);
4. face mesh and person segmentation again on each frame's crop at `resolution`:
   there the face fills half the image, whatever its size in the video, so small faces
   are landmarked at the detector's full resolution and the masks come out sharper;
5. when the boxes from the second pass's landmarks differ from the ones used (frames the
   first pass missed took interpolated boxes), the crops are made and detected once more.

The second pass's landmarks are in crop pixels already, so they go straight into the
dataset; a frame where only the first pass found a face keeps those landmarks, mapped
into the crop. A frame neither pass found is dropped.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ImavatarError
from .crop import crop_image, face_box, points_from_crop, points_to_crop, smooth_boxes
from .detect import run_detection
from .landmarks import mediapipe_keypoints, mediapipe_to_ibug
from .tiles import most_central_hit, search_frames, tile_levels


@dataclass
class DetectConfig:
    resolution: int = 256  # side of the second pass's crops (the face mesh model sees at most ~192 px of face)
    crop_scale: float = 2.0  # crop size / landmark extent
    smooth: float = 3.0  # Gaussian sigma (frames) of the crop box
    search_step: int = 5  # tile search on every k-th frame farther than k frames from a found face
    tile_resolution: int = 256  # tiles are resized to this before detection
    min_tile: float = 96.0  # smallest tile side, source pixels
    tile_levels: int = 3
    max_tiles_per_call: int = 1024  # tiles sent to one detector run (1024 x 256^2 x 3 bytes = 200 MB)
    refine_tol: float = 0.08  # crop again when the second pass's landmarks move a box by more (fraction of its size)


@dataclass
class FaceTrack:
    boxes: np.ndarray  # [N, 3] smoothed crop boxes (cx, cy, size), source pixels
    first: np.ndarray  # [N, 70, 2] first-pass (or tile-search) keypoints, source pixels (0 where none)
    first_found: np.ndarray  # [N] bool
    searched: np.ndarray  # [N] bool, found by the tile search (a subset of first_found)
    crop: np.ndarray  # [N, 70, 2] second-pass keypoints, pixels of the resolution x resolution crop
    crop_found: np.ndarray  # [N] bool
    mask: np.ndarray  # [N, R, R] uint8 person probability x 255 on the crop
    resolution: int  # R
    first_mesh: np.ndarray | None = None  # [N, 478, 2] float32 the face mesh behind `first` (source pixels)
    crop_mesh: np.ndarray | None = None  # [N, 478, 2] float32 the face mesh behind `crop` (crop pixels)

    @property
    def found(self) -> np.ndarray:
        """[N] bool: frames with landmarks from either pass."""
        return self.first_found | self.crop_found

    def first_in_crop(self, res: int) -> np.ndarray:
        """First-pass keypoints mapped into pixels of the res x res crop [N, 70, 2]."""
        return np.stack([points_to_crop(p, b, res) for p, b in zip(self.first, self.boxes)])

    def keypoints(self, res: int, convention: str = "ibug") -> np.ndarray:
        """[N, 70, 2] keypoints in pixels of the res x res crop: the second pass where it found
        the face, else the first pass's; `convention` (landmarks.CONVENTIONS) says which 68 points
        the face mesh is mapped to ('ibug': the stored `first`/`crop`)."""
        if convention == "ibug":
            second = self.crop * (res / self.resolution)
            return np.where(self.crop_found[:, None, None], second, self.first_in_crop(res))
        return mediapipe_keypoints(self.mesh(res, f"map to '{convention}'"), convention)

    def mesh(self, res: int, purpose: str = "use") -> np.ndarray:
        """[N, 478, 2] face-mesh points in pixels of the res x res crop, from the same pass as `keypoints`."""
        if self.first_mesh is None or self.crop_mesh is None:
            raise ImavatarError(f"keypoints: this FaceTrack keeps no face-mesh points to {purpose}")
        second = self.crop_mesh.astype(np.float64) * (res / self.resolution)
        first = np.stack([points_to_crop(p, b, res) for p, b in zip(self.first_mesh, self.boxes)])
        return np.where(self.crop_found[:, None, None], second, first)


def tile_search(frames: list[np.ndarray], python: str, cfg: DetectConfig,
                progress: bool = True) -> list[np.ndarray | None]:
    """Face-mesh points [478, 2] in source pixels of each frame's face, found tile by tile
    (coarse to fine, a level only for the frames still without a face), or None."""
    H, W = frames[0].shape[:2]
    R = cfg.tile_resolution
    result: list[np.ndarray | None] = [None] * len(frames)
    for boxes in tile_levels(H, W, cfg.min_tile, cfg.tile_levels):
        T = len(boxes)
        todo = [i for i, r in enumerate(result) if r is None]
        per_call = max(1, cfg.max_tiles_per_call // T)  # bounds the memory of one detector run
        for c in range(0, len(todo), per_call):
            chunk = todo[c:c + per_call]
            tiles = [crop_image(frames[i], b, R) for i in chunk for b in boxes]
            det = run_detection(tiles, python, static=True, progress=progress, masks=False,
                                desc=f"searching small faces ({T} tiles per frame)")
            mesh = det.landmarks[..., :2].reshape(len(chunk), T, -1, 2)
            found = det.found.reshape(len(chunk), T)
            for j, i in enumerate(chunk):
                src = np.stack([points_from_crop(p, b, R) for p, b in zip(mesh[j], boxes)])  # [T, 478, 2]
                best = most_central_hit(mediapipe_to_ibug(src), found[j], boxes)
                if best is not None:
                    result[i] = src[best]
    return result


def detect_faces(frames: list[np.ndarray], python: str, cfg: DetectConfig | None = None, static: bool = False,
                 progress: bool = True, source: str = "input") -> FaceTrack:
    """frames: N x [H, W, 3] uint8 (one video or image folder, `static` for the latter) -> FaceTrack."""
    cfg = cfg or DetectConfig()
    N = len(frames)
    det = run_detection(frames, python, static=static, progress=progress, masks=False,
                        desc="detecting faces (whole frames)")
    first_mesh = det.landmarks[..., :2].astype(np.float64)  # [N, 478, 2]
    found = det.found.copy()
    searched = np.zeros(N, bool)
    keys = search_frames(found, cfg.search_step)
    if len(keys):
        for i, pts in zip(keys, tile_search([frames[i] for i in keys], python, cfg, progress)):
            if pts is not None:
                first_mesh[i], found[i], searched[i] = pts, True, True
    first = mediapipe_to_ibug(first_mesh)  # [N, 70, 2]
    if not found.any():
        raise ImavatarError(f"{source}: no face detected in any of the {N} frames")
    boxes = crop_boxes(first, found, cfg)
    R = cfg.resolution
    crop_mesh, crop_found, mask = _crop_pass(frames, boxes, python, R, static, progress)
    crop = mediapipe_to_ibug(crop_mesh)
    # boxes interpolated over frames the first pass missed can lag a moving face: when the
    # second pass's own landmarks call for other boxes, crop again once with those
    best = np.where(crop_found[:, None, None], _crops_to_source(crop, boxes, R), first)
    refined = crop_boxes(best, found | crop_found, cfg)
    if box_change(boxes, refined).max() > cfg.refine_tol:
        boxes = refined
        crop_mesh, crop_found, mask = _crop_pass(frames, boxes, python, R, static, progress)
        crop = mediapipe_to_ibug(crop_mesh)
    return FaceTrack(boxes=boxes, first=first, first_found=found, searched=searched, crop=crop,
                     crop_found=crop_found, mask=mask, resolution=R, first_mesh=first_mesh.astype(np.float32),
                     crop_mesh=crop_mesh.astype(np.float32))


def crop_boxes(points: np.ndarray, valid: np.ndarray, cfg: DetectConfig) -> np.ndarray:
    """Keypoints [N, 70, 2] (source pixels; rows of invalid frames ignored), valid [N] -> smoothed boxes [N, 3]."""
    boxes = np.zeros((len(points), 3))
    for i in np.flatnonzero(valid):
        boxes[i] = face_box(points[i, :68], cfg.crop_scale)
    return smooth_boxes(boxes, valid, cfg.smooth)


def box_change(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """How far boxes [N, 3] moved or resized, as a fraction of their size -> [N]."""
    return np.abs(a - b).max(1) / np.minimum(a[:, 2], b[:, 2])


def _crops_to_source(crop: np.ndarray, boxes: np.ndarray, R: int) -> np.ndarray:
    return np.stack([points_from_crop(p, b, R) for p, b in zip(crop, boxes)])


def _crop_pass(frames, boxes, python: str, R: int, static: bool, progress: bool):
    """Face mesh and segmentation on the R x R crops -> face-mesh points [N, 478, 2] crop pixels, found [N], mask [N, R, R]."""
    crops = [crop_image(f, b, R, fill=(0, 0, 0)) for f, b in zip(frames, boxes)]
    det = run_detection(crops, python, static=static, progress=progress, masks=True, desc="detecting faces (crops)")
    return det.landmarks[..., :2].astype(np.float64), det.found, det.mask
