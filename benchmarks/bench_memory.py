"""Long videos in bounded memory: peak RSS and training speed against the number of frames.

    python benchmarks/bench_memory.py [--frames 5000] [--res 512] [--train-res 64,512] [--steps 20] [--repeats 2] [--json out.json]

Synthesises (once, cached in --data-dir) a subject with --frames training frames at --res
pixels, then in a fresh process per (size, training resolution) trains the `cpu` preset for
--steps steps, saves, and evaluates a few frames of the same split, reporting the peak
resident memory of training and of training + evaluation, and the median steps/s. The two
sizes are measured --repeats times, alternating, and the fastest median of each counts (what
varies between repeats is other load on the machine). Frames are resized
to the training resolution and cached as uint8 while the split fits the dataset's cache
budget (2 GB), and decoded on access beyond it; evaluation reads each frame once. The step
time must not depend on the frame count.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

CHILD = r"""
import json, resource, shutil, sys, time
from imavatar.train.config import TrainConfig
from imavatar.train.trainer import Trainer
from imavatar.train.model_io import load_trained_avatar
from imavatar.eval.evaluate import evaluate
data, run, steps, res = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
shutil.rmtree(run, ignore_errors=True)
t0 = time.perf_counter()
trainer = Trainer(data, run, TrainConfig(resolution=res, val_every=10**9, ckpt_every=10**9), progress=False)
load_s = time.perf_counter() - t0
trainer.train_step()  # warm-up: first coarse mesh, rasteriser context
times = []
for _ in range(steps):
    t0 = time.perf_counter()
    trainer.train_step()
    times.append(time.perf_counter() - t0)
step_s = sorted(times)[len(times) // 2]  # median: a coarse-mesh refresh or a load spike does not count
train_rss, cached = rss(), trainer.dataset.cached
trainer.save()
del trainer
evaluate(load_trained_avatar(run + "/ckpt.pt"), data, split="train", resolution=min(res, 128), max_frames=3,
         mesh_resolution=32, progress=False)
print(json.dumps({"peak_rss_gb": rss(), "train_peak_rss_gb": train_rss, "steps_per_s": 1 / step_s,
                  "load_s": load_s, "cached": cached}))
"""

def synth(data: Path, frames: int, res: int) -> float:
    """Synthesise once; -> the seconds it took (recorded beside the data for later runs)."""
    record = data / "_synth_s.json"
    if (data / "train" / "flame_params.json").is_file():
        return json.loads(record.read_text())["synth_s"] if record.is_file() else float("nan")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "imavatar", "synth", "--out", str(data), "--res", str(res),
                    "--train-frames", str(frames), "--test-frames", "10", "--overwrite"], check=True)
    seconds = time.perf_counter() - t0
    record.write_text(json.dumps({"synth_s": seconds}))
    return seconds


def _child(code: str, *args) -> dict:
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(data: Path, steps: int, train_res: int) -> dict:
    return _child(CHILD, data, data / "_bench_run", steps, train_res)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=5000)
    p.add_argument("--small-frames", type=int, default=200, help="the comparison size for step-time independence")
    p.add_argument("--res", type=int, default=512)
    p.add_argument("--train-res", default="64,512", help="comma list of training resolutions")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--repeats", type=int, default=2, help="measurements per size, alternating (the fastest counts)")
    p.add_argument("--data-dir", default="benchmarks/_data")
    p.add_argument("--json")
    args = p.parse_args()
    root = Path(args.data_dir)
    datas = {frames: root / f"mem_{frames}_{args.res}" for frames in (args.small_frames, args.frames)}
    synth_s = {frames: synth(data, frames, args.res) for frames, data in datas.items()}
    rows = []
    for train_res in (int(r) for r in args.train_res.split(",")):
        best: dict = {}
        for _ in range(args.repeats):  # small and large alternate in time, so slow spells hit both
            for frames, data in datas.items():
                m = measure(data, args.steps, train_res)
                prev = best.get(frames)
                if prev is not None:
                    m["peak_rss_gb"] = max(m["peak_rss_gb"], prev["peak_rss_gb"])
                    m["train_peak_rss_gb"] = max(m["train_peak_rss_gb"], prev["train_peak_rss_gb"])
                    m["steps_per_s"] = max(m["steps_per_s"], prev["steps_per_s"])
                best[frames] = m
        rows += [{"frames": f, "res": args.res, "train_res": train_res, "synth_s": synth_s[f], **m}
                 for f, m in best.items()]
    ratios = {r["train_res"]: s["steps_per_s"] / r["steps_per_s"] for r in rows if r["frames"] == args.frames
              for s in rows if s["frames"] == args.small_frames and s["train_res"] == r["train_res"]}
    big = [r for r in rows if r["frames"] == args.frames]
    result = {"frames": args.frames, "res": args.res, "peak_rss_gb": max(r["peak_rss_gb"] for r in big),
              "steps_per_s": big[0]["steps_per_s"], "synth_s": big[0]["synth_s"], "rows": rows,
              "step_time_ratio": ratios}
    print(f"{'frames':>7} {'res':>5} {'train res':>9} {'cached':>6} {'synth s':>8} {'load s':>7} "
          f"{'train RSS GB':>12} {'+eval RSS GB':>12} {'steps/s':>8}")
    for r in rows:
        print(f"{r['frames']:>7} {r['res']:>5} {r['train_res']:>9} {str(r['cached']):>6} {r['synth_s']:>8.1f} "
              f"{r['load_s']:>7.1f} {r['train_peak_rss_gb']:>12.2f} {r['peak_rss_gb']:>12.2f} {r['steps_per_s']:>8.3f}")
    text = ", ".join(f"{k} px {v:.2f}x" for k, v in ratios.items())
    print(f"step time {args.frames} / {args.small_frames} frames (best median of {args.repeats}): {text} "
          f"(target ~1); peak RSS target <= 4 GB: {'met' if result['peak_rss_gb'] <= 4 else 'NOT met'}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
