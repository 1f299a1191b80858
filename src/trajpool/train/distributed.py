"""Data-parallel helpers: ``torchrun --nproc_per_node N -m trajpool train …`` (DDP, nanoGPT style).

Each epoch's shuffled order is the same on every rank (same seed); a global batch of
``batch_size × world`` consecutive indices is cut into ``world`` slices, rank r taking slice r. DDP
averages gradients, so N ranks with batch b take the same step as one process with batch N·b when the
loss is a per-sample mean (see ``tests/test_ddp.py`` for the exact statement). One ``is_main`` flag
guards every side effect (files, logs, progress bar).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world > 1


def setup(device: str = "cpu") -> DistInfo:
    """Join the process group when launched by torchrun (``WORLD_SIZE`` > 1); a no-op otherwise.

    Backend: NCCL for CUDA, gloo for CPU. On CUDA each rank uses ``cuda:LOCAL_RANK``.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    if not dist.is_initialized():
        backend = "nccl" if device.startswith("cuda") else "gloo"
        if backend == "nccl":
            torch.cuda.set_device(local_rank)
        dist.init_process_group(backend=backend)
    return DistInfo(rank=rank, world=world, local_rank=local_rank)


def teardown(info: DistInfo) -> None:
    if info.enabled and dist.is_initialized():
        dist.destroy_process_group()


def rank_slice(global_batch: np.ndarray, info: DistInfo) -> np.ndarray:
    """This rank's contiguous share of one global batch (equal shares: the caller drops the remainder)."""
    per = len(global_batch) // info.world
    return global_batch[info.rank * per:(info.rank + 1) * per]


def shard(indices: np.ndarray, info: DistInfo) -> np.ndarray:
    """Every world-th index starting at rank (for evaluation: shards are disjoint and cover everything)."""
    return indices[info.rank::info.world]


def all_reduce_sum(array: np.ndarray, info: DistInfo) -> np.ndarray:
    """Sum a float64/int64 numpy array over the ranks (identity in one process)."""
    if not info.enabled:
        return array
    t = torch.from_numpy(np.ascontiguousarray(array)).clone()
    if dist.get_backend() == "nccl":
        t = t.cuda()
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t.cpu().numpy()


def all_reduce_mean(value: float, info: DistInfo) -> float:
    if not info.enabled:
        return value
    return float(all_reduce_sum(np.array([value], np.float64), info)[0] / info.world)


def barrier(info: DistInfo) -> None:
    if info.enabled:
        dist.barrier()
