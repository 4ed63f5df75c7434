"""The authors' sequence format: `flame_params.json` + `image/` + `mask/` (1-indexed PNGs).

    <sequence>/flame_params.json   top level: frames, intrinsics, shape_params (+ extra keys)
    <sequence>/image/<k>.png       RGB
    <sequence>/mask/<k>.png        8-bit, foreground > 127
    <sequence>/normal/, depth/, mesh/   optional ground truth of synthetic data
    <sequence>/semantic/<k>.png    optional per-pixel classes (face-parser ids, semantics.py)

Per frame: file_path ("./image/k", no extension), world_mat [3, 4] (world -> camera),
expression [50], pose [15], bbox [4] (x0, y0, x1, y1 in [-1, 1]), flame_keypoints
[68 or 70, 2] in [-1, 1]. Unknown keys are kept verbatim and written back.

Intrinsics are [-fx/S, fy/S, cx/S, cy/S]. Older files store the same four values in
pixels of a 512 x 512 image. The variant is told apart by the principal point: a
normalised principal point inside (or near) the image lies in [-0.5, 1.5]; in pixels
of a 512-image it is > 1.5 unless it sits within 1.5 px of the corner. So: both of
|cx|, |cy| <= 1.5 -> normalised; both > 1.5 -> pixels/512 (divided by 512 on load);
one of each -> error. (The authors' own test, cy > 1, agrees whenever the principal
point lies inside the image.)

Loading validates everything and raises one ImavatarError naming the file and frame;
nothing is skipped.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path, PurePosixPath

import numpy as np

from ..errors import ImavatarError
from ..morphable.spec import N_EXPR, N_POSE
from . import images as io

JSON_NAME = "flame_params.json"
TOP_KEYS = ("frames", "intrinsics", "shape_params")
FRAME_KEYS = ("file_path", "world_mat", "expression", "pose", "bbox", "flame_keypoints")
KEYPOINT_COUNTS = (68, 70)
OLD_INTRINSICS_SIZE = 512.0
PRINCIPAL_LIMIT = 1.5  # |cx|, |cy| above this are pixels, not fractions of the image
RIGID_TOL = 1e-3  # on |R R^T - I| and |det R - 1|; json writers often round to ~6 digits
CHECK_LEVELS = ("none", "header", "full")
EXTRA_FOLDERS = {"normal": ".png", "depth": ".npy"}  # optional per-frame ground truth


@dataclass
class Frame:
    """One frame's entry of flame_params.json (arrays float32)."""

    file_path: str  # "./image/<k>" relative to the sequence folder, no extension
    world_mat: np.ndarray  # [3, 4] world -> camera, OpenGL-like camera axes
    expression: np.ndarray  # [50]
    pose: np.ndarray  # [15] global, neck, jaw, eye_l, eye_r (axis-angle)
    bbox: np.ndarray  # [4] x0, y0, x1, y1 in [-1, 1]
    flame_keypoints: np.ndarray  # [68 or 70, 2] in [-1, 1]
    extra: dict = field(default_factory=dict)  # any other keys, kept verbatim

    @property
    def image_number(self) -> int:
        """k of image/<k>.png (1-indexed in the authors' layout)."""
        return int(PurePosixPath(self.file_path).stem)

    def to_json(self) -> dict:
        out = {
            "file_path": self.file_path,
            "world_mat": np.asarray(self.world_mat, dtype=np.float32).tolist(),
            "expression": np.asarray(self.expression, dtype=np.float32).tolist(),
            "pose": np.asarray(self.pose, dtype=np.float32).tolist(),
            "bbox": np.asarray(self.bbox, dtype=np.float32).tolist(),
            "flame_keypoints": np.asarray(self.flame_keypoints, dtype=np.float32).tolist(),
        }
        out.update(self.extra)
        return out


