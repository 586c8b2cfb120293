"""Dataset folders: shards plus ``manifest.json``.

The manifest records the schema version, the generator (collector, resolved config, seed) and,
per shard, its sample count, byte size, sha256, label sets and, where the collector gives one,
its ``group`` (shards whose episodes may continue into each other share one). It is rewritten
atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from vopdata import schema
from vopdata.errors import DatasetError
from vopdata.io.shard import GeneratorInfo
from vopdata.schema import parse_topic

__all__ = [
    "MANIFEST",
    "list_shards",
    "manifest_groups",
    "read_manifest",
    "sha256_file",
    "shard_summary",
    "update_manifest_entry",
    "write_manifest",
]

MANIFEST = "manifest.json"


def sha256_file(path: str | os.PathLike[str]) -> str:
    """The hex sha256 of a file's bytes: the manifest's checksum and the decode cache's key."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def list_shards(path: str | os.PathLike[str]) -> list[Path] | list[str]:
    """The complete shards at ``path``: a shard file itself, or a folder's ``*.mcap``, sorted.

    A remote URL (``s3://``, ``gs://``, ...) gives its shards' URLs as strings, nothing fetched
    (see :mod:`vopdata.io.remote`); ``file://`` URLs are local paths.

    Raises:
        DatasetError: the path does not exist or holds no shards.
    """
    from vopdata.io import remote

    if remote.is_remote(path):
        return remote.shard_urls(str(path))
    p = Path(remote.localize(path))
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise DatasetError(f"{p}: no such file or folder; pass a shard (.mcap) or a dataset folder")
    files = sorted(f for f in p.glob("*.mcap") if f.is_file())
    if not files:
        raise DatasetError(f"{p}: no .mcap shards in this folder; collect some first")
    return files


def shard_summary(path: Path) -> dict[str, Any]:
    """Sample count, size, sha256 and label sets of one shard, from its MCAP summary."""
    from vopdata.io.mcapraw import read_summary

    summary = read_summary(path)
    topics, counts = summary if summary else ({}, {})
    samples, label_sets = 0, set()
    for cid, topic in topics.items():
        t = parse_topic(topic)
        if t and t.kind == "scan":
            samples += counts.get(cid, 0)
        elif t and t.label_set:
            label_sets.add(t.label_set)
    return {
        "path": path.name,
        "samples": int(samples),
        "bytes": path.stat().st_size,
        "sha256": sha256_file(path),
        "label_sets": sorted(label_sets),
    }


def write_manifest(
    folder: str | os.PathLike[str],
    *,
    generator: GeneratorInfo | None = None,
    label_configs: Mapping[str, Any] | None = None,
    groups: Mapping[str, str] | None = None,
) -> Path:
    """(Re)build ``manifest.json`` from the complete shards in ``folder``, atomically.

    Args:
        folder: the dataset folder.
        generator: what produced the data; kept from the old manifest when None.
        label_configs: label-set id -> config dict, merged into the manifest's ``label_sets``.
        groups: shard file name -> its ``group``; when None, each shard keeps the group the
            old manifest gave it (a shard without one is its own group).
    """
    folder = Path(folder)
    old = read_manifest(folder) or {}
    if groups is None:
        groups = {s["path"]: s["group"] for s in old.get("shards", []) if "group" in s}
    shards = [_with_group(shard_summary(f), groups) for f in sorted(folder.glob("*.mcap"))]
    labels = dict(old.get("label_sets", {}))
    labels.update(label_configs or {})
    present = {k for s in shards for k in s["label_sets"]}
    manifest = {
        "format": "vopdata-dataset",
        "schema_version": str(schema.SCHEMA_VERSION),
        "generator": asdict(generator) if generator else old.get("generator"),
        "samples": sum(s["samples"] for s in shards),
        "shards": shards,
        "label_sets": {k: v for k, v in labels.items() if k in present},
    }
    return _write_json(folder / MANIFEST, manifest)


