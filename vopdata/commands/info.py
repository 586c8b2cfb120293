"""``vopdata info``: what a shard or dataset folder holds."""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from vopdata.schema import Version


def dataset_info(path: str) -> dict:
    """Summary of a shard or dataset folder, with or without a manifest."""
    from vopdata.io import list_shards, load_shard, read_manifest

    root = Path(path)
    files = list_shards(root)
    manifest = read_manifest(root) if root.is_dir() else None
    samples = envs = episodes = 0
    topics: set[str] = set()
    label_sets: set[str] = set()
    scenario_mix: Counter = Counter()
    versions: set[str] = set()
    damaged = []
    for f in files:
        cols = load_shard(f)  # decoded once; a cached shard is only hashed
        versions.add(cols.schema_version)
        topics.update(
            "/env_*/" + t.split("/", 2)[2] if t.startswith("/env_") else t for t in cols.topics
        )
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
    size = sum(f.stat().st_size for f in files)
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
    }


def register(sub) -> None:
    p = sub.add_parser("info", help="summarise a shard or dataset folder")
    p.add_argument("path", help="dataset folder or shard")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    info = dataset_info(args.path)
    if args.json:
        print(json.dumps(info, sort_keys=True))
        return 0
    bps = info["bytes_per_sample"]
    mix = ", ".join(f"{k or '?'} {v}" for k, v in sorted(info["scenario_mix"].items()))
    lines = [
        f"path            {info['path']}{'' if info['manifest'] else '  (no manifest)'}",
        f"schema version  {', '.join(info['schema_versions'])}",
        f"shards          {info['shards']}",
        f"samples         {info['samples']}",
        f"envs            {info['envs']}",
        f"episodes        {info['episodes']}",
        f"label sets      {', '.join(info['label_sets']) or 'none'}",
        f"bytes/sample    {bps:.0f}" if bps else "bytes/sample    -",
        f"scenario mix    {mix}",
        f"topics          {', '.join(info['topics'])}",
    ]
    if info["generator"]:
        g = info["generator"]
        lines.append(f"generator       {g.get('collector')} (seed {g.get('seed')})")
    for d in info["damaged"]:
        lines.append(f"damaged         {d}")
    print("\n".join(lines))
    return 0
