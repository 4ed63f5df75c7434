"""Calibrate the face mesh's 68 points to the built-in head's landmark convention.

    python scripts/calibrate_builtin_landmarks.py [--collect data.npz] [--out imavatar/preprocess/builtin_landmarks.npz]

The built-in head's 68 landmarks are fixed points on its surface (its landmark embedding, used by
the synthetic datasets' keypoints and the fits of `imavatar preprocess`); the face mesh's 478
points, mapped to iBUG's 68 by `IBUG_FROM_MEDIAPIPE`, follow another convention (jaw line, brows).
This script renders built-in subjects of the identity space's TRAINING range (1..200; the unseen
subjects K >= 1000 are never used), runs the face mesh on them the way `imavatar preprocess` does
(an mp4, whole-frame pass, smoothed 256 px crops, crop pass in tracking mode) and fits, for each
of the 68 points, a fixed affine combination (weights summing to 1, the same for x and y) of the
nearest face-mesh points, ridge-regularised towards the iBUG vertex, so the mapped detections
reproduce the head's own landmarks. The combination is invariant to where the face is and
equivariant to its scale and rotation in the image.

Subjects: 5, 10, ..., 200 (40); per subject 12 training frames (talking, small head motion) and
4 test frames (strong expressions, jaw up to 0.45 rad, neck up to 0.3 rad) of the synthetic
generator (`SynthConfig(resolution=256, seed=k, fill=0.6 / 0.75 / 0.9 by k)`, no detail).
Subjects 5..150 fit the table's weights; 155..200 choose the neighbour count and the ridge
weight (held out; the best whose weights amplify independent detector noise at most
MAX_NOISE_GAIN times on average), then all 40 refit the table with those. The target is the
identity space's landmark embedding (builtin:0's, carried by the registration) found on each
subject's own mesh, so the detections land where the space's head puts its landmarks.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SUBJECTS = list(range(5, 201, 5))
FIT_SUBJECTS = [k for k in SUBJECTS if k <= 150]
TRAIN_FRAMES, TEST_FRAMES, RES = 12, 4, 256
FILLS = (0.6, 0.75, 0.9)
# bound on the mean over points of |weights|_2: large weights of opposite signs exploit how the
# face mesh's points co-vary on these renders, and would amplify its noise on real faces
MAX_NOISE_GAIN = 2.0


def registered_embedding(k: int):
    """builtin:k's own head with the landmark embedding of the identity space: the points the
    space's head carries (builtin:0's landmarks on the registered topology), found on subject k's
    own mesh (the registered vertices lie on its surface), so its keypoints are where the space's
    head puts its 68 landmarks when it has subject k's shape."""
    import dataclasses

    from imavatar.morphable.builtin import build_builtin_head
    from imavatar.morphable.builtin.shape_space import registered_head

    own, reg = build_builtin_head(k), registered_head(k)
    v = reg.v_template.astype(np.float64)
    pts = np.einsum("lkd,lk->ld", v[reg.faces[reg.lmk_faces]], reg.lmk_bary.astype(np.float64))
    ov, of = own.v_template.astype(np.float64), own.faces
    tri, bary = np.zeros(len(pts), np.int64), np.zeros((len(pts), 3))
    for i, p in enumerate(pts):  # nearest point on the faces around the 30 nearest vertices
        near = np.argsort(np.linalg.norm(ov - p, axis=1))[:30]
        cand = np.flatnonzero(np.isin(of, near).any(1))
        a, b, c = (ov[of[cand, j]] for j in range(3))
        n = np.cross(b - a, c - a)
        q = p - ((p - a) * n).sum(1, keepdims=True) * n / (n * n).sum(1, keepdims=True)  # onto each plane
        area = lambda x, y, z: (np.cross(y - x, z - x) * n).sum(1)  # noqa: E731
        w = np.stack([area(q, b, c), area(a, q, c), area(a, b, q)], 1) / area(a, b, c)[:, None]
        w = np.clip(w, 0, None)
        w /= w.sum(1, keepdims=True)
        d = np.linalg.norm(np.einsum("fk,fkd->fd", w, np.stack([a, b, c], 1)) - p, axis=1)
        j = int(np.argmin(d))
        tri[i], bary[i] = cand[j], w[j]
    return dataclasses.replace(own, lmk_faces=tri.astype(own.lmk_faces.dtype),
                               lmk_bary=bary.astype(own.lmk_bary.dtype))


