"""Collect the data that calibrates the face mesh's points to the built-in identity space's topology.

    python scripts/collect_dense_calibration.py OUT.npz [--subjects 5 10 ...]

Renders built-in subjects of the identity space's TRAINING range (default 5, 10, ..., 200; the
unseen subjects K >= 1000 are never used) exactly as scripts/calibrate_builtin_landmarks.py does
(12 talking and 4 strong-expression frames each, 256 px, through an mp4 and preprocess's own two
detection passes) and stores, per detected frame, the 478 face-mesh points and the true position of
every vertex of the registered topology (builtin:0's 6,847 vertices carried onto the subject),
both in pixels of preprocess's 256 px crop. The registered vertices lie on the subject's own
surface; each is embedded in the subject's own mesh (nearest face, barycentric), so it follows
the rig the video was rendered with.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from calibrate_builtin_landmarks import FILLS, RES, SUBJECTS, TEST_FRAMES, TRAIN_FRAMES, detect_like_preprocess  # noqa: E402


def embed_on_mesh(points: np.ndarray, verts: np.ndarray, faces: np.ndarray, near: int = 8):
    """Points [P, 3] near a mesh -> (face id [P], barycentric [P, 3]) of the nearest point among
    the faces around each point's `near` nearest vertices (clamped plane projection)."""
    from scipy.spatial import cKDTree

    _, nv = cKDTree(verts).query(points, near)  # [P, near]
    incident = [[] for _ in range(len(verts))]
    for f, tri in enumerate(faces):
        for v in tri:
            incident[v].append(f)
    cand = [sorted({f for v in row for f in incident[v]}) for row in nv]
    M = max(len(c) for c in cand)
    cand = np.array([c + [c[0]] * (M - len(c)) for c in cand])  # [P, M] padded by repeats
    a, b, c = (verts[faces[cand, j]] for j in range(3))  # [P, M, 3]
    p = points[:, None]
    n = np.cross(b - a, c - a)
    q = p - ((p - a) * n).sum(-1, keepdims=True) * n / (n * n).sum(-1, keepdims=True)
    area = lambda x, y, z: (np.cross(y - x, z - x) * n).sum(-1)  # noqa: E731
    w = np.stack([area(q, b, c), area(a, q, c), area(a, b, q)], -1) / area(a, b, c)[..., None]
    w = np.clip(w, 0, None)
    w /= w.sum(-1, keepdims=True)
    d = np.linalg.norm(np.einsum("pmk,pmkd->pmd", w, np.stack([a, b, c], 2)) - p, axis=-1)
    j = d.argmin(1)
    rows = np.arange(len(points))
    return cand[rows, j], w[rows, j], d[rows, j]


def render_with_truth(k: int, tmp: Path):
    """-> frames (decoded from an mp4), registered vertices [N, V, 2] in pixels of the render."""
    import torch

    from imavatar.data.camera import intrinsics_matrix, project
    from imavatar.data.format import read_sequence
    from imavatar.data.synth import SynthConfig, generate
    from imavatar.morphable.builtin import build_builtin_head
    from imavatar.morphable.builtin.shape_space import registered_head
    from imavatar.morphable.head import MorphableHead
    from PIL import Image
    from preprocess_helpers import write_video

    own = build_builtin_head(k)
    reg = registered_head(k).v_template.astype(np.float64)
    face, bary, dist = embed_on_mesh(reg, own.v_template.astype(np.float64), own.faces)
    cfg = SynthConfig(resolution=RES, train_frames=TRAIN_FRAMES, test_frames=TEST_FRAMES, seed=k,
                      fill=FILLS[(k // 5) % 3])
    generate(tmp / "synth", own, cfg, overwrite=True, progress=False)
    head = MorphableHead(own).double()
    tri = torch.from_numpy(own.faces[face].astype(np.int64))
    bt = torch.from_numpy(bary)
    images, truth = [], []
    for split in ("train", "test"):
        seq = read_sequence(tmp / "synth" / split, check_images="none")
        K = intrinsics_matrix(torch.from_numpy(np.asarray(seq.intrinsics, np.float64)), RES)
        for i, fr in enumerate(seq.frames):
            images.append(np.array(Image.open(seq.image_path(i)).convert("RGB")))
            with torch.no_grad():
                out = head(torch.from_numpy(np.asarray(fr.expression, np.float64))[None],
                           torch.from_numpy(np.asarray(fr.pose, np.float64))[None])
                v = torch.einsum("pkd,pk->pd", out.vertices[0][tri], bt)
                wm = torch.from_numpy(np.asarray(fr.world_mat, np.float64))[None]
                truth.append(project(v[None], wm, K[None])[0].numpy())
                lm = project(out.landmarks, wm, K[None])[0].numpy()
                kp = (np.asarray(fr.flame_keypoints[:68], np.float64) + 1) * RES / 2
                assert np.abs(lm[:68] - kp).max() < 1e-2, "projection differs from the renderer's keypoints"
    video = tmp / "v.mp4"
    write_video(video, images)
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(video))
    meta = next(reader)
    W, H = meta["size"]
    frames = [np.frombuffer(b, np.uint8).reshape(H, W, 3).copy() for b in reader]
    return frames[:len(images)], np.stack(truth), float(dist.max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--subjects", type=int, nargs="+", default=SUBJECTS)
    args = ap.parse_args()
    if any(k < 1 or k > 200 for k in args.subjects):
        sys.exit("collect_dense_calibration: subjects must be in the training range 1..200")
    sys.path.insert(0, str(ROOT / "tests" / "preprocess"))
    from imavatar.preprocess.crop import points_to_crop
    from imavatar.preprocess.detect import find_mediapipe_python

    python = find_mediapipe_python()
    mp, dense, subj, frame = [], [], [], []
    with tempfile.TemporaryDirectory() as d:
        for k in args.subjects:
            frames, truth, dist = render_with_truth(k, Path(d))
            pts, found, boxes = detect_like_preprocess(frames, python)
            for i in np.flatnonzero(found):
                mp.append(pts[i].astype(np.float32))
                dense.append(points_to_crop(truth[i], boxes[i], RES).astype(np.float32))
                subj.append(k)
                frame.append(i)
            print(f"subject {k}: {found.sum()}/{len(frames)} frames, embedding {1e3 * dist:.3f} mm", flush=True)
    np.savez(args.out, mediapipe=np.stack(mp), dense=np.stack(dense), subject=np.array(subj), frame=np.array(frame))


if __name__ == "__main__":
    main()
