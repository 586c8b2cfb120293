"""From shards to torch batches: the shard split, the label-set choice and the batch builder.

The split is by shard, never by sample, so no episode is ever on both sides. Batches are built
by fancy indexing into the columnar :class:`~vopdata.records.SampleArrays`
(``scans[history[rows]]`` -> (B, T, N)) with no per-sample Python, so loading stays far below
the model's step time (``bench/bench_loader.py`` measures both).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vopdata.errors import ConfigError, DatasetError, ShardError
from vopdata.records import LabelMeta, SampleArrays
from vopdata.schema import ROBOT_X, ROBOT_YAW

__all__ = [
    "ShardSplit",
    "expand_paths",
    "split_shards",
    "shard_groups",
    "choose_label_set",
    "TrainArrays",
    "make_train_arrays",
    "epoch_permutation",
    "BatchPlan",
    "odometry",
]


@dataclass(frozen=True)
class ShardSplit:
    """Which shard files train and which validate.

    Attributes:
        train: shards trained on (after ``fraction``).
        val: held-out shards.
        train_pool: all training shards before ``fraction`` was applied.
    """

    train: tuple[str, ...]
    val: tuple[str, ...]
    train_pool: tuple[str, ...]

    def to_dict(self) -> dict:
        return {
            "train": list(self.train),
            "val": list(self.val),
            "train_pool": list(self.train_pool),
        }


def expand_paths(paths: Iterable[str | Path], what: str = "DATA") -> list[str]:
    """Each path is a shard or a dataset folder; returns the sorted unique shard paths."""
    from vopdata.io import list_shards
    from vopdata.io.mcapraw import MAGIC

    out: set[str] = set()
    for p in paths:
        found = list_shards(p)
        if not found:
            raise DatasetError(f"{what} {p}: holds no complete shard (*.mcap)")
        for s in found:
            if isinstance(s, str):
                continue  # a URL: checked when it is fetched
            # Checked here, before the split: a stray file would otherwise surface as "cannot
            # be split" or as a decode error halfway through loading.
            with open(s, "rb") as f:
                if f.read(len(MAGIC)) != MAGIC:
                    raise ShardError(f"{what} {s}: not an MCAP file (no MCAP magic at its start); "
                                     "pass vopdata shards, or move this file out of the folder")  # fmt: skip
        # Remote shards stay URLs (fetched when read); local ones become absolute paths.
        out.update(s if isinstance(s, str) else str(Path(s).resolve()) for s in found)
    if not out:
        raise DatasetError(f"{what}: no shard given")
    return sorted(out)


def shard_groups(shards: Sequence[str]) -> list[str]:
    """A group key per shard: shards whose episodes may continue into each other share one.

    The sim collector's rollouts run on through ``chain_shards`` consecutive shards (chain
    ``c`` holds shards ``[c*L, (c+1)*L)``, recorded in the manifest's generator config), so an
    episode can straddle two shards of a chain. Splitting by these groups keeps every episode
    on one side. A shard outside such a folder is its own group.
    """
    from vopdata.io import read_manifest

    chain_of_folder: dict[str, int] = {}
    keys = []
    for s in shards:
        parent, _, name = str(s).rpartition("/")  # a local path or a URL alike
        if parent not in chain_of_folder:
            try:
                manifest = read_manifest(parent) or {}
            except DatasetError:
                manifest = {}
            cfg = (manifest.get("generator") or {}).get("config") or {}
            chain = cfg.get("chain_shards", 1)
            chain_of_folder[parent] = chain if isinstance(chain, int) and chain > 1 else 1
        chain = chain_of_folder[parent]
        m = re.fullmatch(r"shard-(\d+)\.mcap", name)
        if chain > 1 and m:
            keys.append(f"{parent}#chain{int(m.group(1)) // chain}")
        else:
            keys.append(str(s))
    return keys


def split_shards(
    shards: Sequence[str],
    *,
    val: Sequence[str] | None = None,
    val_fraction: float = 0.1,
    fraction: float = 1.0,
    seed: int = 0,
    groups: Sequence[str] | None = None,
) -> ShardSplit:
    """Split shard paths into train and val, then keep a seeded ``fraction`` of train.

    Without ``val``, ``max(1, round(val_fraction * G))`` of the G shard groups are held out,
    drawn with ``seed``; a group is one shard unless ``groups`` (see :func:`shard_groups`)
    ties shards together. The val draw does not depend on ``fraction``, so a 50% run and a
    100% run with the same seed validate on the same shards. ``fraction`` then keeps
    ``max(1, round(fraction * K))`` of the K training shards.

    Raises:
        ConfigError: fewer than 2 groups and no ``val``; train and val overlapping.
    """
    order_in = sorted(range(len(shards)), key=lambda i: str(shards[i]))
    shards_sorted = [str(shards[i]) for i in order_in]
    if groups is not None:
        if len(groups) != len(shards):
            raise ValueError("groups must have one key per shard")
        key_of = {str(shards[i]): str(groups[i]) for i in range(len(shards))}
    else:
        key_of = {s: s for s in shards_sorted}
    shards = list(dict.fromkeys(shards_sorted))
    if val is not None:
        val = sorted(dict.fromkeys(str(s) for s in val))
        both = sorted(set(shards) & set(val))
        if both:
            raise ConfigError(
                f"--val: shard {both[0]} is also in DATA; train and val must not share shards"
            )
        pool = shards
    else:
        keys = sorted(dict.fromkeys(key_of[s] for s in shards))
        if len(keys) < 2:
            what = "shard" if len(shards) < 2 else "group of chained shards (one sim rollout)"
            raise ConfigError(
                f"DATA: {len(keys)} {what} cannot be split by shard into train and val; "
                "pass --val DATA or collect more shards"
            )
        rng = np.random.default_rng([seed, 0x5A11])
        n_val = min(len(keys) - 1, max(1, round(val_fraction * len(keys))))
        val_keys = {keys[i] for i in rng.permutation(len(keys))[:n_val].tolist()}
        val = [s for s in shards if key_of[s] in val_keys]
        pool = [s for s in shards if key_of[s] not in val_keys]
    if not pool:
        raise ConfigError("DATA: no training shard left")
    if not val:
        raise ConfigError("--val: no validation shard given")
    n_keep = max(1, round(fraction * len(pool)))
    if n_keep < len(pool):
        rng = np.random.default_rng([seed, 0xF4AC])
        keep = set(rng.permutation(len(pool))[:n_keep].tolist())
        train = [s for i, s in enumerate(pool) if i in keep]
    else:
        train = list(pool)
    return ShardSplit(train=tuple(train), val=tuple(val), train_pool=tuple(pool))


def choose_label_set(arr: SampleArrays, wanted: str | None, what: str = "DATA") -> str:
    """The label-set id to use: ``wanted`` if present, else the only one present.

    Raises:
        DatasetError: no label set, ``wanted`` absent, or several present and none chosen.
    """
    present = sorted(arr.labels)
    if not present:
        raise DatasetError(f"{what}: has no labels; run `vopdata label` on it first")
    if wanted is not None:
        if wanted not in arr.labels:
            raise DatasetError(
                f"{what}: has no label set {wanted!r}; present: {', '.join(present)}"
            )
        return wanted
    if len(present) > 1:
        raise DatasetError(
            f"{what}: holds several label sets ({', '.join(present)}); choose one with --label-set"
        )
    return present[0]


def odometry(arr: SampleArrays) -> np.ndarray:
    """(N, 3) world-frame robot pose x, y, yaw per row: what the ego-motion option consumes."""
    return np.ascontiguousarray(arr.robot[:, ROBOT_X : ROBOT_YAW + 1], dtype=np.float32)


@dataclass
class TrainArrays:
    """Tensors of one side of the split, indexed by row; batches are gathered from these.

    Attributes:
        scans: (R, N) float32 ranges of every row (history frames index into it).
        history: (S, T) int64 row indices of each kept (labelled) sample, oldest first.
        labels: (S, d, 2) float32 target of each kept sample.
        odom: (R, 3) float32 world pose per row, or None without the ego-motion option.
        rows: (S,) int64 the kept samples' rows in the source SampleArrays.
        dropped: samples dropped because their label is NaN.
        meta: the label set's :class:`LabelMeta`.
    """

    scans: torch.Tensor
    history: torch.Tensor
    labels: torch.Tensor
    odom: torch.Tensor | None
    rows: torch.Tensor
    dropped: int
    meta: LabelMeta

    def __len__(self) -> int:
        return int(self.history.shape[0])

    def to(self, device: torch.device) -> TrainArrays:
        def mv(t):
            return None if t is None else t.to(device)

        return TrainArrays(
            scans=mv(self.scans),
            history=mv(self.history),
            labels=mv(self.labels),
            odom=mv(self.odom),
            rows=self.rows,
            dropped=self.dropped,
            meta=self.meta,
        )

    def nbytes(self) -> int:
        ts = [self.scans, self.history, self.labels] + (
            [self.odom] if self.odom is not None else []
        )
        return sum(t.element_size() * t.nelement() for t in ts)

    def gather(self, idx: torch.Tensor):
        """Batch of samples ``idx`` (indices into the kept samples).

        Returns:
            scans (b, T, N) float32, target (b, d, 2) float32, odom (b, T, 3) or None.
        """
        b, t = idx.shape[0], self.history.shape[1]
        if self.scans.device.type == "cpu":
            # numpy's take is single-threaded: it runs beside the model's intra-op threads
            # without fighting them for cores (torch's parallel gather stalls under load).
            ix = idx.numpy()
            hist = np.take(self.history.numpy(), ix, axis=0).reshape(-1)  # (b * T,) rows
            scans = torch.from_numpy(np.take(self.scans.numpy(), hist, axis=0).reshape(b, t, -1))
            target = torch.from_numpy(np.take(self.labels.numpy(), ix, axis=0))  # (b, d, 2)
            odom = None
            if self.odom is not None:
                odom = torch.from_numpy(np.take(self.odom.numpy(), hist, axis=0).reshape(b, t, 3))
            return scans, target, odom  # scans (b, T, N)
        hist = self.history.index_select(0, idx).reshape(-1)  # (b * T,) rows
        # The same gather as scans[history[idx]], as index_select on flat row indices.
        scans = self.scans.index_select(0, hist).reshape(b, t, -1)  # (b, T, N)
        target = self.labels.index_select(0, idx)  # (b, d, 2)
        odom = None if self.odom is None else self.odom.index_select(0, hist).reshape(b, t, 3)
        return scans, target, odom


def make_train_arrays(
    arr: SampleArrays,
    label_set: str,
    *,
    ego_motion: bool,
    history: int | None = None,
    what: str = "DATA",
) -> TrainArrays:
    """Keep the samples labelled in ``label_set`` and wrap the columns as tensors (no copy).

    ``history`` T' <= T uses the last T' columns of ``arr.history``, which are exactly the
    T'-frame histories (the clamping at episode starts is the same), so one load serves a
    T = 1 model and the 5-frame tracking baseline alike.

    Raises:
        DatasetError: the label set is missing or no sample carries a label.
    """
    if label_set not in arr.labels:
        raise DatasetError(
            f"{what}: has no label set {label_set!r} (present: "
            f"{', '.join(sorted(arr.labels)) or 'none'}); label it with `vopdata label`"
        )
    labels = arr.labels[label_set]  # (N, d, 2)
    ok = ~np.isnan(labels).any(axis=(1, 2))  # (N,)
    rows = np.flatnonzero(ok).astype(np.int64)
    if rows.size == 0:
        raise DatasetError(f"{what}: no sample carries a label of set {label_set!r}")
    scans = torch.from_numpy(np.ascontiguousarray(arr.scans, dtype=np.float32))  # (R, N)
    t_all = arr.history.shape[1]
    t = t_all if history is None else history
    if not 1 <= t <= t_all:
        raise ValueError(f"history={t}: the samples were loaded with T={t_all}")
    hist = arr.history[rows][:, t_all - t :]  # (S, T') the last T' frames
    history = torch.from_numpy(np.ascontiguousarray(hist, dtype=np.int64))  # (S, T')
    target = torch.from_numpy(np.ascontiguousarray(labels[rows], dtype=np.float32))  # (S, d, 2)
    odom = torch.from_numpy(odometry(arr)) if ego_motion else None
    return TrainArrays(
        scans=scans,
        history=history,
        labels=target,
        odom=odom,
        rows=torch.from_numpy(rows),
        dropped=int((~ok).sum()),
        meta=arr.label_meta[label_set],
    )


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


class BatchPlan:
    """Which samples each process trains on at each global step (a pure function of the step).

    Like ``DistributedSampler``: the global batch of ``batch_size`` is the step's slice of the
    epoch permutation, and rank ``r`` of ``world`` takes every ``world``-th element from ``r``.
    The current epoch's permutation is cached, so a step costs one slice.
    """

    def __init__(self, n: int, batch_size: int, seed: int, rank: int = 0, world: int = 1):
        if batch_size % world:
            raise ConfigError(f"batch_size={batch_size} must be divisible by the {world} processes")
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
