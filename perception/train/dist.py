"""One process or ``torchrun``: DistributedDataParallel, gloo on the CPU (nccl on CUDA GPUs).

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
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1


def resolve_device(name: str) -> torch.device:
    """``auto``: a CUDA GPU when there is one, else the CPU; ``cuda`` without a GPU is an error."""
    if name not in ("auto", "cpu", "cuda"):
        raise ValueError(f"--device must be auto, cpu or cuda, got {name!r}")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA GPU is available to this torch build")
    return torch.device("cuda" if name == "cuda" or (name == "auto" and torch.cuda.is_available()) else "cpu")


def start(device: str = "cpu") -> World:
    """Join the process group when launched by torchrun (WORLD_SIZE > 1); else a world of one.

    On CUDA each rank takes the GPU ``LOCAL_RANK`` and the backend is nccl; on the CPU gloo.
    """
    dev = resolve_device(device)
    if dev.type == "cuda":
        dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(dev)
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size <= 1:
        return World(0, 1, dev)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
    return World(dist.get_rank(), dist.get_world_size(), dev)


def stop(world: World) -> None:
    if world.distributed and dist.is_initialized():
        dist.destroy_process_group()


def barrier(world: World) -> None:
    if world.distributed:
        dist.barrier()


def all_sum(world: World, values: torch.Tensor) -> torch.Tensor:
    """The element-wise sum of ``values`` over all ranks (returned as float64 on the CPU)."""
    values = values.detach().to(world.device, torch.float64).clone()
    if world.distributed:
        dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values.cpu()


def default_threads(world: World) -> int:
    """Torch threads per process: the cores shared out among the processes (at least one)."""
    return max(1, (os.cpu_count() or 1) // world.size)
