"""Dataset selection, without torch: which shards, which split, which label set, which rows.

Every stage that reads a dataset (train, eval, viz, label) selects from it the same way:

* :func:`expand_paths` turns shard files, dataset folders and URLs into one sorted list of
  shard paths, listed once and checked for the MCAP magic;
* :func:`shard_groups` gives each shard its manifest ``group`` (shards whose episodes may
  continue into each other share one; see the collector contract in
  :mod:`vopdata.collectors`);
* :func:`split_shards` splits by group into train and val, then keeps a seeded share of train;
  :func:`select_shards` does all three for ``DATA`` and ``--val``;
* :func:`choose_label_set` picks the label set, :func:`labelled_rows` the samples that carry it.

Nothing here imports torch, so a verb that only selects and reads (``eval baseline:static``)
starts without it.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vopdata.errors import ConfigError, DatasetError, ShardError

__all__ = [
    "ShardSplit",
    "expand_paths",
    "shard_groups",
    "split_shards",
    "select_shards",
    "choose_label_set",
    "labelled_rows",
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

    def to_dict(self) -> dict[str, list[str]]:
        return {
            "train": list(self.train),
            "val": list(self.val),
            "train_pool": list(self.train_pool),
        }


def expand_paths(paths: Iterable[str | os.PathLike[str]], what: str = "DATA") -> list[str]:
    """Each path is a shard or a dataset folder; returns the sorted unique shard paths.

    Local shards become absolute paths; remote ones stay URLs (fetched when read).

    Raises:
        DatasetError: a path holds no shard, or no path is given.
        ShardError: a ``*.mcap`` file is not an MCAP file.
    """
    from vopdata.io.dataset import list_shards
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
        out.update(s if isinstance(s, str) else str(Path(s).resolve()) for s in found)
    if not out:
        raise DatasetError(f"{what}: no shard given")
    return sorted(out)


def shard_groups(shards: Sequence[str]) -> list[str]:
    """A group key per shard: shards whose episodes may continue into each other share one.

    The key is ``FOLDER#GROUP`` for a shard whose folder's manifest gives it a ``group``
    (:func:`vopdata.io.dataset.manifest_groups`, which also reads manifests written before the
    field), else the shard's own path. Splitting by these keys keeps every episode on one side.
    """
    from vopdata.io.dataset import manifest_groups, read_manifest

    by_folder: dict[str, list[str]] = {}
    for s in shards:
        parent, _, name = str(s).rpartition("/")  # a local path or a URL alike
        by_folder.setdefault(parent, []).append(name)
    group_of: dict[tuple[str, str], str] = {}
    for parent, names in by_folder.items():
        try:
            manifest = read_manifest(parent) or {}
        except DatasetError:
            manifest = {}
        for name, group in manifest_groups(manifest, names).items():
            group_of[parent, name] = f"{parent}#{group}"
    groups = []
    for s in shards:
        parent, _, name = str(s).rpartition("/")
        groups.append(group_of.get((parent, name), str(s)))
    return groups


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
    shards_sorted = sorted(str(s) for s in shards)
    if groups is not None:
        if len(groups) != len(shards):
            raise ValueError("groups must have one key per shard")
        key_of = {str(s): str(g) for s, g in zip(shards, groups, strict=True)}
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
        val, pool = _hold_out(shards, key_of, val_fraction, seed)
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


def _hold_out(
    shards: list[str], key_of: Mapping[str, str], val_fraction: float, seed: int
) -> tuple[list[str], list[str]]:
    """(val, train pool): a seeded ``val_fraction`` of the groups held out."""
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
    return val, pool


def select_shards(
    data: Iterable[str | Path],
    val: Iterable[str | Path] | None = None,
    *,
    val_fraction: float = 0.1,
    fraction: float = 1.0,
    seed: int = 0,
) -> ShardSplit:
    """``DATA`` (and ``--val``) expanded once and split by shard group, as ``vopdata train`` does."""
    shards = expand_paths(data, what="DATA")
    held = expand_paths(val, what="--val") if val else None
    return split_shards(shards, val=held, val_fraction=val_fraction, fraction=fraction,
                        seed=seed, groups=shard_groups(shards))  # fmt: skip


def choose_label_set(arr: Any, wanted: str | None, what: str = "DATA") -> str:
    """The label-set id to use: ``wanted`` if present, else the only one present.

    Args:
        arr: anything with a ``labels`` mapping keyed by label-set id (a ``SampleArrays``).
        wanted: the id asked for, or None.
        what: how the data is named in messages.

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


def labelled_rows(arr: Any, label_set: str) -> tuple[np.ndarray, int]:
    """(rows, dropped): the int64 rows of ``arr`` labelled in ``label_set``, and how many are not.

    A sample is unlabelled when any value of its (d, 2) label is NaN (the labeller writes NaN
    rows for samples it could not label).
    """
    labels = arr.labels[label_set]  # (N, d, 2)
    ok = ~np.isnan(labels).any(axis=(1, 2))  # (N,)
    return np.flatnonzero(ok).astype(np.int64), int((~ok).sum())