@dataclass
class Sequence:
    """A sequence folder: its frames, camera intrinsics and where the files are."""

    root: Path
    frames: list[Frame]
    intrinsics: np.ndarray  # [4] normalised [-fx/S, fy/S, cx/S, cy/S]
    shape_params: np.ndarray  # [n_shape] (100 for FLAME; unused by the built-in head)
    extra: dict = field(default_factory=dict)  # other top-level keys, kept verbatim
    intrinsics_variant: str = "normalised"  # or "pixels512" when read from an old file
    notes: list[str] = field(default_factory=list)  # non-fatal remarks found on load
    resolution: tuple[int, int] | None = None  # (H, W) of the images, when they were checked
    json_name: str = JSON_NAME

    @property
    def name(self) -> str:
        return self.root.name

    @property
    def json_path(self) -> Path:
        return self.root / self.json_name

    def __len__(self) -> int:
        return len(self.frames)

    def where(self, i: int) -> str:
        """'<json>: frame i (file_path)' for error messages."""
        return f"{self.json_path}: frame {i} ('{self.frames[i].file_path}')"

    def image_path(self, i: int) -> Path:
        return frame_file(self.root, self.frames[i].file_path, "image", ".png")

    def mask_path(self, i: int) -> Path:
        return frame_file(self.root, self.frames[i].file_path, "mask", ".png")

    def extra_path(self, i: int, folder: str, suffix: str) -> Path:
        """Path of a per-frame extra, e.g. ("normal", ".png") -> normal/<k>.png."""
        return frame_file(self.root, self.frames[i].file_path, folder, suffix)

    def has_folder(self, folder: str) -> bool:
        return (self.root / folder).is_dir()

    def subset(self, positions: list[int]) -> "Sequence":
        return replace(self, frames=[self.frames[p] for p in positions], notes=list(self.notes))

    def to_json(self) -> dict:
        out = {
            "frames": [f.to_json() for f in self.frames],
            "intrinsics": np.asarray(self.intrinsics, dtype=np.float32).tolist(),
            "shape_params": np.asarray(self.shape_params, dtype=np.float32).tolist(),
        }
        out.update(self.extra)
        return out


def frame_file(root: Path, file_path: str, folder: str, suffix: str) -> Path:
    """The file of `folder` that belongs to the frame whose image is `file_path`.

    The authors derive the mask path by replacing 'image' with 'mask'; we replace the
    last path component named 'image' (so a root folder called 'image' is safe).
    """
    parts = list(PurePosixPath(file_path).parts)
    if "image" not in parts[:-1]:
        raise ImavatarError(f"{root / JSON_NAME}: file_path '{file_path}' must point into an 'image' folder "
                            "(e.g. './image/1')")
    j = len(parts) - 2 - parts[:-1][::-1].index("image")
    parts[j] = folder
    stem = PurePosixPath(parts[-1])
    parts[-1] = (stem.stem if stem.suffix.lower() == ".png" else parts[-1]) + suffix
    return root.joinpath(*parts)


