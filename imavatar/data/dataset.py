"""A torch Dataset of frames: image, mask, camera, expression, pose, keypoints.

Images are resized once to the requested resolution and kept as uint8 (masks as
bool) in memory; each item converts its frame to float tensors, so memory grows
with 3-4 bytes per pixel and frame rather than 12+. With cache=False every item
reads its files again, which keeps very long videos bounded in memory; the default
("auto") caches only when the whole split fits in `cache_budget_gb`.
"""
from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import ImavatarError
from . import images as io
from . import semantics as sem
from .camera import intrinsics_matrix
from .format import EXTRA_FOLDERS, Sequence
from .splits import Split, split_from_sequences

CACHE_BUDGET_GB = 2.0  # "auto" caching keeps at most this much decoded frame data in memory
EXTRA_BYTES = {"normal": 3, "depth": 4, sem.FOLDER: 1}  # per pixel, as cached


def _size(resolution) -> tuple[int, int] | None:
    if resolution is None:
        return None
    if isinstance(resolution, int):
        resolution = (resolution, resolution)
    h, w = (int(r) for r in resolution)
    if h <= 0 or w <= 0:
        raise ImavatarError(f"dataset: resolution must be positive, got {resolution}")
    return h, w


class FrameDataset(Dataset):
    """Frames of a split, each as a dict of tensors (see __getitem__)."""

    def __init__(self, split: Split | Sequence | list[Sequence], resolution: int | tuple[int, int] | None = None,
                 cache: bool | str = "auto", white_background: bool = True, load_extras: bool = True,
                 progress: bool = True, cache_budget_gb: float = CACHE_BUDGET_GB, load_semantic: bool = True):
        """resolution: S or (H, W) of the returned images (None: each sequence's own).
        cache: True (decode every frame once, keep uint8), False (decode on access) or
        "auto" (cache when `cache_bytes()` <= cache_budget_gb).
        white_background: paint pixels outside the mask white, as the authors' loader does.
        load_extras: also return normal/ and depth/ ground truth where the folders exist.
        load_semantic: also return the semantic/ classes where the folder exists (training priors by class)."""
        if isinstance(split, Sequence):
            split = split_from_sequences([split])
        elif isinstance(split, list):
            split = split_from_sequences(split)
        if len(split) == 0:
            raise ImavatarError("dataset: the split has no frames")
        self.split = split
        self.size = _size(resolution)
        self.white_background = white_background
        self.extras = [[d for d in EXTRA_FOLDERS if load_extras and seq.has_folder(d)]
                       + ([sem.FOLDER] if load_semantic and seq.has_folder(sem.FOLDER) else [])
                       for seq in split.sequences]
        self._cache: dict[tuple[int, int], dict] | None = None
        if cache == "auto":
            cache = self.cache_bytes() <= cache_budget_gb * 2 ** 30
        elif not isinstance(cache, bool):
            raise ImavatarError(f"dataset: cache must be True, False or 'auto', got {cache!r}")
        self.cached = cache
        if cache:
            from tqdm import tqdm
            self._cache = {}
            for key in tqdm(dict.fromkeys(split.items), desc="loading frames", disable=not progress, leave=False):
                self._cache[key] = self._load(*key)

    def __len__(self) -> int:
        return len(self.split)

    def cache_bytes(self) -> int:
        """Memory the decoded uint8 cache of every frame would take."""
        total = 0
        for s, n in zip(*np.unique([s for s, _ in self.split.items], return_counts=True)):
            H, W = self.output_size(int(s))
            total += int(n) * H * W * (4 + sum(EXTRA_BYTES[d] for d in self.extras[int(s)]))
        return total

    def output_size(self, s: int) -> tuple[int, int]:
        """(H, W) of the items of sequence s."""
        seq = self.split.sequences[s]
        if self.size is not None:
            return self.size
        if seq.resolution is None:
            seq.resolution = io.image_size(seq.image_path(0), seq.where(0))
        return seq.resolution

    def _load(self, s: int, f: int) -> dict:
        """Decoded, resized, still compact (uint8 / bool / float32 depth) arrays of one frame."""
        seq = self.split.sequences[s]
        where = seq.where(f)
        rgb = io.read_rgb(seq.image_path(f), where)
        mask = io.read_mask(seq.mask_path(f), where)
        if mask.shape != rgb.shape[:2]:
            raise ImavatarError(f"{where}: mask is {mask.shape[1]}x{mask.shape[0]} but the image is "
                                f"{rgb.shape[1]}x{rgb.shape[0]}")
        size = self.output_size(s)
        out = {"rgb": io.resize_rgb(rgb, size), "mask": io.resize_mask(mask, size)}
        for folder in self.extras[s]:
            if folder == sem.FOLDER:
                path = seq.extra_path(f, folder, sem.SUFFIX)
                arr = sem.read_semantic(path, where)
            else:
                path = seq.extra_path(f, folder, EXTRA_FOLDERS[folder])
                arr = io.read_normal(path, where) if folder == "normal" else io.read_depth(path, where)
            if arr.shape[:2] != rgb.shape[:2]:
                raise ImavatarError(f"{where}: {folder} file {path} is {arr.shape[1]}x{arr.shape[0]} but the image "
                                    f"is {rgb.shape[1]}x{rgb.shape[0]}")
            out[folder] = io.resize_nearest(arr, size)
        return out

    def __getitem__(self, idx: int) -> dict:
        """-> image [H, W, 3] float in [0, 1], mask [H, W] bool, intrinsics [4], K [3, 3] (pixels of
        this resolution), world_mat [3, 4], expression [50], pose [15], keypoints [68|70, 2] in [-1, 1],
        bbox [4] (x0, y0, x1, y1 in pixels), index, image_number, sequence (name);
        where present normal [H, W, 3] (camera frame, 0 on background), normal_mask [H, W],
        depth [H, W] (0 on background), semantic [H, W] uint8 (classes of data/semantics.py)."""
        if not 0 <= idx < len(self):
            raise IndexError(idx)
        s, f = self.split.items[idx]
        seq = self.split.sequences[s]
        frame = seq.frames[f]
        arrays = self._cache[(s, f)] if self._cache is not None else self._load(s, f)
        H, W = arrays["mask"].shape
        image = torch.from_numpy(arrays["rgb"]).float() / 255.0
        mask = torch.from_numpy(arrays["mask"].copy())  # items never alias the cache
        if self.white_background:
            image = torch.where(mask[..., None], image, torch.ones_like(image))
        t = lambda a: torch.tensor(np.asarray(a))  # noqa: E731  (a copy: items never alias the sequence)
        intr = t(seq.intrinsics)
        bbox = (t(frame.bbox) + 1) * 0.5 * torch.tensor([W, H, W, H], dtype=torch.float32)
        item = {
            "image": image,
            "mask": mask,
            "intrinsics": intr,
            "K": intrinsics_matrix(intr, (H, W)),
            "world_mat": t(frame.world_mat),
            "expression": t(frame.expression),
            "pose": t(frame.pose),
            "keypoints": t(frame.flame_keypoints),
            "bbox": bbox,
            "index": torch.tensor(idx),
            "image_number": torch.tensor(frame.image_number),
            "sequence": seq.name,
        }
        if "normal" in arrays:
            n, valid = io.decode_normals(arrays["normal"])
            item["normal"], item["normal_mask"] = torch.from_numpy(n), torch.from_numpy(valid)
        if "depth" in arrays:
            item["depth"] = torch.from_numpy(np.array(arrays["depth"], dtype=np.float32))
        if sem.FOLDER in arrays:
            item["semantic"] = torch.from_numpy(np.array(arrays[sem.FOLDER], dtype=np.uint8))
        return item
