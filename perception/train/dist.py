"""One process or ``torchrun``: DistributedDataParallel with the gloo backend (the CPU's).

``torchrun --nproc-per-node N -m app.cli train ...`` sets ``RANK``, ``WORLD_SIZE``,
``MASTER_ADDR`` and ``MASTER_PORT``; with ``WORLD_SIZE`` > 1 the process group is
started here, every rank trains on its ``DistributedSampler`` shard, and rank 0
alone writes the log and the checkpoints.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class World:
    rank: int
    size: int

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1


def start() -> World:
    """Join the process group when launched by torchrun (WORLD_SIZE > 1); else a world of one."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size <= 1:
        return World(0, 1)
    if not dist.is_initialized():
        dist.init_process_group(backend="gloo")
    return World(dist.get_rank(), dist.get_world_size())


def stop(world: World) -> None:
    if world.distributed and dist.is_initialized():
        dist.destroy_process_group()


def barrier(world: World) -> None:
    if world.distributed:
        dist.barrier()


def all_sum(world: World, values: torch.Tensor) -> torch.Tensor:
    """The element-wise sum of ``values`` over all ranks (float64 on the CPU)."""
    values = values.detach().to(torch.float64).clone()
    if world.distributed:
        dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values


def default_threads(world: World) -> int:
    """Torch threads per process: the cores shared out among the processes (at least one)."""
    return max(1, (os.cpu_count() or 1) // world.size)
