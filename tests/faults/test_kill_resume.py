"""kill -9 at random moments: --resume always finds a valid checkpoint and ends where an
uninterrupted run with the same seed ends."""
import os
import random
import signal
import subprocess
import sys
import time

import pytest
import torch

from imavatar.render.config import TracerConfig
from imavatar.train.checkpoint import load_checkpoint
from imavatar.train.config import TrainConfig
from imavatar.train.trainer import Trainer

pytestmark = [pytest.mark.gl, pytest.mark.slow]

TRACING = dict(mesh_refresh_every=4, mesh_resolution=32)
FLAGS = dict(resolution=32, rays=128, ckpt_every=1, val_every=1000, eikonal_points=32, lr=1e-3, init="sphere")
ITERS = 20


def _cli(data, run, resume: bool) -> list:
    cmd = [sys.executable, "-m", "imavatar", "train", "--data", str(data), "--out", str(run), "--iters", str(ITERS),
           "--device", "cpu", "--quiet"]
    if resume:
        return cmd + ["--resume"]
    for key, value in {**FLAGS, **TRACING}.items():
        cmd += ["--" + key.replace("_", "-"), str(value)]
    return cmd


def _steps_logged(run) -> int:
    path = run / "scalars.csv"
    return max(0, len(path.read_text().splitlines()) - 1) if path.exists() else 0


def test_kill_9_then_resume_matches_uninterrupted(tiny_dataset, tmp_path):
    rng = random.Random(0)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    run = tmp_path / "killed"
    kills = 0
    for attempt in range(3):
        proc = subprocess.Popen(_cli(tiny_dataset, run, resume=attempt > 0), env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        start = _steps_logged(run)
        deadline = time.time() + 120
        while proc.poll() is None and _steps_logged(run) <= start and time.time() < deadline:
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.4))  # somewhere inside a step or a checkpoint write
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait()
        state = load_checkpoint(run / "ckpt.pt")  # never corrupt
        assert 0 <= state["step"] <= ITERS
    assert kills >= 2
    done = subprocess.run(_cli(tiny_dataset, run, resume=True), env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    killed = load_checkpoint(run / "ckpt.pt")
    assert killed["step"] == ITERS

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the same reduction order as the single-threaded subprocesses
    try:
        straight = Trainer(tiny_dataset, tmp_path / "straight", TrainConfig(**FLAGS, tracing=TracerConfig(**TRACING)),
                           progress=False)
        straight.run(iters=ITERS)
    finally:
        torch.set_num_threads(threads)
    for name, value in straight.avatar.state_dict().items():
        assert torch.allclose(value, killed["model"][name], atol=1e-5), name
