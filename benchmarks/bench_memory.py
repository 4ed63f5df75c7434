"""Long videos in bounded memory: peak RSS and training speed against the number of frames.

    python benchmarks/bench_memory.py [--frames 5000] [--res 512] [--train-res 64,512] [--steps 20] [--json out.json]

Synthesises (once, cached in --data-dir) a subject with --frames training frames at --res
pixels, then in a fresh process per (size, training resolution) trains the `cpu` preset for
--steps steps, saves, and evaluates a few frames of the same split, reporting the peak
resident memory of training and of training + evaluation, and steps/s; then it alternates
steps on the small and the large dataset in one process for the step-time ratio (other load
on the machine slows both alike). Frames are resized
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
import json, resource, sys, time, shutil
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
t0 = time.perf_counter()
for _ in range(steps):
    trainer.train_step()
step_s = (time.perf_counter() - t0) / steps
train_rss, cached = rss(), trainer.dataset.cached
trainer.save()
del trainer
evaluate(load_trained_avatar(run + "/ckpt.pt"), data, split="train", resolution=min(res, 128), max_frames=3,
         mesh_resolution=32, progress=False)
print(json.dumps({"peak_rss_gb": rss(), "train_peak_rss_gb": train_rss, "steps_per_s": 1 / step_s,
                  "load_s": load_s, "cached": cached}))
"""

# Step time of the small and the large dataset, steps interleaved in one process so that other
# load on the machine slows both alike (the medians' ratio is the figure of merit).
PAIR_CHILD = r"""
import json, shutil, statistics, sys, time
from imavatar.train.config import TrainConfig
from imavatar.train.trainer import Trainer
small, big, steps, res = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
trainers = []
for data in (small, big):
    shutil.rmtree(data + "/_bench_pair", ignore_errors=True)
    t = Trainer(data, data + "/_bench_pair", TrainConfig(resolution=res, val_every=10**9, ckpt_every=10**9),
                progress=False)
    t.train_step()
    trainers.append(t)
times = [[], []]
for _ in range(steps):
    for k, t in enumerate(trainers):
        t0 = time.perf_counter()
        t.train_step()
        times[k].append(time.perf_counter() - t0)
print(json.dumps({"small_step_s": statistics.median(times[0]), "big_step_s": statistics.median(times[1])}))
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
    p.add_argument("--data-dir", default="benchmarks/_data")
    p.add_argument("--json")
    args = p.parse_args()
    root = Path(args.data_dir)
    rows, datas = [], {}
    for frames in (args.small_frames, args.frames):
        datas[frames] = data = root / f"mem_{frames}_{args.res}"
        synth_s = synth(data, frames, args.res)
        for train_res in (int(r) for r in args.train_res.split(",")):
            rows.append({"frames": frames, "res": args.res, "train_res": train_res, "synth_s": synth_s,
                         **measure(data, args.steps, train_res)})
    ratios = {}
    for train_res in (int(r) for r in args.train_res.split(",")):
        pair = _child(PAIR_CHILD, datas[args.small_frames], datas[args.frames], args.steps, train_res)
        ratios[train_res] = pair["big_step_s"] / pair["small_step_s"]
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
    print(f"median step time {args.frames} / {args.small_frames} frames, interleaved in one process: {text} "
          f"(target ~1); peak RSS target <= 4 GB: {'met' if result['peak_rss_gb'] <= 4 else 'NOT met'}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
