"""The trainer's two loaders behind one interface, and the choice between them.

A **loader** (:class:`InMemoryLoader` or :class:`StreamLoader`) says which shards a run reads
before it starts (all of them, or the first training shard for the label set and the model's
shapes plus a bounded share of the validation shards), what a checkpoint records of it, and
opens the run's :class:`Batches`. :func:`choose_loader` picks one from the flags and the data's
size, and says which and why in one line.

**Batches** give the training step its batch (``next``), the epoch a step belongs to, the
entries a checkpoint needs to resume them, and the sample counts where they are known before
reading (the in-memory loader knows them; a stream learns them only as it reads). The loop
asks nothing else, so it has no branch on the loader kind.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

from vopdata.errors import ConfigError
from vopdata.train.config import StreamConfig
from vopdata.train.dist import Distributed

if TYPE_CHECKING:
    import torch

    from vopdata.io.select import ShardSplit
    from vopdata.models.inputs import TrainArrays
    from vopdata.train.config import TrainConfig
    from vopdata.train.stream import StreamBatches

__all__ = [
    "Batches",
    "MemoryBatches",
    "StreamedBatches",
    "Loader",
    "InMemoryLoader",
    "StreamLoader",
    "loader_for",
    "choose_loader",
]

Batch = tuple["torch.Tensor", "torch.Tensor", "torch.Tensor | None"]


class Batches(Protocol):
    """What the training loop reads batches through.

    Attributes:
        kind: "in-memory" or "stream" (logged).
        global_batch: samples per step over all processes.
        train_samples / dropped / steps_per_epoch: known before reading, else None.
    """

    kind: str
    global_batch: int
    train_samples: int | None
    dropped: int | None
    steps_per_epoch: int | None

    def next(self, step: int) -> Batch:
        """This rank's batch of global ``step``: scans (b, T, N), target (b, d, 2), odom or None."""
        ...

    def epoch(self, step: int) -> int:
        """The epoch of the last batch handed out, ``step`` batches into the run."""
        ...

    def checkpoint_entries(self) -> dict[str, Any]:
        """Entries ``last.pt`` needs to resume these batches (a collective under DDP)."""
        ...

    def describe(self, split: ShardSplit) -> str:
        """What is trained on, for the start line."""
        ...

    def close(self) -> None: ...


class MemoryBatches:
    """Batches gathered from training arrays held in memory, by a :class:`BatchPlan`."""

    kind = "in-memory"
    train_samples: int | None  # as Batches declares them (all known here)
    dropped: int | None
    steps_per_epoch: int | None

    def __init__(self, data: TrainArrays, config: TrainConfig, dist: Distributed) -> None:
        from vopdata.train.data import BatchPlan

        self.data = data
        self.plan = BatchPlan(len(data), config.batch_size, config.seed, dist.rank, dist.world)
        self.global_batch = self.plan.batch_size  # shrunk to a small dataset
        self.train_samples = len(data)
        self.dropped = data.dropped
        self.steps_per_epoch = self.plan.steps_per_epoch

    def next(self, step: int) -> Batch:
        return self.data.gather(self.plan.rows(step).to(self.data.history.device))

    def epoch(self, step: int) -> int:
        return self.plan.epoch_of(max(0, step - 1))

    def checkpoint_entries(self) -> dict[str, Any]:
        return {}  # the batch order is a pure function of the step

    def describe(self, split: ShardSplit) -> str:
        return (
            f"{self.train_samples} train samples ({len(split.train)} shards, {self.dropped} "
            "unlabelled dropped)"
        )

    def close(self) -> None:
        pass


class StreamedBatches:
    """Batches streamed from the training shards (:class:`~vopdata.train.stream.StreamBatches`)."""

    kind = "stream"
    train_samples: int | None = None  # a stream learns its sample count only as it reads
    dropped: int | None = None
    steps_per_epoch: int | None = None

    def __init__(self, inner: StreamBatches, config: StreamConfig, global_batch: int, world: int,
                 warn: Callable[[str], None]) -> None:  # fmt: skip
        self.inner, self.config, self.world = inner, config, world
        self.global_batch = global_batch
        self.warn = warn

    def next(self, step: int) -> Batch:
        batch = self.inner.next()
        if self.inner.new_damage:  # --skip-damaged: a shard met mid-stream, said once
            from vopdata.io.reader import damage_summary

            self.warn(f"{damage_summary(self.inner.new_damage)}, met by the stream")
            self.inner.new_damage = []
        return batch

    def epoch(self, step: int) -> int:
        return self.inner.epoch

    def checkpoint_entries(self) -> dict[str, Any]:
        from vopdata.train.stream import gather_positions

        return {"stream": gather_positions(self.inner, self.world, self.config)}

    def describe(self, split: ShardSplit) -> str:
        return (
            f"{len(split.train)} train shards streamed ({self.config.workers} loader "
            f"worker(s), shuffle buffer {self.config.shuffle_buffer})"
        )

    def close(self) -> None:
        self.inner.close()


@dataclass(frozen=True)
class OpenArgs:
    """What a loader needs to open a run's batches (all of it known once the model is built)."""

    data: TrainArrays
    split: ShardSplit
    label_set: str
    config: TrainConfig
    dist: Distributed
    device: torch.device
    saved: Mapping[str, Any] | None  # the checkpoint being resumed, or None
    say: Callable[[str], None]  # a progress line (rank 0)
    warn: Callable[[str], None]  # a line from any rank (what only that rank saw)
    skip_damaged: bool = False


