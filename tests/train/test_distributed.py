"""Data-parallel training (gloo, 2 CPU processes) gives the parameters of one process."""
import socket

import pytest
import torch
import torch.multiprocessing as mp

from imavatar.render.config import TracerConfig
from imavatar.train.checkpoint import load_checkpoint
from imavatar.train.config import TrainConfig
from imavatar.train.trainer import Trainer

pytestmark = [pytest.mark.gl, pytest.mark.slow]

FLAGS = dict(resolution=32, rays=128, ckpt_every=100, val_every=1000, eikonal_points=32, lr=1e-3, init="sphere",
             tracing=TracerConfig(mesh_refresh_every=4, mesh_resolution=32))
STEPS = 3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, data: str, run: str) -> None:
    import os

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank))
    torch.set_num_threads(1)
    trainer = Trainer(data, run, TrainConfig(**FLAGS), progress=False)
    assert trainer.dist.world_size == world
    trainer.train_step()  # gradients of the first step stay in .grad until the next one
    if rank == 0:
        torch.save([p.grad.clone() for p in trainer.trainable_parameters()], os.path.join(run, "grads.pt"))
    trainer.run(iters=STEPS)
    torch.distributed.destroy_process_group()


def test_two_gloo_ranks_match_one_process(tiny_dataset, tmp_path):
    run = tmp_path / "ddp"
    mp.start_processes(_worker, args=(2, _free_port(), str(tiny_dataset), str(run)), nprocs=2, join=True,
                       start_method="spawn")
    ddp = load_checkpoint(run / "ckpt.pt")
    assert ddp["step"] == STEPS
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        single = Trainer(tiny_dataset, tmp_path / "single", TrainConfig(**FLAGS), progress=False)
        single.train_step()
        grads = [p.grad.clone() for p in single.trainable_parameters()]
        single.run(iters=STEPS)
    finally:
        torch.set_num_threads(threads)
    # the summed per-rank gradients are the whole batch's gradient (not twice it)
    for g1, g2 in zip(grads, torch.load(run / "grads.pt")):
        assert torch.allclose(g1, g2, rtol=1e-4, atol=1e-7)
    # Adam turns float-rounding differences of near-zero gradients into steps of up to ~lr
    for name, value in single.avatar.state_dict().items():
        assert torch.allclose(value, ddp["model"][name], atol=1e-4), name
    # and the run resumes in one process, whatever the number of ranks that wrote it
    resumed = Trainer(tiny_dataset, run, resume=True, progress=False)
    resumed.run(iters=STEPS + 1)
    assert resumed.step == STEPS + 1
