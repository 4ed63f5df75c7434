"""The synthetic benchmark: a morphable head rendered along train/test trajectories.

    <out>/train/  speech-like sequence (mild expressions, small jaw and neck motion)
    <out>/test/   stronger expressions, jaw and neck beyond the training range, + mesh/<k>.ply

Each is a sequence in the authors' format (format.py) with GT normal/<k>.png,
depth/<k>.npy and the true semantic classes semantic/<k>.png (semantics.py), and per frame the extra keys expression_norm, jaw_magnitude and
neck_magnitude. The same seed gives the same bytes on the same machine.

With detail "full" the rendered subject is the head plus identity, skin relief and hair
(morphable/detail.py), and every GT (images, normals, depth, meshes, keypoints) is of that
subject; the sequences still name the base head as their subject, as a tracker's output
would, so training starts from a template that lacks the detail. Detail "none" renders the
head itself, exactly as before detail existed. Detail "volume" adds what no template has
(morphable/volume.py): hair centimetres thick (a bob, a bun or hair to the shoulders), sometimes a
beard, and a torso with a collar; it is framed wider (VOLUME_FILL) so the shoulders are in the frame.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..errors import ImavatarError, check_choices, choice
from ..morphable.detail import DETAIL_LEVELS, DetailedHead, subject_seed
from ..morphable.head import MorphableHead
from ..morphable.volume import VolumeSubject, subject_labels
from . import semantics as sem
from ..morphable.spec import HeadSpec
from . import images as io
from .camera import DEFAULT_DISTANCE, default_world_mat, intrinsics_matrix, pixels_to_keypoints, project
from .format import JSON_NAME, Frame, Sequence, bbox_from_keypoints, write_sequence
from .albedo import DenseAlbedo, write_albedo
from .output import replace_own_folder
from .gt_render import MeshRasterizer
from .trajectory import MotionConfig, extrapolation_trajectory, magnitudes, train_trajectory

MARKER = "synthetic"  # top-level json key that marks a folder written by this generator
SYNTH_DETAIL = DETAIL_LEVELS + ("volume",)
TEXTURES = ("procedural", "photo")
VOLUME_FILL = 0.75  # a volume subject's frame is the head's at fill x this: shoulders and hair fit


@dataclass
class SynthConfig:
    resolution: int = 128
    """image size in pixels (square)"""
    train_frames: int = 300
    """frames of the training sequence"""
    test_frames: int = 60
    """frames of the test sequence"""
    seed: int = 0
    """random seed of the trajectories"""
    supersample: int = 3
    """odd number of samples per pixel side (anti-aliasing)"""
    fill: float = 0.75
    """fraction of the frame the rest-pose head (+ neck) spans"""
    bbox_margin: float = 0.1
    """bbox = keypoint box grown by this fraction per side"""
    chunk: int = 32
    """frames posed per batch"""
    detail: str = choice("none", SYNTH_DETAIL)
    """full: the subject has identity, skin relief and hair the head lacks (the data still names the head as
    its subject); volume: full plus thick hair, sometimes a beard, and a torso with a collar, framed wider;
    none: render the head itself (the commands' default is full)"""
    texture: str = choice("procedural", TEXTURES)
    """procedural: the head's smooth colours; photo: a photograph's skin, eyes, lips and hair projected onto
    the subject through a landmark fit of it (--photo; the face mesh of `imavatar preprocess` finds the
    landmarks), on the head subdivided once more, with the photo's colours carried to what it does not show"""
    photo: str = ""
    """the portrait --texture photo projects (a JPEG or PNG with one face; empty: scikit-image's astronaut)"""
    motion: MotionConfig = field(default_factory=MotionConfig)
    """the trajectories' ranges"""


def synthetic_intrinsics(vertices: np.ndarray, fill: float, distance: float = DEFAULT_DISTANCE) -> np.ndarray:
    """Normalised intrinsics [4] of a centred camera at `distance` framing the rest mesh [V, 3].

    f/S is chosen so the larger of the mesh's width and height spans `fill` of the frame,
    but never so large that a vertex leaves the central 96% of it.
    """
    ext = vertices[:, :2].max(0) - vertices[:, :2].min(0)
    f = fill * distance / max(float(ext.max()), 1e-6)
    f = min(f, 0.48 * distance / max(float(np.abs(vertices[:, :2]).max()), 1e-6))
    return np.array([-f, f, 0.5, 0.5], dtype=np.float32)


def _prepare_dir(path: Path, overwrite: bool) -> None:
    replace_own_folder(path, overwrite, path / JSON_NAME, MARKER, "this generator")


def _write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    import trimesh
    mesh = trimesh.Trimesh(vertices=vertices.astype(np.float64), faces=faces, process=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(mesh.export(file_type="ply", encoding="binary"))


def face_label_colors(faces: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Faces [F, 3] and vertex labels [V] -> one colour per face corner [3F, 3] holding the face's class / 255
    in red, for a mesh whose corners are unshared (vertices faces.ravel()), so a label never blends across a
    face (a face takes the class most of its corners have)."""
    corner = labels[faces]  # [F, 3]
    face_label = np.where(corner[:, 1] == corner[:, 2], corner[:, 1], corner[:, 0])
    colors = np.zeros((faces.size, 3), np.float32)
    colors[:, 0] = np.repeat(face_label, 3) / 255.0
    return colors


def render_sequence(seq_dir: Path, head, expression: np.ndarray, pose: np.ndarray,
                    intrinsics: np.ndarray, rasterizer: MeshRasterizer, cfg: SynthConfig, meta: dict,
                    write_meshes: bool, progress: bool = True, albedo: DenseAlbedo | None = None) -> Sequence:
    """Pose, render and write every frame of one sequence; -> the written Sequence. With `albedo` the
    images, masks, normals and depths are of its finer mesh (the same surface); labels and meshes the head's."""
    from tqdm import tqdm

    n, S = len(expression), cfg.resolution
    world_mat = default_world_mat()
    K = intrinsics_matrix(torch.from_numpy(intrinsics), S)
    faces = head.faces.numpy()
    colors = head.colors.numpy()
    render_faces, render_colors = (faces, colors) if albedo is None else (albedo.faces, albedo.render_colors)
    label_colors = face_label_colors(faces, subject_labels(head))  # the true classes
    corners, corner_faces = faces.ravel(), np.arange(faces.size).reshape(-1, 3)  # the unshared label mesh
    mags = magnitudes(expression, pose)
    frames: list[Frame] = []
    bar = tqdm(total=n, desc=f"rendering {seq_dir.name}", disable=not progress, leave=False)
    for start in range(0, n, cfg.chunk):
        stop = min(start + cfg.chunk, n)
        with torch.no_grad():
            out = head(torch.from_numpy(expression[start:stop]), torch.from_numpy(pose[start:stop]))
            B = stop - start
            uv = project(out.landmarks, world_mat.expand(B, -1, -1), K.expand(B, -1, -1))
            kps = pixels_to_keypoints(uv, S, S).numpy()
        verts = out.vertices.numpy()
        for b in range(B):
            i = start + b
            k = i + 1  # 1-indexed file names
            render_verts = verts[b] if albedo is None else albedo.vertices(verts[b])
            r = rasterizer.render(render_verts, render_faces, render_colors, world_mat.numpy(), K.numpy())
            io.write_png(seq_dir / "image" / f"{k}.png", io.to_uint8(r.rgb))
            io.write_png(seq_dir / "mask" / f"{k}.png", r.mask.astype(np.uint8) * 255)
            io.write_png(seq_dir / "normal" / f"{k}.png", io.encode_normals(r.normal, r.mask))
            label, covered = rasterizer.render_flat(verts[b][corners], corner_faces, label_colors,
                                                    world_mat.numpy(), K.numpy())
            classes = np.where(r.mask & covered, np.rint(label[..., 0] * 255), sem.BACKGROUND).astype(np.uint8)
            sem.write_semantic(seq_dir / sem.FOLDER / f"{k}.png", classes)
            (seq_dir / "depth").mkdir(exist_ok=True)
            np.save(seq_dir / "depth" / f"{k}.npy", r.depth)
            if write_meshes:
                _write_ply(seq_dir / "mesh" / f"{k}.ply", verts[b], faces)
            frames.append(Frame(
                file_path=f"./image/{k}", world_mat=world_mat.numpy(), expression=expression[i],
                pose=pose[i], bbox=bbox_from_keypoints(kps[b], cfg.bbox_margin),
                flame_keypoints=kps[b].astype(np.float32),
                extra={key: float(v[i]) for key, v in mags.items()}))
            bar.update(1)
    bar.close()
    seq = Sequence(root=seq_dir, frames=frames, intrinsics=intrinsics, shape_params=np.zeros(100, np.float32),
                   extra={MARKER: meta}, resolution=(S, S))
    write_sequence(seq)
    return seq


def head_part(subject) -> tuple[int, np.ndarray]:
    """(the number of head vertices, which come first, and the head's faces in its full connectivity) of a
    rendered subject: a VolumeSubject's hair and torso follow its head's vertices."""
    if isinstance(subject, VolumeSubject):
        return subject.n_head, subject.head.faces.numpy()
    return len(subject.colors), subject.faces.numpy()


def generate(out_dir: str | Path, spec: HeadSpec, cfg: SynthConfig | None = None, overwrite: bool = False,
             progress: bool = True, painter: Callable | None = None) -> dict:
    """Write <out_dir>/train and <out_dir>/test; -> a summary (paths, ranges, seconds).

    painter(subject, out_dir) -> (DenseAlbedo, meta dict) paints the subject for --texture photo
    (preprocess/photo_texture.py: the face mesh that finds the photo's landmarks is a later layer)."""
    cfg = cfg or SynthConfig()
    if cfg.resolution < 8:
        raise ImavatarError(f"synth: --res must be >= 8 pixels, got {cfg.resolution}")
    if cfg.train_frames < 1 or cfg.test_frames < 1:
        raise ImavatarError(f"synth: need at least one train and one test frame, got "
                            f"{cfg.train_frames} and {cfg.test_frames}")
    check_choices(cfg)
    if cfg.texture == "photo" and painter is None:
        raise ImavatarError("synth: --texture photo needs a painter (imavatar.preprocess.photo_texture.painter)")
    if cfg.photo and cfg.texture != "photo":
        raise ImavatarError(f"synth: --photo {cfg.photo} is only used with --texture photo")
    if not spec.has_landmarks:  # every frame records the subject's 68 keypoints
        raise ImavatarError(f"synth: {spec.missing_landmarks('a dataset (its keypoints)')}")
    t0 = time.perf_counter()
    out = Path(out_dir)
    head = MorphableHead(spec).float()
    with torch.no_grad():
        rest = head(*head.zeros(1)).vertices[0].numpy()
    # framed on the base head: full and none share cameras
    intrinsics = synthetic_intrinsics(rest, cfg.fill * (VOLUME_FILL if cfg.detail == "volume" else 1.0))
    subject, detail_meta = head, {}
    if cfg.detail in ("full", "volume"):
        seed = subject_seed(spec.name)
        subject = (DetailedHead(spec, seed=seed) if cfg.detail == "full" else VolumeSubject(spec, seed=seed)).float()
        detail_meta = {"detail": {"level": cfg.detail, "seed": seed}}
        if cfg.detail == "volume":
            detail_meta["detail"]["hair_style"] = subject.params.style
            detail_meta["detail"]["beard_mm"] = round(subject.params.beard * 1000, 1)
    albedo, levels = None, (0 if subject is head else 1)  # midpoint levels of the subject's head over the template's
    for name in ("train", "test"):  # refuse before painting or writing anything
        _prepare_dir(out / name, overwrite)
    if cfg.texture == "photo":
        albedo, texture_meta = painter(subject, out)
        levels += albedo.extra
        detail_meta["texture"] = texture_meta
    motions = {
        "train": train_trajectory(cfg.train_frames, np.random.default_rng([cfg.seed, 0]), cfg.motion),
        "test": extrapolation_trajectory(cfg.test_frames, np.random.default_rng([cfg.seed, 1]), cfg.motion),
    }
    summary: dict = {"out": str(out), "subject": spec.name, "detail": cfg.detail, "splits": {}}
    if "texture" in detail_meta:
        summary["texture"] = detail_meta["texture"]
    with MeshRasterizer(cfg.resolution, supersample=cfg.supersample) as rasterizer:
        for name, (expr, pose) in motions.items():
            seq_dir = out / name
            meta = {"split": name, "subject": spec.name, "seed": cfg.seed, "resolution": cfg.resolution,
                    "supersample": cfg.supersample, "motion": cfg.motion.to_json(), **detail_meta}
            render_sequence(seq_dir, subject, expr, pose, intrinsics, rasterizer, cfg, meta,
                            write_meshes=name == "test", progress=progress, albedo=albedo)
            if albedo is not None:
                write_albedo(seq_dir, albedo.colors, levels, spec.num_vertices)
            mags = magnitudes(expr, pose)
            summary["splits"][name] = {"path": str(seq_dir), "frames": len(expr),
                                       **{k: [float(v.min()), float(v.max())] for k, v in mags.items()}}
    summary["seconds"] = time.perf_counter() - t0
    return summary
