"""The built-in identity space: registration quality, cost, and identity fitting on videos.

    python benchmarks/bench_identity.py [--subjects 1000 1001 1002] [--frames 40] [--skip-registration]
                                        [--keypoints builtin ibug] [--priors 0.03] [--cache DIR] [--skip-astronaut]
                                        [--dense [WEIGHT ...]]

1. registration quality over every subject the space is built from: distance of the registered
   skin vertices to the subject's own sdf, smallest triangle angle, flipped faces;
2. cost: building the space cold (no cache) and loading it from the cache;
3. an unseen subject (builtin:K, K >= 1000) rendered (no detail) to an mp4 and run through
   `imavatar preprocess` with the built-in space (shape fitted) and with builtin:0 (no identity,
   the behaviour before the space): landmark RMS and the neutral template's distance to the true
   subject (registered to the same topology), for each keypoint convention (`--keypoints`:
   'builtin', the face mesh calibrated to the built-in head, preprocess's default for it; 'ibug',
   the plain vertex mapping used before the calibration) and shape prior (`--priors`);
   subjects 1..200 are the space's training range (for tuning the prior), K >= 1000 unseen;
   `--dense` adds fits that also use every face-mesh point through the dense correspondence
   table (preprocess/dense.py), one per dense weight given (default the tracker's), with the shape
   fitted (rows '.../with_shape_dense...');
4. the astronaut clip of the tests: fit error with and without identity (and dense, with `--dense`).
Needs mediapipe (scripts/setup_preprocess.sh). Prints one JSON object.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "preprocess"))


def registration_quality(subjects) -> dict:
    from imavatar.morphable.builtin.anatomy import anatomy_for
    from imavatar.morphable.builtin.registration import registered_surface, surface_quality

    rows = [surface_quality(registered_surface(int(k)), anatomy_for(int(k))) for k in subjects]
    ref = surface_quality(registered_surface(0), anatomy_for(0))
    flips = np.array([r["flipped"] for r in rows])
    return {"subjects": len(rows), "sdf_max_mm": 1e3 * max(r["sdf_max"] for r in rows),
            "sdf_mean_mm": 1e3 * float(np.mean([r["sdf_mean"] for r in rows])),
            "min_angle_deg": min(r["min_angle"] for r in rows), "reference_min_angle_deg": ref["min_angle"],
            "flipped_max": int(flips.max()), "flipped_mean": float(flips.mean()),
            "reference_flipped": ref["flipped"], "subjects_with_flips_beyond_reference": int((flips > ref["flipped"]).sum())}


def space_cost(cache_dir: Path) -> dict:
    import os

    from imavatar.morphable.builtin import shape_space

    os.environ["IMAVATAR_CACHE_DIR"] = str(cache_dir)
    t = time.perf_counter()
    space = shape_space.builtin_shape_space()
    cold = time.perf_counter() - t
    shape_space._cached_space.cache_clear()
    t = time.perf_counter()
    shape_space.builtin_shape_space()
    return {"build_s": cold, "load_s": time.perf_counter() - t, "components": space.n_shape,
            "explained": float(space.explained.sum()), "explained_first_10": space.explained[:10].round(4).tolist()}


def run_preprocess(video: Path, out: Path, subject: str, keypoints: str = "auto", prior: float | None = None,
                   dense_weight: float | None = None) -> dict:
    """dense_weight: None fits the 68 (+2) points only, else also the dense points with this weight."""
    from imavatar.morphable.builtin.shape_space import FIT_PRIOR, builtin_shape_space
    from imavatar.morphable.subject import SPACE_SUBJECT, resolve_subject
    from imavatar.preprocess.pipeline import PreprocessConfig, preprocess

    shape_dirs, cfg = None, PreprocessConfig(keypoints=keypoints, dense=dense_weight is not None)
    if dense_weight is not None:
        cfg.tracking.dense_weight = dense_weight
    if subject == SPACE_SUBJECT:  # as `imavatar preprocess` does by default
        space = builtin_shape_space()
        spec, shape_dirs = space.head, space.shape_dirs
        cfg.tracking.shape_prior = FIT_PRIOR if prior is None else prior
    else:
        spec = resolve_subject(subject)
    s = preprocess(video, out, spec, cfg, overwrite=True, progress=False, subject=subject, shape_dirs=shape_dirs)
    return {"fit_error_px": s["fit_error_px"], "fit_error_px_p95": s["fit_error_px_p95"],
            "shape_params": s["shape_params"], "kept": s["kept"], "frames": s["frames"],
            "dense_points": s["dense_points"], **({"dense_error_px": s["dense_error_px"]} if "dense_error_px" in s else {})}


def template_error(subject: str, shape_params, truth: np.ndarray) -> dict:
    """Distance (mm) of the fitted neutral template to the true one, directly and after the best
    uniform scale about the centroid (the head size is not observable from landmarks)."""
    from imavatar.morphable.subject import resolve_subject

    v = resolve_subject(subject, shape_params=np.asarray(shape_params)).v_template.astype(np.float64)
    d = np.linalg.norm(v - truth, axis=1)
    c, ct = v.mean(0), truth.mean(0)
    s = float(((v - c) * (truth - ct)).sum() / ((v - c) ** 2).sum())
    d_scaled = np.linalg.norm(s * (v - c) + ct - truth, axis=1)
    return {"mean_mm": 1e3 * float(d.mean()), "max_mm": 1e3 * float(d.max()),
            "scaled_mean_mm": 1e3 * float(d_scaled.mean()), "scale": s}


def unseen_subject(k: int, frames: int, tmp: Path, conventions=("builtin",), priors=(None,), dense=()) -> dict:
    from imavatar.data.format import read_sequence
    from imavatar.data.synth import SynthConfig, generate
    from imavatar.morphable.builtin import build_builtin_head
    from imavatar.morphable.builtin.shape_space import registered_head
    from preprocess_helpers import write_video

    generate(tmp / "synth", build_builtin_head(k), SynthConfig(resolution=256, train_frames=frames, test_frames=1),
             overwrite=True, progress=False)
    seq = read_sequence(tmp / "synth" / "train", check_images="none")
    video = tmp / f"builtin_{k}.mp4"
    write_video(video, [np.array(Image.open(seq.image_path(i)).convert("RGB")) for i in range(len(seq))])
    truth = registered_head(k).v_template.astype(np.float64)
    out = {}
    for conv in conventions:
        runs = [(f"with_shape_prior{p:g}" if len(priors) > 1 else "with_shape", "builtin:space", p, None) for p in priors]
        if conv == "builtin":
            runs += [(f"with_shape_dense{dw:g}" + (f"_prior{p:g}" if len(priors) > 1 else ""), "builtin:space", p, dw)
                     for dw in dense for p in priors]
        for name, subject, prior, dw in runs + [("without_shape", "builtin:0", None, None)]:
            r = run_preprocess(video, tmp / name, subject, conv, prior, dw)
            r["vertex_error"] = template_error(subject, r.pop("shape_params"), truth)
            out[f"{conv}/{name}"] = r
    return out


def astronaut(tmp: Path, conventions=("builtin",), dense=()) -> dict:
    from preprocess_helpers import astronaut_frames, write_video

    video = tmp / "astronaut.mp4"
    write_video(video, astronaut_frames(8))
    runs = [("with_shape", "builtin:space", None), ("without_shape", "builtin:0", None)]
    out = {}
    for conv in conventions:
        for name, subject, dw in runs + ([(f"with_shape_dense{dw:g}", "builtin:space", dw) for dw in dense]
                                         if conv == "builtin" else []):
            r = run_preprocess(video, tmp / f"astro_{name}", subject, conv, dense_weight=dw)
            out[f"{conv}/{name}"] = {k: v for k, v in r.items() if k != "shape_params"}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, nargs="+", default=[1000, 1001, 1002],
                    help="built-in subjects K to render (K >= 1000 unseen; 1..200 the space's training range)")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--keypoints", nargs="+", default=["builtin", "ibug"], choices=["builtin", "ibug"])
    ap.add_argument("--priors", type=float, nargs="+", default=None, help="shape prior weights (default FIT_PRIOR)")
    ap.add_argument("--dense", type=float, nargs="*", default=None,
                    help="also fit with the dense face-mesh points, one run per weight (none given: the tracker's default)")
    ap.add_argument("--skip-registration", action="store_true")
    ap.add_argument("--skip-astronaut", action="store_true")
    ap.add_argument("--cache", default=None, help="cache folder (default: a fresh temporary one, so the build is cold)")
    args = ap.parse_args()
    from imavatar.morphable.builtin.shape_space import BUILD_SUBJECTS
    from imavatar.preprocess.tracking import TrackingConfig

    dense = () if args.dense is None else (args.dense or [TrackingConfig().dense_weight])

    result = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        result["space"] = space_cost(Path(args.cache) if args.cache else tmp / "cache")
        if not args.skip_registration:
            result["registration"] = registration_quality(BUILD_SUBJECTS)
        for k in args.subjects:
            result[f"builtin:{k}"] = unseen_subject(k, args.frames, tmp, args.keypoints, args.priors or [None], dense)
            print(json.dumps({f"builtin:{k}": result[f"builtin:{k}"]}), file=sys.stderr, flush=True)
        if not args.skip_astronaut:
            result["astronaut"] = astronaut(tmp, args.keypoints, dense)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
