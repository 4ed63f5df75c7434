"""Long videos in bounded memory: peak RSS and training speed against the number of frames.

    python benchmarks/bench_memory.py [--frames 5000] [--res 512] [--steps 20] [--json out.json]

Synthesises (once, cached in --data-dir) a subject with --frames training frames at --res
pixels, then in a fresh process per size trains the `cpu` preset for --steps steps and
reports the peak resident memory and steps/s. Images are decoded once, resized to the
training resolution and cached as uint8, so memory grows with frames x train_res^2 x 4
bytes, not with the source resolution; the step time must not depend on the frame count.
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
data, run, steps, res = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
shutil.rmtree(run, ignore_errors=True)
t0 = time.perf_counter()
trainer = Trainer(data, run, TrainConfig(resolution=res, val_every=10**9, ckpt_every=10**9), progress=False)
load_s = time.perf_counter() - t0
trainer.train_step()  # warm-up: first coarse mesh, rasteriser context
t0 = time.perf_counter()
for _ in range(steps):
    trainer.train_step()
step_s = (time.perf_counter() - t0) / steps
print(json.dumps({"peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
                  "steps_per_s": 1 / step_s, "load_s": load_s, "frames": len(trainer.dataset)}))
"""


def synth(data: Path, frames: int, res: int) -> float:
    if (data / "train" / "flame_params.json").is_file():
        return 0.0
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "imavatar", "synth", "--out", str(data), "--res", str(res),
                    "--train-frames", str(frames), "--test-frames", "10", "--overwrite"], check=True)
    return time.perf_counter() - t0


def measure(data: Path, steps: int, train_res: int) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(data), str(data / "_bench_run"), str(steps), str(train_res)],
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=5000)
    p.add_argument("--small-frames", type=int, default=200, help="the comparison size for step-time independence")
    p.add_argument("--res", type=int, default=512)
    p.add_argument("--train-res", type=int, default=64)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--data-dir", default="benchmarks/_data")
    p.add_argument("--json")
    args = p.parse_args()
    root = Path(args.data_dir)
    rows = []
    for frames in (args.small_frames, args.frames):
        data = root / f"mem_{frames}_{args.res}"
        synth_s = synth(data, frames, args.res)
        row = {"frames": frames, "res": args.res, "synth_s": synth_s, **measure(data, args.steps, args.train_res)}
        rows.append(row)
    big, small = rows[-1], rows[0]
    result = {"frames": big["frames"], "res": args.res, "peak_rss_gb": big["peak_rss_gb"],
              "steps_per_s": big["steps_per_s"], "synth_s": big["synth_s"], "load_s": big["load_s"],
              "steps_per_s_small": small["steps_per_s"], "peak_rss_gb_small": small["peak_rss_gb"],
              "step_time_ratio": small["steps_per_s"] / big["steps_per_s"]}
    print(f"{'frames':>7} {'res':>5} {'synth s':>8} {'load s':>7} {'peak RSS GB':>12} {'steps/s':>8}")
    for r in rows:
        print(f"{r['frames']:>7} {r['res']:>5} {r['synth_s']:>8.1f} {r['load_s']:>7.1f} {r['peak_rss_gb']:>12.2f} "
              f"{r['steps_per_s']:>8.3f}")
    print(f"step time {args.frames} frames / {args.small_frames} frames: {result['step_time_ratio']:.2f}x "
          f"(target ~1); peak RSS target <= 4 GB: {'met' if result['peak_rss_gb'] <= 4 else 'NOT met'}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