# --------------------------------------------------------------------------- parsing
def _array(value, shape: tuple, where: str, key: str) -> np.ndarray:
    """JSON value -> float32 array of `shape` (None = any length), finite."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ImavatarError(f"{where}: field '{key}' must be numbers of shape {list(shape)}") from None
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = [("any" if s is None else s) for s in shape]
        raise ImavatarError(f"{where}: field '{key}' must have shape {want}, got {list(arr.shape)}")
    if not np.isfinite(arr).all():
        raise ImavatarError(f"{where}: field '{key}' contains NaN or inf")
    return arr.astype(np.float32)


def check_rigid(world_mat: np.ndarray, where: str, tol: float = RIGID_TOL) -> None:
    """world_mat [3, 4] must be [R | t] with R orthonormal and det R = +1."""
    R = world_mat[:3, :3].astype(np.float64)
    ortho = np.abs(R @ R.T - np.eye(3)).max()
    det = np.linalg.det(R)
    if ortho > tol or abs(det - 1.0) > tol:
        raise ImavatarError(f"{where}: field 'world_mat' is not a rigid transform "
                            f"(|R R^T - I| = {ortho:.2g}, det R = {det:.4g}; expected an orthonormal R "
                            f"with det +1 within {tol:g})")


def parse_intrinsics(value, where: str) -> tuple[np.ndarray, str]:
    """[-fx/S, fy/S, cx/S, cy/S] (either variant) -> (normalised [4], variant)."""
    intr = _array(value, (4,), where, "intrinsics").astype(np.float64)
    cx, cy = abs(intr[2]), abs(intr[3])
    big = (cx > PRINCIPAL_LIMIT, cy > PRINCIPAL_LIMIT)
    if big[0] != big[1]:
        raise ImavatarError(f"{where}: field 'intrinsics' {intr.tolist()} is ambiguous: cx/S and cy/S "
                            f"must both be fractions of the image (<= {PRINCIPAL_LIMIT}) or both pixels "
                            "of a 512 image (old variant)")
    variant = "pixels512" if big[0] else "normalised"
    if variant == "pixels512":
        intr = intr / OLD_INTRINSICS_SIZE
    if intr[0] == 0 or intr[1] == 0:
        raise ImavatarError(f"{where}: field 'intrinsics' has a zero focal length: {intr.tolist()}")
    return intr.astype(np.float32), variant


def parse_frame(entry, where: str) -> Frame:
    if not isinstance(entry, dict):
        raise ImavatarError(f"{where}: expected a JSON object, got {type(entry).__name__}")
    missing = [k for k in FRAME_KEYS if k not in entry]
    if missing:
        raise ImavatarError(f"{where}: missing key(s) {missing} (each frame needs {list(FRAME_KEYS)})")
    fp = entry["file_path"]
    if not isinstance(fp, str) or not fp:
        raise ImavatarError(f"{where}: field 'file_path' must be a non-empty string like './image/1'")
    try:
        int(PurePosixPath(fp).stem)
    except ValueError:
        raise ImavatarError(f"{where}: field 'file_path' must end in an integer frame number, "
                            f"got '{fp}'") from None
    wm = np.asarray(entry["world_mat"], dtype=object)
    if wm.shape == (4, 4):  # a homogeneous 4x4 is accepted when its last row is [0, 0, 0, 1]
        full = _array(entry["world_mat"], (4, 4), where, "world_mat")
        if not np.allclose(full[3], [0, 0, 0, 1], atol=1e-6):
            raise ImavatarError(f"{where}: field 'world_mat' is 4x4 but its last row is not [0, 0, 0, 1]")
        world_mat = full[:3]
    else:
        world_mat = _array(entry["world_mat"], (3, 4), where, "world_mat")
    check_rigid(world_mat, where)
    kp = _array(entry["flame_keypoints"], (None, 2), where, "flame_keypoints")
    if kp.shape[0] not in KEYPOINT_COUNTS:
        raise ImavatarError(f"{where}: field 'flame_keypoints' must have 68 or 70 points, got {kp.shape[0]}")
    bbox = _array(entry["bbox"], (4,), where, "bbox")
    if not (bbox[2] > bbox[0] and bbox[3] > bbox[1]):
        raise ImavatarError(f"{where}: field 'bbox' must be [x0, y0, x1, y1] with x1 > x0 and y1 > y0, "
                            f"got {bbox.tolist()}")
    return Frame(
        file_path=fp,
        world_mat=world_mat,
        expression=_array(entry["expression"], (N_EXPR,), where, "expression"),
        pose=_array(entry["pose"], (N_POSE,), where, "pose"),
        bbox=bbox,
        flame_keypoints=kp,
        extra={k: v for k, v in entry.items() if k not in FRAME_KEYS},
    )


def _load_json(path: Path):
    if not path.is_file():
        raise ImavatarError(f"{path}: file not found (a sequence folder needs {JSON_NAME})")
    try:
        with open(path, "r", encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as err:
        raise ImavatarError(f"{path}: not valid JSON ({err.msg} at line {err.lineno}, column {err.colno})") from None
    except (UnicodeDecodeError, OSError) as err:
        raise ImavatarError(f"{path}: cannot be read ({err})") from None


def read_sequence(seq_dir: str | Path, json_name: str = JSON_NAME, check_images: str = "header",
                  progress: bool = False) -> Sequence:
    """Read and validate a sequence folder.

    check_images: "none" (json only), "header" (files exist, decodable headers, image and
    mask sizes agree, one resolution per sequence; cheap) or "full" (also decode every pixel).
    """
    if check_images not in CHECK_LEVELS:
        raise ImavatarError(f"read_sequence: check_images must be one of {CHECK_LEVELS}, got '{check_images}'")
    root = Path(seq_dir)
    if not root.is_dir():
        raise ImavatarError(f"{root}: sequence folder not found")
    path = root / json_name
    data = _load_json(path)
    if not isinstance(data, dict):
        raise ImavatarError(f"{path}: expected a JSON object with keys {list(TOP_KEYS)}")
    missing = [k for k in TOP_KEYS if k not in data]
    if missing:
        raise ImavatarError(f"{path}: missing top-level key(s) {missing}")
    if not isinstance(data["frames"], list) or not data["frames"]:
        raise ImavatarError(f"{path}: 'frames' must be a non-empty list, got "
                            f"{'an empty list' if data['frames'] == [] else type(data['frames']).__name__}")
    intrinsics, variant = parse_intrinsics(data["intrinsics"], str(path))
    shape = _array(data["shape_params"], (None,), str(path), "shape_params")
    frames = [parse_frame(e, f"{path}: frame {i} ('{e.get('file_path', '?') if isinstance(e, dict) else '?'}')")
              for i, e in enumerate(data["frames"])]
    seq = Sequence(root=root, frames=frames, intrinsics=intrinsics, shape_params=shape,
                   extra={k: v for k, v in data.items() if k not in TOP_KEYS},
                   intrinsics_variant=variant, json_name=json_name)
    _check_frame_list(seq)
    if variant == "pixels512":
        seq.notes.append("intrinsics are in the old pixels/512 variant; converted to fractions of the image")
    if intrinsics[0] > 0:
        seq.notes.append("intrinsics[0] is positive; the format stores -fx/S, so images would be mirrored")
    n_out = sum(int((np.abs(f.flame_keypoints) > 1).any()) for f in frames)
    if n_out:
        seq.notes.append(f"{n_out} frame(s) have keypoints outside the image ([-1, 1])")
    if check_images != "none":
        seq.resolution = check_files(seq, full=check_images == "full", progress=progress)
    return seq


def _check_frame_list(seq: Sequence) -> None:
    seen: dict[int, int] = {}
    for i, f in enumerate(seq.frames):
        k = f.image_number
        if k in seen:
            raise ImavatarError(f"{seq.where(i)}: image number {k} is also used by frame {seen[k]}")
        seen[k] = i


def check_files(seq: Sequence, full: bool = False, progress: bool = False) -> tuple[int, int]:
    """Check every frame's image, mask and (when their folder exists) extras; -> (H, W)."""
    from tqdm import tqdm

    from . import semantics as sem

    extras = [(d, s) for d, s in {**EXTRA_FOLDERS, sem.FOLDER: sem.SUFFIX}.items() if seq.has_folder(d)]
    size = None
    for i in tqdm(range(len(seq)), desc=f"checking {seq.name}", disable=not progress, leave=False):
        where = seq.where(i)
        if full:
            img_hw = io.read_rgb(seq.image_path(i), where).shape[:2]
            mask_hw = io.read_mask(seq.mask_path(i), where).shape[:2]
        else:
            img_hw = io.image_size(seq.image_path(i), where, "image")
            mask_hw = io.image_size(seq.mask_path(i), where, "mask")
        if mask_hw != img_hw:
            raise ImavatarError(f"{where}: mask {seq.mask_path(i)} is {mask_hw[1]}x{mask_hw[0]} but the image is "
                                f"{img_hw[1]}x{img_hw[0]}")
        if size is None:
            size = img_hw
        elif img_hw != size:
            raise ImavatarError(f"{where}: image is {img_hw[1]}x{img_hw[0]} but earlier frames are "
                                f"{size[1]}x{size[0]} (one resolution per sequence)")
        for folder, suffix in extras:
            p = seq.extra_path(i, folder, suffix)
            hw = _extra_size(p, folder, where, full)
            if hw != img_hw:
                raise ImavatarError(f"{where}: {folder} file {p} is {hw[1]}x{hw[0]} but the image is "
                                    f"{img_hw[1]}x{img_hw[0]}")
    return size


