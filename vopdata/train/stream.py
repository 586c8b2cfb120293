"""Streaming training data: shards read one at a time, mixed through a bounded shuffle buffer.

The in-memory path (:mod:`vopdata.train.data`) loads every training shard into one
``SampleArrays``; this one never holds more than the shuffle buffer plus the shard being read,
so a process's memory does not grow with the dataset. It is a plain
:class:`torch.utils.data.IterableDataset` (no extra library: the order, the shard assignment and
the resumable position all need to be pure functions of our own inputs, which a generic
streaming library would hide behind its own state).

Order. Epoch ``e`` permutes the shard list with ``(seed, e)``; the ``S = world * workers``
loader slots (slot ``rank * workers + worker``) take every S-th shard of that permutation, so
every shard is read exactly once per epoch, by one worker of one rank. A worker reads its
shards in turn, builds each shard's histories exactly as :func:`vopdata.io.load_samples` does
(inside the shard: an episode that continues into the next shard of its chain starts a new,
clamped history there, the same as on the in-memory path), keeps the labelled samples, and
draws batches of ``batch_size // world`` at random from its buffer once it holds
``shuffle_buffer`` samples more than a batch. At the end of its shards it empties the buffer in
batches and drops the tail that does not fill one. Every draw uses a generator seeded by
``(seed, epoch, world, workers, slot)``, so the order is a pure function of (seed, epoch, world
size, worker count).

Position. Each batch carries the state of its worker right after it: epoch, the shard of the
worker's list being fed into the buffer and its next row, the generator's state and the buffer
as (list position, row) ids. The
trainer keeps the latest state per worker and stores it in ``last.pt``; a resumed stream
rebuilds each buffer by re-reading only the shards whose rows are still in it, then continues
where it stopped.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from vopdata.errors import ConfigError, DamagedDataError, VopdataError
from vopdata.train.config import STREAM_ABOVE_BYTES, StreamConfig

__all__ = [
    "StreamConfig",
    "ShardStream",
    "StreamBatches",
    "worker_shards",
    "shard_arrays",
    "read_shard",
    "gather_samples",
    "STREAM_ABOVE_BYTES",
]

_DEFAULT_CONFIG = StreamConfig()


def worker_shards(n_shards: int, *, seed: int, epoch: int, slot: int, slots: int) -> np.ndarray:
    """Indices (into the sorted shard list) that loader slot ``slot`` of ``slots`` reads in ``epoch``."""
    perm = np.random.default_rng([seed, epoch, 0x57AE]).permutation(n_shards)
    return perm[slot::slots]


def shard_arrays(path: str, *, label_set: str, history: int, ego_motion: bool):
    """One shard's labelled samples as the in-memory path builds them (a :class:`TrainArrays`).

    Returns None when no sample of the shard carries a label. The histories are row indices;
    :func:`gather_samples` turns a slice of them into batch columns.

    Raises:
        DamagedDataError: the shard is damaged (see :func:`read_shard` to use its readable part).
    """
    return read_shard(path, label_set=label_set, history=history, ego_motion=ego_motion)[0]


def read_shard(path: str, *, label_set: str, history: int, ego_motion: bool,
               skip_damaged: bool = False):  # fmt: skip
    """(:func:`shard_arrays` of the shard, its damage): with ``skip_damaged`` a damaged shard
    gives the samples of its complete chunks (None when none is left) and says what it lost.

    Raises:
        DamagedDataError: the shard is damaged and not ``skip_damaged``.
    """
    from vopdata.io.trainread import FullDecodeNeeded, train_columns

    # Only the columns training needs, straight from the MCAP chunks; a shard that path does
    # not take (damaged ones among them) goes through load_samples, refused, salvaged and
    # counted as on the in-memory path.
    try:
        cols = train_columns(path, label_set=label_set, history=history)
    except FullDecodeNeeded:
        return _read_full(path, label_set=label_set, history=history, ego_motion=ego_motion,
                          skip_damaged=skip_damaged)  # fmt: skip
    return _train_arrays(cols, label_set, ego_motion), ()


def _read_full(path: str, *, label_set: str, history: int, ego_motion: bool,
               skip_damaged: bool):  # fmt: skip
    """The shard through ``load_samples`` (every message decoded, damage salvaged)."""
    from vopdata.io import load_samples
    from vopdata.models.inputs import make_train_arrays

    try:
        arr = load_samples([path], history=history, label_set=label_set, skip_damaged=skip_damaged)
    except DamagedDataError as exc:
        if not skip_damaged:
            raise
        return None, exc.damage  # nothing readable is left in it
    if np.isnan(arr.labels[label_set]).any(axis=(1, 2)).all():
        return None, arr.damage
    return make_train_arrays(arr, label_set, ego_motion=ego_motion, what=str(path)), arr.damage


def _train_arrays(cols, label_set: str, ego_motion: bool):
    """``make_train_arrays`` of a shard's :class:`~vopdata.io.trainread.TrainColumns`, without
    copying the labels when every sample has one; None when none has."""
    from vopdata.io.trainread import labelled
    from vopdata.models.inputs import TrainArrays

    labels = cols.labels[label_set]  # (n, d, 2)
    ok = labelled(labels)  # as vopdata.io.select.labelled_rows
    if not ok.any():
        return None
    rows = np.flatnonzero(ok).astype(np.int64)
    whole = len(rows) == len(ok)
    return TrainArrays(
        scans=torch.from_numpy(cols.scans),  # (R, N)
        history=torch.from_numpy(cols.history if whole else cols.history[rows]),  # (S, T)
        labels=torch.from_numpy(labels if whole else labels[rows]),  # (S, d, 2)
        odom=torch.from_numpy(cols.robot) if ego_motion else None,  # (R, 3)
        rows=torch.from_numpy(rows),
        dropped=int((~ok).sum()),
        meta=cols.label_meta[label_set],
    )


def gather_samples(data, rows: np.ndarray) -> dict[str, np.ndarray]:
    """Samples ``rows`` of a :func:`shard_arrays` result with their histories gathered.

    Returns:
        ``scans`` (S, T, N) float32, ``target`` (S, d, 2) float32 and, with the ego-motion
        option, ``odom`` (S, T, 3) float32.
    """
    scans, target, odom = data.gather(torch.from_numpy(np.asarray(rows, np.int64)))
    out = {"scans": scans.numpy(), "target": target.numpy()}  # (S, T, N), (S, d, 2)
    if odom is not None:
        out["odom"] = odom.numpy()  # (S, T, 3)
    return out


class _Buffer:
    """The shuffle buffer: the (list position, row) id of every sample, and where its columns are.

    A sample of the shard being fed in stays a row of that shard (``where`` = -1 - row) until
    it is drawn, so it is gathered once, into its batch. When the worker moves on to the next
    shard, the samples of the old one still in the buffer are gathered into ``store`` (``where``
    = their slot), which never holds more than the buffer's capacity. Positions move exactly as
    a buffer of gathered columns would (a draw's holes are filled from the tail), so the batches
    are the same.
    """

    def __init__(self, cap: int) -> None:
        self.cap = cap
        self.ids = np.zeros((cap, 2), np.int64)
        self.where = np.zeros(cap, np.int64)
        self.n = 0
        self.current: Any = None  # the shard whose rows ``where`` < 0 refer to
        self.store: dict[str, np.ndarray] = {}
        self.free = np.zeros(0, np.int64)  # free store slots: a stack, its top at ``top``
        self.top = 0

    def _room(self, m: int) -> None:
        if self.n + m > self.cap:  # a resumed buffer saved with another batch or slice size
            grow = max(self.n + m, 2 * self.cap)
            self.ids = np.concatenate([self.ids, np.zeros((grow - self.cap, 2), np.int64)])
            self.where = np.concatenate([self.where, np.zeros(grow - self.cap, np.int64)])
            self.cap = grow

    def add_rows(self, data: Any, rows: np.ndarray, ids: np.ndarray) -> None:
        """Rows ``rows`` of the shard ``data`` being fed in (no copy until they are drawn)."""
        m = len(ids)
        self._room(m)
        self.current = data
        self.ids[self.n : self.n + m] = ids
        self.where[self.n : self.n + m] = -1 - np.asarray(rows, np.int64)
        self.n += m

    def add(self, part: Mapping[str, np.ndarray], ids: np.ndarray) -> None:
        """Gathered samples (a resumed buffer), into the store."""
        m = len(ids)
        if m == 0:
            return
        self._room(m)
        slots = self._slots(part, m)
        for k, v in part.items():
            self.store[k][slots] = v
        self.ids[self.n : self.n + m] = ids
        self.where[self.n : self.n + m] = slots
        self.n += m

    def _slots(self, like: Mapping[str, np.ndarray], m: int) -> np.ndarray:
        """``m`` free store slots (a stack of the slots no buffered sample uses)."""
        if not self.store or len(next(iter(self.store.values()))) < self.cap:
            old = len(next(iter(self.store.values()))) if self.store else 0
            for k, v in like.items():
                new = np.empty((self.cap, *v.shape[1:]), v.dtype)
                if k in self.store:
                    new[:old] = self.store[k]
                self.store[k] = new
            free = np.empty(self.cap, np.int64)  # room for every slot: pushes never overflow
            free[: self.top] = self.free[: self.top]
            extra = np.arange(self.cap - 1, old - 1, -1)  # the new slots
            free[self.top : self.top + len(extra)] = extra
            self.free, self.top = free, self.top + len(extra)
        self.top -= m
        return self.free[self.top : self.top + m].copy()

    def release(self) -> None:
        """The shard being fed in is done: its samples still here move into the store."""
        at = np.flatnonzero(self.where[: self.n] < 0)
        data, self.current = self.current, None
        if not len(at):
            return
        rows = -1 - self.where[at]
        first = gather_samples(data, rows[:1])
        slots = self._slots(first, len(at))
        for a in range(0, len(at), 1024):  # bounded temporaries
            for k, v in gather_samples(data, rows[a : a + 1024]).items():
                self.store[k][slots[a : a + 1024]] = v
        self.where[at] = slots

    def take(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """Remove the samples at ``idx`` (distinct positions) and return them, in ``idx`` order."""
        w = self.where[idx]
        cur = w < 0
        if cur.all():
            out = gather_samples(self.current, -1 - w)
        elif not cur.any():
            out = {k: v[w] for k, v in self.store.items()}
        else:
            part = gather_samples(self.current, -1 - w[cur])
            out = {k: np.empty((len(idx), *v.shape[1:]), v.dtype) for k, v in part.items()}
            for k, v in part.items():
                out[k][cur] = v
                out[k][~cur] = self.store[k][w[~cur]]
        gone = w[~cur]  # their store slots are free again
        self.free[self.top : self.top + len(gone)] = gone
        self.top += len(gone)
        keep = self.n - len(idx)
        holes = idx[idx < keep]
        tail = np.arange(keep, self.n)
        movers = tail[~np.isin(tail, idx)]  # as many as holes: the tail's survivors fill them
        for v in (self.ids, self.where):
            v[holes] = v[movers]
        self.n = keep
        return out

    def clear(self) -> None:
        self.n = 0
        self.current = None
        self.free = np.arange(len(self.free) - 1, -1, -1)
        self.top = len(self.free)


def _rng(seed: int, epoch: int, world: int, workers: int, slot: int) -> np.random.Generator:
    return np.random.default_rng([seed, epoch, world, workers, slot, 0xB0FF])


class ShardStream(torch.utils.data.IterableDataset):
    """Batches of one DDP rank, streamed from shard files (see the module docstring).

    A shard enters the shuffle buffer ``slice_samples`` samples at a time (between slices the
    buffer gives out what it can). A worker reads it with the training-only decode
    (:mod:`vopdata.io.trainread`) and holds its columns, the buffer's ids and a store of the
    previous shards' samples still in the buffer (at most the buffer's capacity, gathered);
    a sample of the shard being read is gathered once, into its batch.

    Args:
        shards: the training shards, sorted (every rank passes the same list).
        label_set: the label set to train on.
        history: T, frames per sample.
        ego_motion: also yield each frame's world pose.
        batch: samples per batch of this rank (the global batch divided by the world size).
        seed: the run's seed.
        rank, world: this process's place in the job.
        config: the :class:`StreamConfig`.
        start: logical worker -> the state its last consumed batch carried (a resume).
        offset: batches already consumed by this rank; worker ``w`` plays logical worker
            ``(w + offset) % workers`` so that the DataLoader's round robin picks up where it
            stopped.
        epochs: stop after this many epochs (None: run on forever; the trainer counts steps).
        skip_damaged: use the readable part of a damaged shard (or skip it) and report it with
            the next batch (``damage``), instead of stopping with a one-line error.
    """

    slice_samples = 4096

    def __init__(
        self,
        shards: Sequence[str],
        *,
        label_set: str,
        history: int,
        ego_motion: bool,
        batch: int,
        seed: int,
        rank: int = 0,
        world: int = 1,
        config: StreamConfig = _DEFAULT_CONFIG,
        start: Mapping[int, Mapping[str, Any]] | None = None,
        offset: int = 0,
        epochs: int | None = None,
        skip_damaged: bool = False,
    ) -> None:
        super().__init__()
        self.skip_damaged = skip_damaged
        self._damage: list[Any] = []  # met since the last batch (per worker process)
        self.shards = [str(s) for s in shards]
        self.label_set, self.history, self.ego_motion = label_set, history, ego_motion
        self.batch, self.seed, self.rank, self.world = batch, seed, rank, world
        self.config = config
        self.start = dict(start or {})
        self.offset = offset
        self.epochs = epochs
        slots = world * config.slots_per_rank
        if len(self.shards) < slots:
            raise ConfigError(
                f"--loader-workers: {len(self.shards)} training shards cannot feed {world} "
                f"process(es) x {config.slots_per_rank} loader worker(s) (each needs a shard "
                "per epoch); lower --loader-workers or use the in-memory path (--no-stream)"
            )

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        w = self.config.slots_per_rank
        physical = 0 if info is None else info.id
        logical = (physical + self.offset) % w
        try:
            if (1 if info is None else info.num_workers) != w:
                # Another worker count would skip some shards' slots and read others twice.
                raise ConfigError(
                    f"stream: read by {0 if info is None else info.num_workers} DataLoader "
                    f"worker(s) but configured for {self.config.workers}; pass "
                    "num_workers=config.workers (StreamBatches does)"
                )
            yield from self._worker(logical, self.start.get(logical))
        except VopdataError as exc:
            # Through a DataLoader worker an exception arrives as a traceback; pass the one line.
            yield {"error": f"{type(exc).__name__}\t{exc}", "worker": logical}

    def _load(self, index: int):
        data, damage = read_shard(self.shards[index], label_set=self.label_set,
                                  history=self.history, ego_motion=self.ego_motion,
                                  skip_damaged=self.skip_damaged)  # fmt: skip
        self._damage.extend(damage)
        return data

    def _item(self, out: dict[str, Any], logical: int, read: list[int], state: dict[str, Any]):
        """A batch as handed to the trainer: the samples plus the worker's position."""
        out["worker"] = logical
        out["epoch"] = state["epoch"]
        out["read"] = np.asarray(read, np.int64)
        out["state"] = state
        # Plain JSON strings: a DataLoader worker hands them over unchanged.
        out["damage"] = [json.dumps(dataclasses.asdict(d)) for d in self._damage]
        self._damage = []
        return out

    def _worker(self, logical: int, state: Mapping[str, Any] | None):
        w = self.config.slots_per_rank
        slot, slots = self.rank * w + logical, self.world * w
        b, size, piece = self.batch, self.config.shuffle_buffer, self.slice_samples
        buf = _Buffer(size + b + piece)
        # ``nxt`` is the shard being fed into the buffer (or the next one) and ``pos`` its next
        # row: a shard goes in ``slice_samples`` rows at a time (the draws between slices make
        # the order; the rows stay in the shard until drawn).
        if state is None:
            epoch, nxt, pos, emitted = 0, 0, 0, 0
            rng = _rng(self.seed, epoch, self.world, w, slot)
        else:
            epoch, nxt, emitted = int(state["epoch"]), int(state["next"]), int(state["emitted"])
            pos = int(state["row"])
            rng = np.random.default_rng()
            rng.bit_generator.state = json.loads(state["rng"])
            mine = worker_shards(len(self.shards), seed=self.seed, epoch=epoch, slot=slot,
                                 slots=slots)  # fmt: skip
            ids = np.asarray(state["ids"], np.int64).reshape(-1, 2)
            if len(ids):  # the buffer back in its saved order, re-reading only its shards
                cols: dict[str, np.ndarray] = {}
                for k in np.unique(ids[:, 0]).tolist():
                    at = np.flatnonzero(ids[:, 0] == k)
                    got = gather_samples(self._load(int(mine[k])), ids[at, 1])
                    for c, v in got.items():
                        cols.setdefault(c, np.empty((len(ids), *v.shape[1:]), v.dtype))[at] = v
                buf.add(cols, ids)
        read: list[int] = []
        current = None  # the shard at ``nxt`` while it is being fed in
        while self.epochs is None or epoch < self.epochs:
            mine = worker_shards(len(self.shards), seed=self.seed, epoch=epoch, slot=slot,
                                 slots=slots)  # fmt: skip
            while True:
                final = nxt >= len(mine)
                while buf.n >= b and (final or buf.n - b >= size):
                    out = buf.take(rng.choice(buf.n, b, replace=False))
                    emitted += 1
                    state = {"epoch": epoch, "next": nxt, "row": pos, "emitted": emitted,
                             "rng": json.dumps(rng.bit_generator.state),
                             "ids": buf.ids[: buf.n].copy()}  # fmt: skip
                    yield self._item(out, logical, read, state)
                    read = []
                if final:
                    break
                if current is None:
                    current = self._load(int(mine[nxt]))
                    read.append(int(mine[nxt]))
                n_rows = 0 if current is None else len(current)
                stop = min(n_rows, pos + piece)
                if stop > pos:
                    rows = np.arange(pos, stop)
                    buf.add_rows(current, rows, np.stack([np.full(len(rows), nxt), rows], axis=1))
                pos = stop
                if pos >= n_rows:
                    buf.release()
                    current, nxt, pos = None, nxt + 1, 0
            if emitted == 0:
                from vopdata.errors import DatasetError

                raise DatasetError(
                    f"{self.shards[int(mine[0])]} and the other shards of loader slot {slot}: "
                    f"fewer than one batch ({b}) of labelled samples in epoch {epoch}; lower "
                    "--batch-size or --loader-workers"
                )
            buf.clear()
            epoch, nxt, pos, emitted = epoch + 1, 0, 0, 0
            rng = _rng(self.seed, epoch, self.world, w, slot)


