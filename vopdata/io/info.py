"""What a shard or dataset folder holds (``vopdata info``)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from vopdata.io.reader import cache_entries
from vopdata.schema import Version, parse_topic


def dataset_info(path: str) -> dict:
    """Summary of a shard or dataset folder, with or without a manifest."""
    from vopdata.io import list_shards, load_shard, read_manifest, remote

    # A URL's shards are fetched one at a time through the capped cache (vopdata.io.remote).
    url = remote.is_remote(path)
    root = path if url else Path(remote.localize(path))
    files = list_shards(root)
    folder = not str(path).endswith(".mcap") if url else root.is_dir()
    manifest = read_manifest(root) if folder else None
    size = 0
    entries = []
    samples = envs = episodes = 0
    topics: set[str] = set()
    label_sets: set[str] = set()
    scenario_mix: Counter = Counter()
    versions: set[str] = set()
    damaged = []
    for f in files:
        f = remote.fetch(f) if url else f
        size += f.stat().st_size
        entries += cache_entries(f)
        cols = load_shard(f)  # decoded once; a cached shard is only hashed
        versions.add(cols.schema_version)
        topics.update(f"/env_*/{p.kind}" if (p := parse_topic(t)) else t for t in cols.topics)
        a = cols.arrays
        n = a["scans"].shape[0]
        samples += n
        envs += len(np.unique(a["env"]))
        key = np.asarray(a["env"]).astype(np.int64) << 40 | np.asarray(a["episode"])
        episodes += len(np.unique(key))
        label_sets.update(cols.label_meta)
        names = cols.scenario_names or ("",)
        for i, c in zip(*np.unique(np.asarray(a["scenario"]), return_counts=True), strict=True):
            scenario_mix[names[int(i)]] += int(c)
        if cols.damage:
            damaged.append(f"{f.name}: {cols.damage}")
    return {
        "path": str(root),
        "schema_version": str(max(map(Version.parse, versions))) if versions else None,
        "schema_versions": sorted(versions, key=Version.parse),
        "shards": len(files),
        "samples": samples,
        "envs": envs,
        "episodes": episodes,
        "topics": sorted(topics),
        "label_sets": sorted(label_sets),
        "bytes": size,
        "bytes_per_sample": size / samples if samples else None,
        "scenario_mix": dict(scenario_mix),
        "manifest": manifest is not None,
        "generator": (manifest or {}).get("generator"),
        "damaged": damaged,
        "cache_bytes": _tree_bytes(entries),
        "cache_dirs": sorted({str(e.parent) for e in entries}),
    }


def _tree_bytes(folders) -> int:
    return sum(p.stat().st_size for d in folders for p in d.rglob("*") if p.is_file())


def clear_cache(path: str) -> tuple[int, int, list[str]]:
    """Delete the decoded-array cache of a shard or dataset folder's shards.

    Returns:
        (entries removed, bytes freed, cache folders they were in).
    """
    import shutil

    from vopdata.io import list_shards

    entries = [e for f in list_shards(Path(path)) for e in cache_entries(f)]
    freed = _tree_bytes(entries)
    for e in entries:
        shutil.rmtree(e)
    return len(entries), freed, sorted({str(e.parent) for e in entries})
