"""Training throughput on a dataset: seconds per step, rays per second and where a step goes.

    python benchmarks/bench_step.py --data DATA [--ckpt RUN/ckpt.pt] [--steps 30] [--json out.json]

With --ckpt the steps continue that checkpoint (a copy, in a temporary folder), so the profile is
the one of a trained avatar (its coarse mesh, its hair and shoulders) rather than of the template
start. One thread, as a laptop core. To compare two commits, run the same command in a worktree of
each, one after the other or side by side on separate cores. Prints one table; the JSON holds the
same figures.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch

# the phases of one fast trace (imavatar/render/fast.py) and of the step around it
TRACE_PHASES = ("mesh_seeds", "_refine_mesh_hits", "_march_band", "_seed_other_misses", "finish_misses")


def _timing(module, names: tuple[str, ...], totals: dict) -> None:
    """Wraps module.NAME for each name so its wall time adds up in totals[name]."""
    for name in names:
        fn = getattr(module, name)

        def timed(*a, _fn=fn, _name=name, **k):
            t = time.perf_counter()
            try:
                return _fn(*a, **k)
            finally:
                totals[_name] += time.perf_counter() - t
        setattr(module, name, timed)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="a dataset folder (imavatar preprocess / synth output)")
    p.add_argument("--ckpt", help="continue this checkpoint (its config is used); default: a fresh default run")
    p.add_argument("--steps", type=int, default=30, help="timed steps (after 3 warm-up steps)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    import imavatar.render.fast as fast
    import imavatar.render.renderer as renderer_module
    from imavatar.train.config import TrainConfig
    from imavatar.train.trainer import Trainer

    totals: dict = defaultdict(float)
    _timing(fast, TRACE_PHASES, totals)
    _timing(renderer_module, ("trace_fast",), totals)
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        run.mkdir()
        if args.ckpt:
            shutil.copy(args.ckpt, run / "ckpt.pt")
        t = Trainer(args.data, run, TrainConfig(), progress=False, resume=bool(args.ckpt))
        for _ in range(3):
            t.train_step()
        totals.clear()
        steps = []
        for _ in range(args.steps):
            t0 = time.perf_counter()
            t.train_step()
            steps.append(time.perf_counter() - t0)
        rays, size = t.cfg.rays, t.cfg.resolution
        t.close()
    n = args.steps
    step_s = statistics.median(steps)
    fig = {"data": args.data, "ckpt": args.ckpt, "resolution": size, "rays": rays, "threads": args.threads,
           "steps": n, "step_s_median": step_s, "step_s_mean": statistics.mean(steps),
           "rays_per_s": rays / step_s, "trace_s": totals["trace_fast"] / n}
    fig.update({f"{k.strip('_')}_s": totals[k] / n for k in TRACE_PHASES})
    fig["rest_of_step_s"] = statistics.mean(steps) - fig["trace_s"]
    print(f"{'figure':28s} value")
    for k, v in fig.items():
        print(f"{k:28s} {v:.3f}" if isinstance(v, float) else f"{k:28s} {v}")
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
