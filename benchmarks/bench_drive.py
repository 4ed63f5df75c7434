"""Driving an avatar from a video: how well the driver's face is fitted, and how long each stage takes.

    python benchmarks/bench_drive.py [--driver builtin:1] [--avatar builtin:0] [--seed 7] [--frames 150]
                                     [--motion moderate test] [--skin procedural photo] [--work DIR]
                                     [--json out.json]

The driver is a synthetic subject other than the avatar's: `imavatar synth --subject DRIVER` renders a test
sequence of known parameters at 480 px (no supersampling), each frame goes in the middle of a white 640x480
frame (a webcam's size) of an mp4, and `imavatar drive AVATAR --source it.mp4 --mode absolute --focal F`
(F: the render's own focal length) drives the avatar. Accuracy is in the driver's parameter space: the fitted
DIR/flame_params.json against the render's truth (the built-in identity space's head, its shape fitted on the
first 25 frames, against the subject's own parameters), over the frames fitted one by one:

  jaw_corr      correlation of the fitted and the true jaw opening (pitch)
  neck_deg      mean angle between the fitted and the true neck rotation, degrees
  neck_centred_deg  the same after taking out their mean difference (a constant tilt, which relative mode,
                the default, takes out too)
  expr_pc_corr  the expression: mean correlation along the principal directions of the true expression's
                displacement of the face (up to 10, those carrying >= 1 % of its spread), in an orthonormal
                basis of the head's expression space (expression_coordinates: the built-in coefficients are
                not identifiable, so the target is judged here)
  expr_pc_gain  the mean slope of the fitted on the true value along those directions (1: the full movement;
                a prior that lifts the correlation by muting the face shows here)
  expr10_corr   mean correlation of the 10 coefficients with the largest true spread (the former figure;
                it also scores which of two equivalent coefficient vectors the fit chose)

"all frames" adds the identity's batch-fitted first frames; "smoothed" is DIR/retargeted.json (absolute mode:
the same fit after the One Euro filter, what the avatar receives). The row "truth (68)" feeds the same per-frame
fit the subject's true 68 landmarks instead of the face mesh's: what is left is the fit's own share of the error;
"truth (68 + dense)" adds the dense points where a perfect face mesh would put them (the dense table's surface
points carried to the subject by its registration), which the fit's second pass uses. Motions: `test` is the
synthetic benchmark's test split (expressions 2-4x the training norm over 20 components, jaw 0.2-0.45 rad, neck 0.16-0.3 rad: the mouth
moves mostly by expression); `moderate` a talking driver (expressions 1-2x over 10 components, jaw 0-0.35 rad,
neck 0.05-0.3 rad). Skins: `procedural` is the synthetic heads' own colours; `photo` projects a photograph's
skin, eyes, lips and hair onto the driver (`imavatar synth --texture photo`, scikit-image's astronaut): the face
mesh sees a face closer to a camera's, and the same parameters (same seed). Latency: DIR/timing.json (frames fitted one by one) of the moderate motion, driven twice:
"live" without the mp4 encoder (--no-video; a window shows the mesh view and encodes nothing) and "recording"
with it (the encoder competes for the two cores), with the machine's load average, which shifts every figure on
a shared machine.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FRAME = (640, 480)  # W, H of the driver's video
RES = 480  # the render's size inside it
MOTIONS = {
    "test": [],
    "moderate": ["--test-expr-scale", "1", "2", "--test-expr-components", "10", "--test-jaw", "0", "0.35",
                 "--test-neck", "0.05", "0.3", "--syllable-frames", "3"],
}
SKINS = {"procedural": [], "photo": ["--texture", "photo"]}
TARGETS = {"jaw_corr": (">=", 0.95), "neck_deg": ("<=", 2.0), "expr_pc_corr": (">=", 0.8),
           "capture_to_output_ms": ("<=", 50.0)}


def synthesise(driver: str, seed: int, frames: int, motion: str, out: Path, skin: str = "procedural") -> Path:
    from imavatar.cli import main

    if not (out / "test" / "flame_params.json").is_file():
        rc = main(["synth", "--subject", driver, "--res", str(RES), "--train-frames", "2", "--test-frames",
                   str(frames), "--seed", str(seed), "--supersample", "1", "--out", str(out), "--quiet",
                   "--overwrite", *MOTIONS[motion], *SKINS[skin]])
        if rc:
            raise SystemExit(f"imavatar synth failed ({rc})")
    return out / "test"


def driver_video(seq: Path, path: Path) -> None:
    """The sequence's renders in the middle of white 640x480 frames -> mp4."""
    from PIL import Image

    from imavatar.data.format import read_sequence
    from imavatar.video_writer import VideoWriter

    s = read_sequence(seq, check_images="none")
    W, H = FRAME
    x0 = (W - RES) // 2
    with VideoWriter(path, fps=25) as video:
        for i in range(len(s)):
            frame = np.full((H, W, 3), 255, np.uint8)
            frame[:, x0:x0 + RES] = np.array(Image.open(s.image_path(i)).convert("RGB"))
            video.add(frame)


