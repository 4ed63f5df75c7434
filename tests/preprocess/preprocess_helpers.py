"""Shared fixtures of the preprocessing tests: a FLAME-format model with a known shape space,
short 'videos' made from a photograph, and the mediapipe interpreter (tests that need it skip
without it: scripts/setup_preprocess.sh creates .venv-preprocess)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from imavatar.errors import ImavatarError
from imavatar.morphable.flame import N_SHAPE_FLAME
from imavatar.morphable.spec import HeadSpec
from imavatar.preprocess import detect


def _mediapipe_python():
    try:
        return detect.find_mediapipe_python()
    except ImavatarError:
        return None


MEDIAPIPE = _mediapipe_python()
needs_mediapipe = pytest.mark.skipif(MEDIAPIPE is None, reason="mediapipe not available: run scripts/setup_preprocess.sh "
                                                              "(creates .venv-preprocess)")


def write_video(path, frames, fps=25):
    import imageio_ffmpeg

    H, W = frames[0].shape[:2]
    w = imageio_ffmpeg.write_frames(str(path), (W, H), fps=fps, macro_block_size=16, quality=9)
    w.send(None)
    for f in frames:
        w.send(np.ascontiguousarray(f))
    w.close()


def smooth_shape_basis(spec: HeadSpec, count: int, rms_m: float = 0.003, seed: int = 0) -> np.ndarray:
    """`count` smooth identity components [V, count, 3] on the head's vertices.

    Each is a sum of Gaussian bumps (radius 4 cm) with random 3D amplitudes, freed on the
    landmarks from what the tracker's other parameters do anyway (translation, rotation and
    uniform scale), made orthogonal on the landmarks and scaled to `rms_m` (then decreasing,
    like a PCA basis) RMS landmark motion per unit coefficient.
    """
    rng = np.random.default_rng(seed)
    v = spec.v_template.astype(np.float64)  # [V, 3]
    tri = spec.faces[spec.lmk_faces]  # [68, 3]

    def on_landmarks(field):  # [V, 3] -> [68 * 3]
        return np.einsum("lkd,lk->ld", field[tri], spec.lmk_bary).reshape(-1)

    centres = v[rng.choice(len(v), (count, 6))]  # [count, 6, 3]
    amps = rng.normal(size=(count, 6, 3))
    d2 = ((v[None, None] - centres[:, :, None]) ** 2).sum(-1)  # [count, 6, V]
    fields = np.einsum("cmv,cmd->cvd", np.exp(-d2 / (2 * 0.04 ** 2)), amps)  # [count, V, 3]
    gauge = [np.broadcast_to(np.eye(3)[i], v.shape) for i in range(3)]  # translations
    gauge += [np.cross(np.eye(3)[i], v) for i in range(3)]  # rotations
    gauge.append(v)  # uniform scale
    G = np.stack([on_landmarks(g) for g in gauge], 1)  # [204, 7]
    out, done = [], []
    for k in range(count):
        f = fields[k]
        basis = np.concatenate([G] + [on_landmarks(d)[:, None] for d in done], 1)
        coef = np.linalg.lstsq(basis, on_landmarks(f), rcond=None)[0]
        f = f - np.einsum("gvd,g->vd", np.stack(list(gauge) + done), coef)
        done.append(f)
        scale = rms_m * (0.8 ** k) / np.sqrt((on_landmarks(f) ** 2).reshape(68, 3).sum(1).mean())
        out.append(f * scale)
    return np.stack(out, 1).astype(np.float32)  # [V, count, 3]


def write_flame_npz(path: Path, spec: HeadSpec, shape_dirs: np.ndarray) -> Path:
    """A FLAME-format .npz (generic_model.pkl's fields) of `spec` with identity components
    `shape_dirs` [V, S, 3] as the first S of FLAME's 300 shape columns."""
    V, S = shape_dirs.shape[:2]
    sd = np.zeros((V, 3, N_SHAPE_FLAME + 100), np.float32)
    sd[:, :, :S] = shape_dirs.transpose(0, 2, 1)
    sd[:, :, N_SHAPE_FLAME:N_SHAPE_FLAME + 50] = spec.expr_dirs.transpose(0, 2, 1)
    np.savez(path, v_template=spec.v_template, f=spec.faces.astype(np.uint32), shapedirs=sd,
             posedirs=spec.pose_dirs.transpose(0, 2, 1), J_regressor=spec.j_regressor, weights=spec.weights,
             kintree_table=np.array([[4294967295, 0, 1, 1, 1], [0, 1, 2, 3, 4]], dtype=np.int64),
             lmk_faces=spec.lmk_faces, lmk_bary=spec.lmk_bary)
    return path


def astronaut_frames(n: int = 8, size: int = 192) -> list[np.ndarray]:
    """Shifted and zoomed crops of a real photograph: a short 'video' of a face."""
    import skimage.data

    img = skimage.data.astronaut()
    out = []
    for i in range(n):
        s, x0, y0 = 300 + 8 * i, 60 + 5 * i, 10 + 3 * i
        out.append(np.array(Image.fromarray(img[y0:y0 + s, x0:x0 + s]).resize((size, size), Image.BILINEAR)))
    return out
