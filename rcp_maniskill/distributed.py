"""Multi-process data parallelism: `torchrun --nproc-per-node N -m rcp_maniskill.cli train ...`.

Without torchrun (WORLD_SIZE unset or 1) everything is a no-op and the model is used as is.
On CPU the gloo backend is used, on CUDA nccl. Each rank trains on its own slice of every epoch's
shuffled frame order; DDP all-reduces the gradients, and RcP's MoCo queue enqueues the positives
of all ranks (all-gather) so that every rank's queue stays identical.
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
    device: str = "cpu"

    @classmethod
    def from_env(cls, device: str) -> "DistContext":
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls(0, 1, device)
        rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
        if device == "cuda":
            torch.cuda.set_device(local)
            device = f"cuda:{local}"
        if not dist.is_initialized():
            dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
        return cls(rank, world, device)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def wrap(self, model: torch.nn.Module) -> torch.nn.Module:
        if self.world_size == 1:
            return model
        from torch.nn.parallel import DistributedDataParallel

        ids = [int(self.device.split(":")[1])] if self.device.startswith("cuda") else None
        return DistributedDataParallel(model, device_ids=ids)

    def barrier(self) -> None:
        if self.world_size > 1:
            dist.barrier()


def shutdown() -> None:
    """Destroy the process group, once, after the last run of a `train` call.

    A run must not destroy it for the next run to re-create: the new group's rendezvous reuses the
    store keys of the old one, and a rank may read its peer's old address and hang connecting to it."""
    if dist.is_initialized():
        dist.destroy_process_group()
