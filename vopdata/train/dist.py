"""A run's place in a torchrun job, its collectives, and the stop signals it catches.

Under ``torchrun`` (``WORLD_SIZE`` > 1) every process trains on its slice of each global
batch; gradients are averaged by DDP (gloo on CPU, NCCL on CUDA). Without torchrun every
helper here is the identity, so the loop calls them unconditionally. Importing this module
does not import torch.
"""

from __future__ import annotations

import os
import signal
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch

__all__ = [
    "Distributed",
    "StopSignals",
    "init_distributed",
    "all_max",
    "barrier",
    "dense_grads",
    "gather_rng_states",
    "restore_rng",
]


@dataclass(frozen=True)
class Distributed:
    """This process's place in a torchrun job (rank 0 of 1 without torchrun)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> Distributed:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        return cls(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))


def init_distributed(dist_info: Distributed, device: torch.device) -> bool:
    """Join the process group torchrun set up; returns True if this call created it."""
    import torch.distributed as dist

    if not dist_info.enabled or dist.is_initialized():
        return False
    backend = "nccl" if device.type == "cuda" else "gloo"
    dist.init_process_group(backend=backend)
    return True


def all_max(values: list[float], dist_info: Distributed, device: torch.device) -> list[float]:
    """The element-wise maximum of ``values`` over all ranks (identity without DDP)."""
    if not dist_info.enabled:
        return values
    import torch
    import torch.distributed as dist

    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return t.tolist()


def barrier(dist_info: Distributed) -> None:
    if dist_info.enabled:
        import torch.distributed as dist

        dist.barrier()


def dense_grads(model: torch.nn.Module) -> None:
    """Give weights with a size-1 dimension gradients in their own (contiguous) layout.

    The CPU depthwise convolution returns the (C, 1, k, k) weight's gradient with stride 1 on
    the size-1 axis, which DDP's reducer finds different from its bucket view, and warns "Grad
    strides do not match bucket view strides" once per rank. A hook that copies such
    gradients into the contiguous layout before they are accumulated removes the cause.
    """
    import torch

    for p in model.parameters():
        if p.requires_grad and 1 in p.shape[:-1]:
            p.register_hook(lambda g: g.clone(memory_format=torch.contiguous_format))


def gather_rng_states(dist_info: Distributed) -> list[dict[str, Any]]:
    """Every rank's RNG states, in rank order (a collective under DDP)."""
    from vopdata.train.checkpoint import rng_state

    mine = rng_state()
    if not dist_info.enabled:
        return [mine]
    import torch.distributed as dist

    states: list[Any] = [None] * dist_info.world
    dist.all_gather_object(states, mine)
    return states


def restore_rng(ckpt: dict[str, Any], dist_info: Distributed) -> None:
    """Give this rank the RNG states it had when ``ckpt`` was saved.

    A checkpoint from a run with another world size (or one without ``rng_per_rank``) has no
    state for this rank; rank 0's is used then, so a resume stays reproducible per world size.
    """
    from vopdata.train.checkpoint import set_rng_state

    per_rank = ckpt.get("rng_per_rank") or []
    if len(per_rank) == dist_info.world:
        set_rng_state(per_rank[dist_info.rank])
    else:
        set_rng_state(ckpt["rng"])


class StopSignals:
    """While active, SIGINT and SIGTERM set ``signum`` instead of killing the process.

    The loop reads the flag between steps, so a stop always lands on a completed step. A
    second SIGINT raises KeyboardInterrupt at once (for a user who does not want to wait).
    Outside the main thread signals cannot be caught; there it does nothing.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum = 0
        self._old: dict[int, Any] = {}

    def _handle(self, signum, _frame) -> None:
        if self.signum and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