def render_subject(k: int, tmp: Path) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames (decoded from an mp4, as preprocess sees a video) and GT keypoints [N, 68, 2] in pixels
    (the identity space's landmarks on the subject, `registered_embedding`)."""
    import imageio_ffmpeg
    from PIL import Image

    from imavatar.data.format import read_sequence
    from imavatar.data.synth import SynthConfig, generate
    cfg = SynthConfig(resolution=RES, train_frames=TRAIN_FRAMES, test_frames=TEST_FRAMES, seed=k,
                      fill=FILLS[(k // 5) % 3])
    generate(tmp / "synth", registered_embedding(k), cfg, overwrite=True, progress=False)
    images, kps = [], []
    for split in ("train", "test"):
        seq = read_sequence(tmp / "synth" / split, check_images="none")
        for i in range(len(seq)):
            images.append(np.array(Image.open(seq.image_path(i)).convert("RGB")))
            kps.append((np.asarray(seq.frames[i].flame_keypoints[:68], np.float64) + 1) * RES / 2)
    video = tmp / "v.mp4"
    w = imageio_ffmpeg.write_frames(str(video), (RES, RES), fps=25, macro_block_size=16, quality=9)
    w.send(None)
    for f in images:
        w.send(np.ascontiguousarray(f))
    w.close()
    reader = imageio_ffmpeg.read_frames(str(video))
    meta = next(reader)
    W, H = meta["size"]
    frames = [np.frombuffer(b, np.uint8).reshape(H, W, 3).copy() for b in reader]
    return frames[:len(images)], np.stack(kps)


def detect_like_preprocess(frames, python: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> face-mesh points [N, 478, 2] in 256 px crop pixels, found [N], boxes [N, 3]."""
    from imavatar.preprocess.crop import crop_image
    from imavatar.preprocess.detect import run_detection
    from imavatar.preprocess.landmarks import mediapipe_to_ibug
    from imavatar.preprocess.passes import DetectConfig, crop_boxes

    cfg = DetectConfig()
    det = run_detection(frames, python, static=False, progress=False, masks=False)
    boxes = crop_boxes(mediapipe_to_ibug(det.landmarks[..., :2]).astype(np.float64), det.found, cfg)
    crops = [crop_image(f, b, cfg.resolution, fill=(0, 0, 0)) for f, b in zip(frames, boxes)]
    det2 = run_detection(crops, python, static=False, progress=False, masks=False)
    return det2.landmarks[..., :2].astype(np.float64), det2.found & det.found, boxes


def collect(path: Path) -> None:
    from imavatar.preprocess.crop import points_to_crop
    from imavatar.preprocess.detect import find_mediapipe_python

    python = find_mediapipe_python()
    mp, gt, subj, frame = [], [], [], []
    with tempfile.TemporaryDirectory() as d:
        for k in SUBJECTS:
            frames, kp = render_subject(k, Path(d))
            pts, found, boxes = detect_like_preprocess(frames, python)
            for i in np.flatnonzero(found):
                mp.append(pts[i])
                gt.append(points_to_crop(kp[i], boxes[i], 256))
                subj.append(k)
                frame.append(i)
            print(f"subject {k}: {found.sum()}/{len(frames)} frames", flush=True)
    np.savez(path, mediapipe=np.stack(mp).astype(np.float32), truth=np.stack(gt).astype(np.float32),
             subject=np.array(subj), frame=np.array(frame))


def fit_table(mp: np.ndarray, gt: np.ndarray, neighbours: int, ridge: float):
    """mp [N, 478, 2], gt [N, 68, 2] -> index [68, n], weight [68, n] (rows sum to 1)."""
    from imavatar.preprocess.landmarks import IBUG_FROM_MEDIAPIPE

    # neighbours in a normalised mean layout of the face mesh (centred, unit size per frame)
    c = mp.mean(1, keepdims=True)
    s = np.sqrt(((mp - c) ** 2).sum(-1).mean(1))[:, None, None]
    mean_mp = ((mp - c) / s).mean(0)  # [478, 2]
    mean_gt = ((gt - c) / s).mean(0)  # [68, 2]
    index = np.zeros((68, neighbours), np.int64)
    weight = np.zeros((68, neighbours))
    for i in range(68):
        base = int(IBUG_FROM_MEDIAPIPE[i])
        d = np.linalg.norm(mean_mp[:468] - mean_gt[i], axis=1)
        near = [base] + [int(j) for j in np.argsort(d) if j != base][:neighbours - 1]
        # affine: g - p_base = sum_{j>0} w_j (p_j - p_base), w_base = 1 - sum w_j
        P = mp[:, near, :] / s  # per-frame normalised units, so every frame counts alike
        A = (P[:, 1:, :] - P[:, :1, :]).transpose(0, 2, 1).reshape(-1, neighbours - 1)  # [N*2, n-1]
        b = ((gt[:, i, :] / s[:, 0]) - P[:, 0, :]).reshape(-1)
        w = np.linalg.solve(A.T @ A + ridge * len(mp) * np.eye(neighbours - 1), A.T @ b)
        index[i] = near
        weight[i] = np.concatenate([[1 - w.sum()], w])
    return index, weight


def apply_table(mp: np.ndarray, index: np.ndarray, weight: np.ndarray) -> np.ndarray:
    return np.einsum("...lnd,ln->...ld", mp[..., index, :], weight)


def rms(a, b) -> float:
    return float(np.sqrt(((a - b) ** 2).sum(-1).mean()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--collect", default=None, help="detections of the renders (npz; collected when missing)")
    ap.add_argument("--out", default=str(ROOT / "imavatar" / "preprocess" / "builtin_landmarks.npz"))
    args = ap.parse_args()
    data_path = Path(args.collect) if args.collect else Path(tempfile.gettempdir()) / "imavatar_landmark_calibration.npz"
    if not data_path.exists():
        collect(data_path)
    data = np.load(data_path)
    mp, gt, subj = data["mediapipe"].astype(np.float64), data["truth"].astype(np.float64), data["subject"]
    from imavatar.preprocess.landmarks import IBUG_FROM_MEDIAPIPE

    fit, held = np.isin(subj, FIT_SUBJECTS), ~np.isin(subj, FIT_SUBJECTS)
    report = {"frames": int(len(mp)), "subjects": SUBJECTS, "ibug_rms_px": rms(mp[:, IBUG_FROM_MEDIAPIPE], gt),
              "ibug_rms_px_held_out": rms(mp[held][:, IBUG_FROM_MEDIAPIPE], gt[held]), "search": {}}
    best = None
    for n in (8, 16, 32):
        for ridge in (1e-6, 1e-5, 1e-4, 1e-3):
            idx, w = fit_table(mp[fit], gt[fit], n, ridge)
            r = rms(apply_table(mp[held], idx, w), gt[held])
            gain = float(np.sqrt((w ** 2).sum(1)).mean())  # how much independent detector noise grows
            report["search"][f"n{n}_ridge{ridge:g}"] = {"held_out_rms_px": r, "noise_gain": gain}
            if gain <= MAX_NOISE_GAIN and (best is None or r < best[0]):
                best = (r, n, ridge)
    _, n, ridge = best
    idx, w = fit_table(mp, gt, n, ridge)
    mapped = apply_table(mp, idx, w)
    err0 = np.sqrt(((mp[:, IBUG_FROM_MEDIAPIPE] - gt) ** 2).sum(-1))  # [N, 68]
    bias0 = (mp[:, IBUG_FROM_MEDIAPIPE] - gt).mean(0)
    report.update(neighbours=n, ridge=ridge, held_out_rms_px=best[0], calibrated_rms_px_all=rms(mapped, gt),
                  noise_gain_mean=float(np.sqrt((w ** 2).sum(1)).mean()), noise_gain_max=float(np.sqrt((w ** 2).sum(1)).max()),
                  per_point_rms_before=np.sqrt((err0 ** 2).mean(0)).round(2).tolist(),
                  per_point_bias_before=bias0.round(2).tolist(),
                  per_point_rms_after=np.sqrt(((mapped - gt) ** 2).sum(-1).mean(0)).round(2).tolist())
    np.savez(args.out, index=idx.astype(np.int16), weight=w.astype(np.float64),
             subjects=np.array(SUBJECTS, np.int16), frames_per_subject=np.array([TRAIN_FRAMES, TEST_FRAMES], np.int16),
             neighbours=np.array(n), ridge=np.array(ridge), target=np.array("registered"))
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
