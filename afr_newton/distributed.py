"""Data-parallel training with torch.distributed (NCCL on GPUs, gloo on CPUs), launched by torchrun.

Each rank simulates its own shard of worlds on its own device with its own seed. Gradients are
all-reduced (mean) after every backward pass, the KL that drives the adaptive learning rate and the
advantage statistics are averaged, the observation normalisers merge their sums, and episode statistics
(success rates, curriculum levels) are summed before logging, so every rank takes the same step. Only
rank 0 logs and writes checkpoints; the checkpoint holds every rank's env state.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def from_environment() -> DistInfo:
    """Rank, world size and local rank from torchrun's environment variables (1 process if unset)."""
    return DistInfo(int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1")),
                    int(os.environ.get("LOCAL_RANK", "0")))


def init(info: DistInfo, device: str) -> None:
    if info.enabled and not dist.is_initialized():
        backend = "nccl" if device.startswith("cuda") else "gloo"
        if backend == "nccl":
            torch.cuda.set_device(info.local_rank)
        dist.init_process_group(backend=backend)


def all_reduce_mean_gradients(params: Sequence[torch.nn.Parameter]) -> None:
    """Average the gradients of ``params`` over all ranks (one flat all-reduce)."""
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    flat /= dist.get_world_size()
    offset = 0
    for g in grads:
        n = g.numel()
        g.copy_(flat[offset:offset + n].view_as(g))
        offset += n


def all_reduce_mean(x: torch.Tensor) -> torch.Tensor:
    y = x.detach().clone()
    dist.all_reduce(y, op=dist.ReduceOp.SUM)
    return y / dist.get_world_size()


def all_reduce_sum(x: torch.Tensor) -> torch.Tensor:
    y = x.detach().clone()
    dist.all_reduce(y, op=dist.ReduceOp.SUM)
    return y


def broadcast_module(module: torch.nn.Module, src: int = 0) -> None:
    """Make every rank start from rank 0's parameters and buffers."""
    for t in list(module.parameters()) + list(module.buffers()):
        dist.broadcast(t.data, src=src)


def gather_objects(obj, world_size: int, rank: int):
    """Rank 0 gets the list of every rank's ``obj``; others get None."""
    out = [None] * world_size if rank == 0 else None
    dist.gather_object(obj, out, dst=0)
    return out


def hooks(info: DistInfo) -> dict:
    """The runner's reduction hooks for this process group (empty for one process)."""
    if not info.enabled:
        return {}
    return {"reduce_gradients": all_reduce_mean_gradients, "reduce_scalar": all_reduce_mean,
            "reduce_sum": all_reduce_sum, "rank": info.rank, "world_size": info.world_size}