def _reraise(message: str) -> None:
    import vopdata.errors as errors

    name, _, text = message.partition("\t")
    cls = getattr(errors, name, errors.VopdataError)
    raise cls(text)


class StreamBatches:
    """The trainer's side of the stream: a DataLoader over a :class:`ShardStream`, plus its position.

    Args:
        stream: the rank's :class:`ShardStream` (its ``start``/``offset`` set for a resume).
        pin_memory: hand batches over in pinned memory (for a CUDA device).
    """

    def __init__(self, stream: ShardStream, *, pin_memory: bool = False) -> None:
        cfg = stream.config
        self.stream = stream
        self.workers = cfg.workers
        self.consumed = stream.offset
        self.states: dict[int, Any] = dict(stream.start)
        self.epoch = min((int(s["epoch"]) for s in self.states.values()), default=0)
        self.damaged: dict[str, Any] = {}  # path -> ShardDamage, each shard once
        self.new_damage: list[Any] = []  # damaged shards met since the caller last looked
        loader = torch.utils.data.DataLoader(
            stream,
            batch_size=None,
            num_workers=cfg.workers,
            prefetch_factor=cfg.prefetch if cfg.workers else None,
            persistent_workers=cfg.workers > 0,
            pin_memory=pin_memory,
        )
        # None once closed (close() ends the workers).
        self._it: Iterator[dict[str, Any]] | None = iter(loader)

    def next(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """The next batch: scans (b, T, N), target (b, d, 2), odom (b, T, 3) or None."""
        if self._it is None:
            raise ConfigError("the stream was closed: build a new one to read on")
        item = next(self._it)
        if "error" in item:
            _reraise(item["error"])
        self.consumed += 1
        for text in item.get("damage", ()):
            from vopdata.records import ShardDamage

            d = ShardDamage(**json.loads(text))
            if d.path not in self.damaged:
                self.damaged[d.path] = d
                self.new_damage.append(d)
        self.states[int(item["worker"])] = item["state"]
        self.epoch = int(item["epoch"])
        return item["scans"], item["target"], item.get("odom")

    def position(self) -> dict[str, Any]:
        """This rank's position: batches consumed and each worker's latest state."""
        return {"consumed": self.consumed, "workers": dict(self.states)}

    def close(self) -> None:
        # Ends the worker processes now rather than at garbage collection.
        it, self._it = self._it, None
        if it is not None and hasattr(it, "_shutdown_workers"):
            it._shutdown_workers()


def resume_position(
    saved: Mapping[str, Any] | None, *, rank: int, world: int, config: StreamConfig
) -> tuple[dict[int, Any], int, str | None]:
    """(start states, offset, note) for this rank from a checkpoint's ``stream`` entry.

    A checkpoint written with another world size or loader-worker count cannot continue the
    same order; the stream then starts over at its epoch's beginning, and ``note`` says so.
    """
    if not saved:
        return {}, 0, None
    ranks = saved.get("ranks") or []
    if (
        saved.get("world") != world
        or saved.get("config") != config.to_dict()
        or len(ranks) != world
    ):
        return (
            {},
            0,
            (
                "the checkpoint's stream position was saved with another world size or loader "
                "config; the stream restarts from epoch 0's order"
            ),
        )
    mine = ranks[rank]
    return {int(k): v for k, v in mine["workers"].items()}, int(mine["consumed"]), None


def gather_positions(batches: StreamBatches, world: int, config: StreamConfig) -> dict[str, Any]:
    """Every rank's stream position, for ``last.pt`` (a collective under DDP)."""
    mine = batches.position()
    ranks: list[Any] = [mine]
    if world > 1:
        import torch.distributed as dist

        ranks = [None] * world
        dist.all_gather_object(ranks, mine)
    return {"world": world, "config": config.to_dict(), "ranks": ranks}


def check_resume(ckpt: Mapping[str, Any], new: Mapping[str, Any] | None, path) -> None:
    """Refuse to resume a checkpoint trained with another loader (the batch order would differ).

    Args:
        ckpt: the checkpoint.
        new: the loader's ``stream_config`` now (None: the in-memory loader).
        path: the checkpoint's path, for the message.
    """
    old = ckpt.get("stream_config")
    if old != new:

        def name(d):
            return "the in-memory loader" if d is None else f"the stream loader {d}"

        raise ConfigError(
            f"{path}: cannot resume: trained with {name(old)} but {name(new)} now; use the "
            "same loader settings (--stream/--no-stream, --shuffle-buffer, --loader-workers), "
            "another --out, or --restart"
        )


def val_shards(val: Sequence[str], max_samples: int | None) -> list[str]:
    """The validation shards a streamed run holds in memory, so that memory stays bounded.

    All of them when ``max_samples`` is None; else evenly spread ones (first the middle, then
    the quarters, ...) until their samples (counted from the MCAP summaries) reach
    ``max_samples``.
    """
    from pathlib import Path

    from vopdata.io.mcapraw import read_summary
    from vopdata.io.remote import fetch, is_remote
    from vopdata.schema import parse_topic

    val = list(val)
    if max_samples is None:
        return val
    picked, total = [], 0
    for i in _spread(len(val)):
        picked.append(val[i])
        summary = read_summary(fetch(val[i]) if is_remote(val[i]) else Path(val[i]))
        if summary is None:  # not finalised: its count is unknown, keep reading
            continue
        topics, counts = summary
        total += sum(
            counts.get(c, 0)
            for c, t in topics.items()
            if (p := parse_topic(t)) and p.kind == "scan"
        )
        if total >= max_samples:
            break
    return sorted(picked)


def _spread(n: int) -> list[int]:
    """0..n-1 in an order whose every prefix is spread evenly over the range."""
    out: list[int] = []
    seen: set[int] = set()
    k = 1
    while len(out) < n:
        for j in range(k):
            i = min(n - 1, (2 * j + 1) * n // (2 * k))
            if i not in seen:
                seen.add(i)
                out.append(i)
        k *= 2
    return out