class Loader(Protocol):
    kind: ClassVar[str]

    def stream_config(self) -> dict[str, int] | None:
        """What checkpoints record of the loader (``stream_config``); None: in-memory."""
        ...

    def setup_shards(
        self, split: ShardSplit, val_max_samples: int | None
    ) -> tuple[list[str], list[str]]:
        """(training, validation) shards read before the run starts."""
        ...

    def place(
        self, train: TrainArrays, val: TrainArrays, device: torch.device
    ) -> tuple[TrainArrays, TrainArrays]:
        """The arrays, moved to ``device`` where this loader gathers batches there."""
        ...

    def open(self, args: OpenArgs) -> Batches: ...


@dataclass(frozen=True)
class InMemoryLoader:
    """Every training shard loaded at the start; batches are a pure function of the step."""

    kind: ClassVar[str] = "in-memory"

    def stream_config(self) -> None:
        return None

    def setup_shards(
        self, split: ShardSplit, val_max_samples: int | None
    ) -> tuple[list[str], list[str]]:
        return list(split.train), list(split.val)

    def place(
        self, train: TrainArrays, val: TrainArrays, device: torch.device
    ) -> tuple[TrainArrays, TrainArrays]:
        import torch

        if device.type == "cuda":
            # Gather batches on the GPU when the columns fit comfortably; else copy each batch.
            free, _ = torch.cuda.mem_get_info(device)
            if train.nbytes() + val.nbytes() < 0.4 * free:
                return train.to(device), val.to(device)
        return train, val

    def open(self, args: OpenArgs) -> MemoryBatches:
        return MemoryBatches(args.data, args.config, args.dist)


@dataclass(frozen=True)
class StreamLoader:
    """The training shards streamed through a shuffle buffer (bounded memory)."""

    config: StreamConfig
    kind: ClassVar[str] = "stream"

    def stream_config(self) -> dict[str, int]:
        return self.config.to_dict()

    def setup_shards(
        self, split: ShardSplit, val_max_samples: int | None
    ) -> tuple[list[str], list[str]]:
        from vopdata.train.stream import val_shards

        # Only the first training shard: the label set and the model's shapes.
        return list(split.train[:1]), val_shards(split.val, val_max_samples)

    def place(
        self, train: TrainArrays, val: TrainArrays, device: torch.device
    ) -> tuple[TrainArrays, TrainArrays]:
        return train, val

    def open(self, args: OpenArgs) -> StreamedBatches:
        from vopdata.train.data import rank_batch
        from vopdata.train.stream import ShardStream, StreamBatches, resume_position

        cfg, dist = args.config, args.dist
        batch = rank_batch(cfg.batch_size, dist.world)
        start, offset, note = resume_position(
            (args.saved or {}).get("stream"), rank=dist.rank, world=dist.world, config=self.config
        )
        if note:
            args.say(f"resume: {note}")
        stream = ShardStream(
            args.split.train, label_set=args.label_set, history=cfg.span,
            ego_motion=cfg.ego_motion, batch=batch, seed=cfg.seed,
            rank=dist.rank, world=dist.world, config=self.config, start=start, offset=offset,
            skip_damaged=args.skip_damaged,
        )  # fmt: skip
        inner = StreamBatches(stream, pin_memory=args.device.type == "cuda")
        return StreamedBatches(inner, self.config, cfg.batch_size, dist.world, args.warn)


def loader_for(stream: StreamConfig | Loader | None) -> Loader:
    """The loader of a :func:`~vopdata.train.loop.train` call's ``stream`` argument: a
    :class:`StreamConfig` streams, None loads in memory, a loader is itself."""
    if stream is None:
        return InMemoryLoader()
    return StreamLoader(stream) if isinstance(stream, StreamConfig) else stream


def choose_loader(
    train_shards: Sequence[str],
    *,
    stream: bool | None,
    stream_above_gb: float,
    shuffle_buffer: int,
    workers: int,
    verbose: bool = True,
) -> Loader:
    """The loader for these training shards, and one line saying which and why.

    Args:
        train_shards: the training side of the split (paths or URLs).
        stream: ``--stream`` (True), ``--no-stream`` (False), or None: stream above the size.
        stream_above_gb: ``--stream-above``, in GB (> 0).
        shuffle_buffer, workers: the stream's :class:`StreamConfig`.
        verbose: print the line (rank 0 only).
    """
    from vopdata.io import remote

    if stream_above_gb is None or not stream_above_gb > 0:
        raise ConfigError(f"--stream-above: must be > 0 GB, got {stream_above_gb}")
    urls = [s for s in train_shards if remote.is_remote(s)]
    size = sum(os.path.getsize(s) for s in train_shards if not remote.is_remote(s))
    size += sum(remote.sizes(urls)) if urls else 0
    streamed = stream if stream is not None else size > stream_above_gb * 1e9
    why = (
        ("--stream" if stream else "--no-stream")
        if stream is not None
        else f"{size / 1e9:.3g} GB of training shards {'>' if streamed else '<='} "
        f"--stream-above {stream_above_gb:g} GB"
    )
    loader: Loader = InMemoryLoader()
    if streamed:
        loader = StreamLoader(StreamConfig(shuffle_buffer=shuffle_buffer, workers=workers))
    if verbose and Distributed.from_env().main:
        print(f"loader: {loader.kind} ({why})", flush=True)
    return loader