def update_manifest_entry(
    shard: str | os.PathLike[str], *, label_configs: Mapping[str, Any] | None = None
) -> Path | None:
    """Refresh one shard's entry in its folder's ``manifest.json``, atomically.

    Labelling calls this as each shard is rewritten, so an interrupted run leaves a manifest that
    agrees with every shard on disk. A folder without a manifest is left without one.

    Args:
        shard: the shard whose entry (sample count, size, sha256, label sets) is refreshed.
        label_configs: label-set id -> config dict, merged into the manifest's ``label_sets``.
    """
    shard = Path(shard)
    folder = shard.parent
    manifest = read_manifest(folder)
    if manifest is None:
        return None
    old = {s["path"]: s["group"] for s in manifest.get("shards", []) if "group" in s}
    entry = _with_group(shard_summary(shard), old)
    shards = [s for s in manifest.get("shards", []) if s.get("path") != shard.name] + [entry]
    shards.sort(key=lambda s: s["path"])
    labels = dict(manifest.get("label_sets", {}))
    labels.update(label_configs or {})
    present = {k for s in shards for k in s.get("label_sets", [])}
    manifest.update(
        shards=shards,
        samples=sum(s.get("samples", 0) for s in shards),
        label_sets={k: v for k, v in labels.items() if k in present},
    )
    return _write_json(folder / MANIFEST, manifest)


def _with_group(entry: dict[str, Any], groups: Mapping[str, str]) -> dict[str, Any]:
    group = groups.get(entry["path"])
    return entry if group is None else {**entry, "group": str(group)}


def manifest_groups(manifest: Mapping[str, Any], names: Iterable[str]) -> dict[str, str]:
    """Shard file name -> ``group``, for those of ``names`` the manifest gives one.

    A manifest written before the per-shard ``group`` existed is read as its collector laid the
    shards out: the sim collector recorded ``chain_shards`` L in its generator config, and chain
    ``c`` holds the shards ``shard-NNNNN.mcap`` numbered ``[c*L, (c+1)*L)``. That is the
    migration of the old layout, so an existing dataset splits into the same groups as before.
    """
    entries = [s for s in manifest.get("shards", []) if isinstance(s, dict)]
    named = {s["path"]: str(s["group"]) for s in entries if s.get("group") is not None}
    if named:
        return {n: named[n] for n in names if n in named}
    cfg = (manifest.get("generator") or {}).get("config") or {}
    chain = cfg.get("chain_shards", 1) if isinstance(cfg, dict) else 1
    if not (isinstance(chain, int) and chain > 1):
        return {}
    found = ((n, re.fullmatch(r"shard-(\d+)\.mcap", n)) for n in names)
    return {n: f"chain{int(m.group(1)) // chain}" for n, m in found if m}


def _write_json(path: Path, body: dict[str, Any]) -> Path:
    """The manifest's JSON, written atomically (a full disk is one line naming it)."""
    from vopdata.io.outputs import write_bytes_atomic

    return write_bytes_atomic(path, (json.dumps(body, indent=2, sort_keys=True) + "\n").encode())


def read_manifest(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The manifest of a dataset folder, or None when it has none.

    Raises:
        DatasetError: the manifest exists but is not valid JSON.
    """
    from vopdata.io import remote

    if remote.is_remote(folder):
        url = f"{str(folder).rstrip('/')}/{MANIFEST}"
        text = remote.read_text(url)
        return None if text is None else _parse_manifest(url, text)
    f = Path(remote.localize(folder)) / MANIFEST
    if not f.is_file():
        return None
    return _parse_manifest(f, f.read_bytes())


def _parse_manifest(f: str | Path, data: bytes | str) -> dict[str, Any]:
    """The manifest's JSON, checked for the shape its readers rely on."""
    fix = "delete it and run `vopdata label` on the folder, which rebuilds it, or re-collect"
    try:
        manifest = json.loads(data.decode("utf-8") if isinstance(data, bytes) else data)
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{f}: not UTF-8 text (byte {exc.start}); {fix}") from None
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{f}: not valid JSON ({exc.msg} at line {exc.lineno}); {fix}") from None
    # Valid JSON can still be a damaged manifest: check the shape its readers rely on.
    shards = manifest.get("shards", []) if isinstance(manifest, dict) else None
    if not (
        isinstance(shards, list)
        and all(isinstance(s, dict) and isinstance(s.get("path"), str) for s in shards)
        and isinstance(manifest.get("label_sets", {}), dict)
        and isinstance(manifest.get("generator"), (dict, type(None)))
    ):
        raise DatasetError(f"{f}: not a vopdata manifest (damaged or foreign); {fix}")
    return manifest