def _extra_size(path: Path, folder: str, where: str, full: bool) -> tuple[int, int]:
    from . import semantics as sem

    if folder == sem.FOLDER:
        return sem.read_semantic(path, where).shape if full else io.image_size(path, where, "semantic map")
    if folder == "depth":
        if full:
            return io.read_depth(path, where).shape
        if not path.is_file():
            raise ImavatarError(f"{where}: depth file {path} not found (the sequence has a depth/ folder)")
        try:
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError, EOFError) as err:
            raise ImavatarError(f"{where}: depth file {path} is not a readable .npy array ({err})") from None
        if arr.ndim != 2:
            raise ImavatarError(f"{where}: depth file {path} must hold an [H, W] array, got {list(arr.shape)}")
        return tuple(arr.shape)
    if full:
        return io.read_normal(path, where).shape[:2]
    return io.image_size(path, where, f"{folder} map")


# --------------------------------------------------------------------------- writing
def write_sequence(seq: Sequence, seq_dir: str | Path | None = None) -> Path:
    """Write flame_params.json (normalised intrinsics) into seq_dir (default seq.root) -> its path.

    Images are separate files; write them with imavatar.data.images.write_png.
    """
    root = Path(seq_dir) if seq_dir is not None else seq.root
    if not seq.frames:
        raise ImavatarError(f"{root / seq.json_name}: refusing to write a sequence without frames")
    data = seq.to_json()
    _require_finite_json(data, root / seq.json_name)
    root.mkdir(parents=True, exist_ok=True)
    path = root / seq.json_name
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f)
        f.write("\n")
    return path