def expression_coordinates() -> np.ndarray:
    """[r, 50]: expression coefficients -> coordinates of the face's displacement (metres) in an orthonormal
    basis of the driver head's expression space (r = its rank). Coefficients of the built-in heads are not
    identifiable: the space has 50 named components but rank 40 ("smile" = "smile left" + "smile right", and
    nine more such pairs), so two coefficient vectors can move every vertex alike. Coordinates can't."""
    from imavatar.drive.identity import driver_head

    E = np.asarray(driver_head().spec.expr_dirs, np.float64)  # [V, 50, 3]
    _, S, Vt = np.linalg.svd(E.transpose(0, 2, 1).reshape(-1, E.shape[1]), full_matrices=False)
    rank = int((S > S[0] * 1e-6).sum())
    return S[:rank, None] * Vt[:rank]


def principal_fit(coords: np.ndarray, true_coords: np.ndarray, most: int = 10,
                  share: float = 0.01) -> tuple[float, float]:
    """Fitted vs true coordinates [N, r] -> (mean correlation, mean gain) along the principal directions of
    the truth's spread that carry at least `share` of it (at most `most` of them); the gain is the slope of
    the fitted on the true value (1: the full movement, below: a muted one)."""
    centred = true_coords - true_coords.mean(0)
    var, vecs = np.linalg.eigh(centred.T @ centred)
    var, vecs = var[::-1], vecs[:, ::-1]
    keep = vecs[:, :max(1, min(most, int((var >= share * var.sum()).sum())))]
    a, b = coords @ keep, true_coords @ keep
    corr = [np.corrcoef(a[:, j], b[:, j])[0, 1] for j in range(keep.shape[1])]
    gain = [np.polyfit(b[:, j], a[:, j], 1)[0] for j in range(keep.shape[1])]
    return float(np.mean(corr)), float(np.mean(gain))


def accuracy(expression: np.ndarray, pose: np.ndarray, true_expr: np.ndarray, true_pose: np.ndarray,
             coordinates: np.ndarray) -> dict:
    """Fitted vs true expression [N, 50] and pose [N, 15] -> the figures (coordinates: expression_coordinates())."""
    from scipy.spatial.transform import Rotation

    rel = Rotation.from_rotvec(pose[:, 3:6]).inv() * Rotation.from_rotvec(true_pose[:, 3:6])
    top = np.argsort(true_expr.std(0))[::-1][:10]
    pc_corr, pc_gain = principal_fit(expression @ coordinates.T, true_expr @ coordinates.T)
    return {"jaw_corr": float(np.corrcoef(pose[:, 6], true_pose[:, 6])[0, 1]),
            "neck_deg": float(np.degrees(rel.magnitude()).mean()),
            "neck_centred_deg": float(np.degrees((rel.mean().inv() * rel).magnitude()).mean()),
            "expr_pc_corr": pc_corr, "expr_pc_gain": pc_gain,
            "expr10_corr": float(np.mean([np.corrcoef(expression[:, k], true_expr[:, k])[0, 1] for k in top])),
            "frames": int(len(pose))}


