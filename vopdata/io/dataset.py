"""Dataset folders: shards plus ``manifest.json``.

The manifest records the schema version, the generator (collector, resolved config, seed) and,
per shard, its sample count, byte size, sha256 and label sets. It is rewritten atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

from vopdata import schema
from vopdata.errors import DatasetError
from vopdata.io.shard import GeneratorInfo
from vopdata.schema import parse_topic

MANIFEST = "manifest.json"


def sha256_file(path: str | os.PathLike) -> str:
    """The hex sha256 of a file's bytes: the manifest's checksum and the decode cache's key."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def list_shards(path: str | os.PathLike) -> list[Path]:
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


def shard_summary(path: Path) -> dict:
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
    folder: str | os.PathLike, *, generator: GeneratorInfo | None = None, label_configs=None
) -> Path:
    """(Re)build ``manifest.json`` from the complete shards in ``folder``, atomically.

    Args:
        folder: the dataset folder.
        generator: what produced the data; kept from the old manifest when None.
        label_configs: label-set id -> config dict, merged into the manifest's ``label_sets``.
    """
    folder = Path(folder)
    old = read_manifest(folder) or {}
    shards = [shard_summary(f) for f in sorted(folder.glob("*.mcap"))]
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
    tmp = folder / f".{MANIFEST}.tmp{os.getpid()}"
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, folder / MANIFEST)
    return folder / MANIFEST


def read_manifest(folder: str | os.PathLike) -> dict | None:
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
    return _parse_manifest(f, f.read_text())


def _parse_manifest(f, text: str) -> dict:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DatasetError(
            f"{f}: not valid JSON ({exc.msg} at line {exc.lineno}); delete it and run "
            "`vopdata label` on the folder, which rebuilds it, or re-collect"
        ) from None