def _require_finite_json(value, path: Path) -> None:
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, float) and not math.isfinite(v):
            raise ImavatarError(f"{path}: refusing to write NaN or inf")
        if isinstance(v, dict):
            stack.extend(v.values())
        elif isinstance(v, (list, tuple)):
            stack.extend(v)


def bbox_from_keypoints(keypoints: np.ndarray, margin: float = 0.1) -> np.ndarray:
    """keypoints [K, 2] in [-1, 1] -> bbox [4] (x0, y0, x1, y1) grown by `margin` x its size, clipped."""
    lo, hi = keypoints.min(0), keypoints.max(0)
    pad = (hi - lo) * margin
    return np.clip(np.concatenate([lo - pad, hi + pad]), -1.0, 1.0).astype(np.float32)


def read_parameters(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Expression [T, 50] and pose [T, 15] of a flame_params.json (or the folder holding one);
    images are not needed (sequences for animation and reenactment)."""
    path = Path(path)
    if path.is_dir():
        folder, name = path, JSON_NAME
    elif path.is_file():
        folder, name = path.parent, path.name
    else:
        raise ImavatarError(f"{path}: sequence not found (expected a flame_params.json or a folder holding one)")
    seq = read_sequence(folder, json_name=name, check_images="none")
    return np.stack([f.expression for f in seq.frames]), np.stack([f.pose for f in seq.frames])
