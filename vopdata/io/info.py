"""What a shard or dataset folder holds (``vopdata info``)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from vopdata.errors import DamagedShardError, ShardError
from vopdata.io.reader import cache_entries
from vopdata.io.remote import tree_bytes
from vopdata.schema import Version, parse_topic

__all__ = ["clear_cache", "dataset_info"]


def dataset_info(path: str) -> dict[str, Any]:
    """Summary of a shard or dataset folder, with or without a manifest."""
    from vopdata.io import list_shards, load_shard, read_manifest, remote

    # A URL's shards are fetched one at a time through the capped cache (vopdata.io.remote).
    url = remote.is_remote(path)
    root = path if url else Path(remote.localize(path))
    files = list_shards(root)
    folder = not str(path).endswith(".mcap") if url else Path(root).is_dir()
    manifest = read_manifest(root) if folder else None
    size = 0
    entries = []
    samples = envs = episodes = ended = readable = 0
    first_error: ShardError | None = None
    topics: set[str] = set()
    label_shards: Counter[str] = Counter()  # label-set id -> shards that hold it
    label_samples: Counter[str] = Counter()  # label-set id -> samples with a label of it
    scenario_mix: Counter[str] = Counter()
    versions: set[str] = set()
    fovs: set[tuple[float, float] | None] = set()
    periods: set[int | None] = set()
    damaged = []
    for f in files:
        f = remote.fetch(str(f)) if url else Path(f)  # a URL (str) or a local Path
        size += f.stat().st_size
        entries += cache_entries(f)
        try:
            cols = load_shard(f)  # decoded once; a cached shard is only hashed
        except ShardError as exc:  # listed, and the other shards still counted
            first_error = first_error or exc
            what = f"{exc.damage}; nothing readable" if isinstance(exc, DamagedShardError) else (
                f"unreadable ({exc})")  # fmt: skip
            damaged.append(f"{f.name}: {what}")
            continue
        readable += 1
        versions.add(cols.schema_version)
        fovs.add(cols.scan_fov)
        periods.add(cols.sample_period_ns)
        topics.update(f"/env_*/{p.kind}" if (p := parse_topic(t)) else t for t in cols.topics)
        a = cols.arrays
        n = a["scans"].shape[0]
        samples += n
        envs += len(np.unique(a["env"]))
        key = np.asarray(a["env"]).astype(np.int64) << 40 | np.asarray(a["episode"])
        episodes += len(np.unique(key))
        ended += int(np.count_nonzero(np.asarray(a["termination"])))  # one per ended episode
        for k in cols.label_meta:
            label_shards[k] += 1
            lab = np.asarray(a[f"label/{k}"])
            label_samples[k] += int((~np.isnan(lab).any(axis=(1, 2))).sum())
        names = cols.scenario_names or ("",)
        for i, c in zip(*np.unique(np.asarray(a["scenario"]), return_counts=True), strict=True):
            scenario_mix[names[int(i)]] += int(c)
        if cols.damage:
            damaged.append(f"{f.name}: {cols.damage}")
    if readable == 0 and first_error is not None:
        raise first_error  # nothing to summarise: the reason is the answer
    return {
        "path": str(root),
        "schema_version": str(max(map(Version.parse, versions))) if versions else None,
        "schema_versions": sorted(versions, key=Version.parse),
        "shards": len(files),
        "samples": samples,
        "envs": envs,
        "episodes": episodes,
        "episodes_ended": ended,
        "topics": sorted(topics),
        "label_sets": sorted(label_shards),
        # Per label set: shards holding it and labelled samples, of the readable part.
        "label_coverage": {
            k: {"shards": label_shards[k], "samples": label_samples[k]}
            for k in sorted(label_shards)
        },
        "bytes": size,
        "bytes_per_sample": size / samples if samples else None,
        "scenario_mix": dict(scenario_mix),
        "manifest": manifest is not None,
        "generator": (manifest or {}).get("generator"),
        "damaged": damaged,
        "scan_fovs": sorted([list(f) for f in fovs if f is not None]),  # (1.2.0) none: 360
        "sample_periods_ns": sorted(p for p in periods if p),  # recorded (1.2.0)
        "cache_bytes": sum(map(tree_bytes, entries)),
        "cache_dirs": sorted({str(e.parent) for e in entries}),
    }


def clear_cache(path: str) -> tuple[int, int, list[str]]:
    """Delete the decoded-array cache of a shard or dataset folder's shards.

    Returns:
        (entries removed, bytes freed, cache folders they were in).
    """
    import shutil

    from vopdata.io import list_shards

    entries = [e for f in list_shards(Path(path)) for e in cache_entries(f)]
    freed = sum(map(tree_bytes, entries))
    for e in entries:
        shutil.rmtree(e)
    return len(entries), freed, sorted({str(e.parent) for e in entries})
