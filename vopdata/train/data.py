"""The in-memory batch plan, and the trainer's names for selection and model inputs.

Which shards train and validate, the label set and the labelled rows are chosen by
:mod:`vopdata.io.select` (torch-free); the samples become tensors in
:mod:`vopdata.models.inputs`; the functions of both that benchmarks and tests import from
here are re-exported. The plan below says which of those samples each process trains on at
each step; gathering a batch stays far below the model's step time (``bench/bench_loader.py``
measures both).
"""

from __future__ import annotations

import torch

from vopdata.errors import ConfigError
from vopdata.io.select import choose_label_set, expand_paths, shard_groups, split_shards
from vopdata.models.inputs import make_train_arrays

__all__ = [
    "expand_paths",
    "split_shards",
    "shard_groups",
    "choose_label_set",
    "make_train_arrays",
    "epoch_permutation",
    "BatchPlan",
    "rank_batch",
]


def epoch_permutation(n: int, seed: int, epoch: int) -> torch.Tensor:
    """The sample order of one epoch: a permutation of ``n``, a pure function of (seed, epoch).

    Being a pure function (no iterator state) is what makes a resumed run replay the exact
    batches a straight run would have seen.
    """
    g = torch.Generator()
    g.manual_seed((seed * 1_000_003 + epoch * 7919 + 0xBA7C4) % (2**63))
    return torch.randperm(n, generator=g)


def steps_per_epoch(n: int, batch_size: int) -> int:
    """Full batches per epoch; the tail that does not fill one is dropped (reshuffled next)."""
    return max(1, n // batch_size)


def rank_batch(batch_size: int, world: int) -> int:
    """Each of ``world`` processes' share of a global batch of ``batch_size``.

    Raises:
        ConfigError: ``batch_size`` is not divisible by ``world``.
    """
    if batch_size % world:
        raise ConfigError(f"batch_size={batch_size} must be divisible by the {world} processes")
    return batch_size // world


class BatchPlan:
    """Which samples each process trains on at each global step (a pure function of the step).

    Like ``DistributedSampler``: the global batch of ``batch_size`` is the step's slice of the
    epoch permutation, and rank ``r`` of ``world`` takes every ``world``-th element from ``r``.
    The current epoch's permutation is cached, so a step costs one slice.
    """

    def __init__(self, n: int, batch_size: int, seed: int, rank: int = 0, world: int = 1):
        rank_batch(batch_size, world)
        self.n = n
        self.batch_size = min(batch_size, n - n % world) if n >= world else n
        self.seed = seed
        self.rank = rank
        self.world = world
        self.steps_per_epoch = steps_per_epoch(n, self.batch_size)
        self._epoch = -1
        self._perm = torch.empty(0, dtype=torch.int64)

    def epoch_of(self, step: int) -> int:
        return step // self.steps_per_epoch

    def rows(self, step: int) -> torch.Tensor:
        """(batch_size // world,) int64 sample indices of this rank at global ``step``."""
        epoch, k = divmod(step, self.steps_per_epoch)
        if epoch != self._epoch:
            self._perm = epoch_permutation(self.n, self.seed, epoch)
            self._epoch = epoch
        bs = self.batch_size
        glob = self._perm[k * bs : (k + 1) * bs]  # (bs,)
        return glob[self.rank :: self.world]
