"""Calibrate every face-mesh point to a fixed surface point of the built-in identity space's topology.

    python scripts/calibrate_dense_landmarks.py [--collect data.npz] [--out imavatar/preprocess/dense_landmarks.npz]

The identity fit of `imavatar preprocess` with the built-in head can use all 468 face-mesh points
(the irises keep their eyeball vertices), not only the 68 mapped ones. Each face-mesh point j gets
a fixed point of the registered topology (builtin:0's 6,847 vertices, shared by every head of the
space): a combination sum_v w_jv X_v of n vertices with weights summing to 1, ridge-regularised
towards the single vertex that tracks the point best, fitted so that its projection lands where the
detector puts point j. The data (scripts/collect_dense_calibration.py) are renders of subjects
5, 10, ..., 200 of the space's TRAINING range with the true position of every registered vertex;
the unseen subjects K >= 1000 are never used. Subjects 5..150 fit the weights, 155..200 (held out)
choose n and the ridge; then all 40 refit the table. Each point's held-out error after the fit,
split into the part common to a subject's frames (what can pull the identity) and the rest, is
stored with it, and the tracker weighs the points by it.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from calibrate_builtin_landmarks import FIT_SUBJECTS  # noqa: E402

N_MESH = 468  # face-mesh vertices; 468..477 are the iris points
PREFILTER = 150  # vertices nearest in the mean layout that are ranked frame by frame


def normalise(mp: np.ndarray):
    """Per-frame centre [N, 1, 2] and scale [N, 1, 1] of the face-mesh points (RMS spread)."""
    c = mp.mean(1, keepdims=True)
    s = np.sqrt(((mp - c) ** 2).sum(-1).mean(1))[:, None, None]
    return c, s


def rank_candidates(mp: np.ndarray, dense: np.ndarray, count: int) -> np.ndarray:
    """-> [468, count] topology vertices whose projections follow each face-mesh point best over the
    frames (RMS in per-frame normalised units), among the PREFILTER nearest in the mean layout."""
    c, s = normalise(mp)
    nmp, nd = (mp - c) / s, (dense - c) / s
    mean_mp, mean_d = nmp.mean(0), nd.mean(0)
    out = np.zeros((N_MESH, count), np.int64)
    for j in range(N_MESH):
        near = np.argsort(np.linalg.norm(mean_d - mean_mp[j], axis=1))[:PREFILTER]
        r = np.sqrt(((nd[:, near] - nmp[:, j:j + 1]) ** 2).sum(-1).mean(0))
        out[j] = near[np.argsort(r)[:count]]
    return out


def fit_table(mp: np.ndarray, dense: np.ndarray, ranked: np.ndarray, n: int, ridge: float):
    """-> index [468, n], weight [468, n] (rows sum to 1): point j ~ sum_v weight projection(vertex)."""
    c, s = normalise(mp)
    index = ranked[:, :n].copy()
    weight = np.zeros((N_MESH, n))
    for j in range(N_MESH):
        P = dense[:, index[j]] / s  # [N, n, 2]
        if n == 1:
            weight[j] = 1
            continue
        A = (P[:, 1:] - P[:, :1]).transpose(0, 2, 1).reshape(-1, n - 1)
        b = (mp[:, j] / s[:, 0] - P[:, 0]).reshape(-1)
        w = np.linalg.solve(A.T @ A + ridge * len(mp) * np.eye(n - 1), A.T @ b)
        weight[j] = np.concatenate([[1 - w.sum()], w])
    return index, weight


def apply_table(dense: np.ndarray, index: np.ndarray, weight: np.ndarray) -> np.ndarray:
    return np.einsum("fjnd,jn->fjd", dense[:, index], weight)


def split_error(res: np.ndarray, subj: np.ndarray):
    """Residuals [N, 468, 2] -> per point RMS [468], RMS of each subject's mean residual [468]
    (the part that is common to a subject's frames), pixels."""
    total = np.sqrt((res ** 2).sum(-1).mean(0))
    means = np.stack([res[subj == k].mean(0) for k in np.unique(subj)])  # [S, 468, 2]
    return total, np.sqrt((means ** 2).sum(-1).mean(0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--collect", default=str(Path(tempfile.gettempdir()) / "imavatar_dense_calibration.npz"),
                    help="renders' detections and true vertices (npz; collected when missing)")
    ap.add_argument("--out", default=str(ROOT / "imavatar" / "preprocess" / "dense_landmarks.npz"))
    args = ap.parse_args()
    if not Path(args.collect).exists():
        subprocess.run([sys.executable, str(ROOT / "scripts" / "collect_dense_calibration.py"), args.collect], check=True)
    z = np.load(args.collect)
    mp, dense, subj = z["mediapipe"][:, :N_MESH].astype(np.float64), z["dense"].astype(np.float64), z["subject"]
    if (subj >= 1000).any():
        sys.exit("calibrate_dense_landmarks: the data hold unseen subjects (>= 1000); use the training range only")
    fit = np.isin(subj, FIT_SUBJECTS)
    held = ~fit
    ranked = rank_candidates(mp[fit], dense[fit], 16)
    report = {"frames": int(len(mp)), "subjects": np.unique(subj).tolist(), "search": {}}
    best = None
    for n in (1, 2, 4, 8, 16):
        for ridge in ((0.0,) if n == 1 else (1e-5, 1e-4, 1e-3, 1e-2)):
            idx, w = fit_table(mp[fit], dense[fit], ranked, n, ridge)
            res = apply_table(dense[held], idx, w) - mp[held]
            r = float(np.sqrt((res ** 2).sum(-1).mean()))
            report["search"][f"n{n}_ridge{ridge:g}"] = r
            if best is None or r < best[0]:
                best = (r, n, ridge)
    r, n, ridge = best
    idx, w = fit_table(mp[fit], dense[fit], ranked, n, ridge)
    total, common = split_error(apply_table(dense[held], idx, w) - mp[held], subj[held])
    ranked_all = rank_candidates(mp, dense, 16)
    idx, w = fit_table(mp, dense, ranked_all, n, ridge)
    report.update(neighbours=n, ridge=ridge, held_out_rms_px=r,
                  held_out_point_rms_px={"median": float(np.median(total)), "max": float(total.max())},
                  held_out_subject_mean_rms_px={"median": float(np.median(common)), "max": float(common.max()),
                                                "rms": float(np.sqrt((common ** 2).mean()))})
    np.savez(args.out, point=np.arange(N_MESH, dtype=np.int16), index=idx.astype(np.int16), weight=w,
             rms_px=total.astype(np.float32), subject_rms_px=common.astype(np.float32),
             vertices=np.array(dense.shape[1]), neighbours=np.array(n), ridge=np.array(ridge),
             subjects=np.unique(subj).astype(np.int16))
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