def true_dense_points(seq, subject: str) -> np.ndarray:
    """[N, D, 2] pixels of the driver video: where a perfect face mesh would put the dense points (the dense
    table's surface points of the identity space's head, carried to the subject by its registration, found
    on the rendered subject's own mesh and moved with it)."""
    import torch

    from imavatar.data.camera import default_world_mat, intrinsics_matrix, project
    from imavatar.export.decimate import closest_surface_points
    from imavatar.morphable.builtin.shape_space import registered_head
    from imavatar.morphable.detail import DetailedHead
    from imavatar.morphable.subject import resolve_subject
    from imavatar.preprocess.dense import dense_table

    table = dense_table()
    reg = registered_head(int(subject.split(":")[1])).v_template.astype(np.float64)
    head = DetailedHead(resolve_subject(subject)).double()  # what `synth --detail full` renders
    wanted = np.einsum("dnk,dn->dk", reg[table.index], table.weight) * head.base.scale  # [D, 3], the head's units
    expr = torch.from_numpy(np.stack([f.expression for f in seq.frames]).astype(np.float64))
    pose = torch.from_numpy(np.stack([f.pose for f in seq.frames]).astype(np.float64))
    with torch.no_grad():
        rest = head(torch.zeros(1, expr.shape[1], dtype=torch.float64),
                    torch.zeros(1, pose.shape[1], dtype=torch.float64)).vertices[0].numpy()
        faces = head.faces.numpy()
        _, tri, bary = closest_surface_points(rest, faces, wanted, k=32)
        bary = torch.from_numpy(bary)  # [D, 3]
        corners = torch.from_numpy(faces[tri].astype(np.int64))  # [D, 3]
        K = intrinsics_matrix(torch.from_numpy(np.asarray(seq.intrinsics, np.float32)), RES).double()
        world_mat = default_world_mat().double()
        out = []
        for a in range(0, len(expr), 25):
            v = head(expr[a:a + 25], pose[a:a + 25]).vertices  # [B, V, 3]
            pts = torch.einsum("bdkc,dk->bdc", v[:, corners], bary)
            out.append(project(pts, world_mat.expand(len(v), 3, 4), K.expand(len(v), 3, 3)))
    uv = torch.cat(out).numpy()
    uv[..., 0] += (FRAME[0] - RES) // 2
    return uv


