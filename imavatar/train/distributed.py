"""Data-parallel training on torch.distributed (gloo on CPUs, nccl on GPUs).

Launched by torchrun (`torchrun --nproc_per_node N -m imavatar train ...`), every rank
draws the same global batch from the shared seed and keeps its slice of the rays;
losses are scaled by slice / global size, so the all-reduced (summed) gradients are
those of the whole batch on one process. Only rank 0 writes checkpoints and logs.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass
class DistContext:
    rank: int = 0
    world_size: int = 1

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls, device: torch.device) -> "DistContext":
        """The torchrun environment (WORLD_SIZE, RANK); a single process without it."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        return cls(dist.get_rank(), dist.get_world_size())

    def shard(self, n: int) -> slice:
        """This rank's contiguous part of n items (the parts cover 0..n-1 in order)."""
        per, extra = divmod(n, self.world_size)
        start = self.rank * per + min(self.rank, extra)
        return slice(start, start + per + (1 if self.rank < extra else 0))

    def all_reduce_grads(self, params) -> None:
        if not self.enabled:
            return
        for p in params:
            if p.grad is None:
                p.grad = torch.zeros_like(p)
            dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)

    def all_true(self, flag: bool) -> bool:
        """True only when the flag holds on every rank (e.g. 'this step is finite')."""
        if not self.enabled:
            return flag
        t = torch.tensor([0.0 if flag else 1.0])
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return bool(t.item() == 0)

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()