def truth_keypoint_fit(seq, identity_frames: int, focal: float,
                       dense: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The per-frame fit (after the same batch fit for the identity) on the subject's true 68 landmarks
    (and, given, the true dense points [N, D, 2])."""
    from imavatar.drive.driver import DriveConfig, Driver
    from imavatar.drive.identity import camera_intrinsics, driver_head, pixel_intrinsics
    from imavatar.drive.retarget import RetargetConfig

    W, H = FRAME
    kp = (np.stack([f.flame_keypoints for f in seq.frames]).astype(np.float64) + 1) / 2 * RES  # [N, 68, 2]
    kp[..., 0] += (W - RES) // 2
    driver = Driver(driver_head(), pixel_intrinsics(camera_intrinsics(W, H, focal), W, H),
                    DriveConfig(identity_frames=identity_frames, smooth=False,
                                retarget=RetargetConfig(mode="absolute")))
    dense = [None] * len(kp) if dense is None else dense
    steps = [s for i, (k, d) in enumerate(zip(kp, dense)) for s in driver.step_keypoints(k, i / 25, dense=d)]
    steps += driver.flush()
    params = [s.driver_parameters() for s in steps]
    return np.stack([p[0] for p in params]), np.stack([p[1] for p in params])


def run_motion(args, motion: str, skin: str, work: Path, coordinates: np.ndarray) -> tuple[list[dict], dict]:
    """One driver video: its accuracy rows, and (procedural skin) the latencies and the truth (68) row."""
    from imavatar.cli import main
    from imavatar.data.format import read_parameters, read_sequence

    name = motion if skin == "procedural" else f"{motion}_{skin}"
    seq_dir = synthesise(args.driver, args.seed, args.frames, motion, work / f"synth_{name}", skin)
    truth = read_sequence(seq_dir, check_images="none")
    focal = -float(truth.intrinsics[0])  # fx / S of the render; S is the 640x480 frame's shorter side
    video = work / f"driver_{name}.mp4"
    driver_video(seq_dir, video)
    out = work / f"drive_{name}"
    drive = ["drive", args.avatar, "--source", str(video), "--mode", "absolute", "--focal", f"{focal}",
             "--identity-frames", str(args.identity_frames), "--overwrite", "--quiet", "--no-images"]
    timings = {}
    runs = (("recording", []), ("live", ["--no-video"])) if skin == "procedural" else (("recording", []),)
    for run, extra in runs:
        folder = out if run == "recording" else work / f"drive_{name}_live"
        load_before = os.getloadavg()
        if main(drive + ["--out", str(folder)] + extra):
            raise SystemExit("imavatar drive failed")
        timings[run] = json.loads((folder / "timing.json").read_text())["summary"]
        timings[run]["load_average_before"], timings[run]["load_average_after"] = list(load_before), \
            list(os.getloadavg())
    fitted = read_sequence(out, check_images="none")
    live = [i for i, f in enumerate(fitted.frames) if not f.extra["calibration"]]
    true_e = np.stack([f.expression for f in truth.frames])
    true_p = np.stack([f.pose for f in truth.frames])
    got_e = np.stack([f.expression for f in fitted.frames])
    got_p = np.stack([f.pose for f in fitted.frames])
    sm_e, sm_p = read_parameters(out / "retargeted.json")  # absolute mode: the fit, One Euro smoothed
    row = dict(motion=motion, skin=skin)
    rows = [dict(row, keypoints="face mesh",
                 **accuracy(got_e[live], got_p[live], true_e[live], true_p[live], coordinates)),
            dict(row, keypoints="face mesh, all frames", **accuracy(got_e, got_p, true_e, true_p, coordinates)),
            dict(row, keypoints="face mesh, smoothed",
                 **accuracy(sm_e[live], sm_p[live], true_e[live], true_p[live], coordinates))]
    if skin == "procedural":  # the truth is the skin's: the same parameters under either
        e, p = truth_keypoint_fit(truth, args.identity_frames, focal)
        rows.append(dict(row, keypoints="truth (68)",
                         **accuracy(e[live], p[live], true_e[live], true_p[live], coordinates)))
        e, p = truth_keypoint_fit(truth, args.identity_frames, focal, true_dense_points(truth, args.driver))
        rows.append(dict(row, keypoints="truth (68 + dense)",
                         **accuracy(e[live], p[live], true_e[live], true_p[live], coordinates)))
    return rows, timings


def _met(name: str, value: float) -> str:
    op, target = TARGETS[name]
    ok = value >= target if op == ">=" else value <= target
    return f"{'met' if ok else 'MISSED'} ({op} {target:g})"


def report(rows: list[dict], timing: dict, args) -> None:
    print(f"driver {args.driver} (seed {args.seed}, {args.frames} frames at {RES} px in {FRAME[0]}x{FRAME[1]}), "
          f"avatar {args.avatar}, mode absolute, identity from the first {args.identity_frames} frames")
    print()
    print(f"{'motion':9s} {'skin':11s} {'keypoints':22s} {'frames':>6s} {'jaw corr':>9s} {'neck deg':>9s} "
          f"{'centred':>8s} "
          f"{'expr PC corr':>13s} {'PC gain':>8s} {'coeff10 corr':>13s}")
    for r in rows:
        print(f"{r['motion']:9s} {r['skin']:11s} {r['keypoints']:22s} {r['frames']:6d} {r['jaw_corr']:9.3f} "
              f"{r['neck_deg']:9.2f} {r['neck_centred_deg']:8.2f} {r['expr_pc_corr']:13.3f} {r['expr_pc_gain']:8.2f} "
              f"{r['expr10_corr']:13.3f}")
    for r in rows:
        if r["keypoints"] == "face mesh":
            print(f"  {r['motion']}, {r['skin']}: jaw {_met('jaw_corr', r['jaw_corr'])}, "
                  f"neck {_met('neck_deg', r['neck_deg'])}, expression {_met('expr_pc_corr', r['expr_pc_corr'])}")
    if timing is None:
        return
    print()
    rec, live = timing["recording"], timing["live"]
    print(f"latency at {FRAME[0]}x{FRAME[1]}, moderate motion ({live['frames_timed']} frames fitted one by one; "
          f"mesh view {FRAME[1]}x{FRAME[1]}; {live['cpus']} CPUs)")
    print(f"  live: no mp4 encoder (--no-video), load average {live['load_average_before'][0]:.2f} before, "
          f"{live['load_average_after'][0]:.2f} after; recording: writing driven.mp4 too, load average "
          f"{rec['load_average_before'][0]:.2f} before, {rec['load_average_after'][0]:.2f} after")
    print(f"{'stage':20s} {'live mean':>10s} {'p50':>7s} {'p95':>7s} {'recording mean':>15s}")
    for stage in ("capture", "detect", "fit", "retarget", "render", "capture_to_output"):
        s, r = live[f"{stage}_ms"], rec[f"{stage}_ms"]
        print(f"{stage + ' ms':20s} {s['mean']:10.1f} {s['p50']:7.1f} {s['p95']:7.1f} {r['mean']:15.1f}")
    print(f"{'fps (all frames)':20s} {live['fps']:10.1f} {'':7s} {'':7s} {rec['fps']:15.1f}")
    c2o = live["capture_to_output_ms"]["mean"]
    print(f"capture to output (live) {c2o:.1f} ms mean: {_met('capture_to_output_ms', c2o)}, ratio to the target "
          f"{c2o / TARGETS['capture_to_output_ms'][1]:.2f}; the fps include the identity's batch fit "
          f"({live['identity_fit_ms'] / 1000:.1f} s)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--driver", default="builtin:1", help="the driving subject (not the avatar's)")
    p.add_argument("--avatar", default="builtin:0", help="CKPT of `imavatar drive` (builtin:K, a checkpoint)")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--identity-frames", type=int, default=25)
    p.add_argument("--motion", nargs="+", default=["moderate", "test"], choices=sorted(MOTIONS))
    p.add_argument("--skin", nargs="+", default=["procedural", "photo"], choices=sorted(SKINS))
    p.add_argument("--work", default=None, help="keep the renders and outputs here (reused when present)")
    p.add_argument("--json", default=None, help="also write the figures here")
    args = p.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory(prefix="bench-drive-") as tmp:
        work = Path(args.work or tmp)
        work.mkdir(parents=True, exist_ok=True)
        rows, timing = [], None
        t0 = time.perf_counter()
        coordinates = expression_coordinates()
        for skin in args.skin:
            for motion in args.motion:
                r, t = run_motion(args, motion, skin, work, coordinates)
                rows += r
                if "live" in t and (motion == "moderate" or timing is None):  # latency: the moderate run's
                    timing = t
        report(rows, timing, args)
        print(f"\n({time.perf_counter() - t0:.0f} s in all)")
        if args.json:
            Path(args.json).write_text(json.dumps({"rows": rows, "latency": timing}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
