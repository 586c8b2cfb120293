"""The io stage's verbs: ``vopdata info`` and ``vopdata validate``."""

from __future__ import annotations

import argparse
import json
from typing import Any

__all__ = ["register", "run_info", "run_validate"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``info`` and ``validate`` to the ``vopdata`` command line."""
    _register_info(sub)
    _register_validate(sub)


def _register_info(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("info", help="summarise a shard or dataset folder")
    p.add_argument("path", help="dataset folder or shard (a path or an s3://, gs://, file:// URL)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--clear-cache", action="store_true",
                   help="delete the shards' decoded-array cache instead (it is rebuilt on the "
                   "next read)")  # fmt: skip
    p.set_defaults(func=run_info)


def run_info(args: argparse.Namespace) -> int:
    from vopdata.io.info import clear_cache, dataset_info

    if args.clear_cache:
        from vopdata.io import remote

        if remote.is_remote(args.path):  # that URL's fetched shards, not a local path
            n, freed, where = remote.clear_cache(args.path)
        else:
            n, freed, where = clear_cache(str(remote.localize(args.path)))
        print(f"removed {n} cache entries ({_size(freed)}) from {', '.join(where) or '-'}")
        return 0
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
        f"episodes        {info['episodes']} ({info['episodes_ended']} ended; one cut by a "
        "shard boundary counts once per shard)",
        f"label sets      {_coverage(info) or 'none'}",
        f"bytes/sample    {bps:.0f}" if bps else "bytes/sample    -",
        f"scenario mix    {mix}",
        f"topics          {', '.join(info['topics'])}",
    ]
    if info.get("scan_fovs"):
        fov = "; ".join(f"{a:.3f} to {b:.3f} rad" for a, b in info["scan_fovs"])
        lines.append(f"scan fov        {fov} (beams outside are NaN: unseen)")
    if info.get("sample_periods_ns"):
        per = ", ".join(f"{p / 1e6:.1f} ms" for p in info["sample_periods_ns"])
        lines.append(f"sample period   {per}")
    if info["generator"]:
        g = info["generator"]
        lines.append(f"generator       {g.get('collector')} (seed {g.get('seed')})")
        for src in (g.get("config") or {}).get("sources", []):  # converted bags' provenance
            sc = src.get("scans", {})
            dropped = ", ".join(f"{v} {k}" for k, v in sc.get("dropped", {}).items()) or "none"
            lines.append(
                f"source          {src.get('path')} ({src.get('size')} bytes, sha256 "
                f"{str(src.get('sha256'))[:12]}): scan {src.get('scan_topic')}, state "
                f"{src.get('state_topic')}; {sc.get('used')}/{sc.get('messages')} scans used, "
                f"dropped: {dropped}"
            )
    if info["cache_bytes"]:
        lines.append(
            f"cache           {_size(info['cache_bytes'])} in {', '.join(info['cache_dirs'])} "
            "(VOPDATA_CACHE_DIR moves it, VOPDATA_CACHE=off turns it off, --clear-cache empties it)"
        )
    for d in info["damaged"]:
        lines.append(f"damaged         {d}")
    print("\n".join(lines))
    return 0


def _coverage(info: dict[str, Any]) -> str:
    """Each label set with the share of shards and samples that carry it."""
    parts = []
    for k, c in info["label_coverage"].items():
        shards = "all shards" if c["shards"] == info["shards"] else (
            f"{c['shards']} of {info['shards']} shards")  # fmt: skip
        parts.append(f"{k} ({shards}, {c['samples']} of {info['samples']} samples)")
    return "; ".join(parts)


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 100_000 else f"{n / 1e3:.0f} kB"


def _register_validate(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("validate", help="check shards: version, checksums, time, NaNs, labels")
    p.add_argument("path", help="dataset folder or shard (a path or an s3://, gs://, file:// URL)")
    p.set_defaults(func=run_validate)


def run_validate(args: argparse.Namespace) -> int:
    from vopdata.io.validate import validate

    problems = validate(args.path)
    for line in problems:
        print(line)
    if problems:
        print(f"{len(problems)} problem(s) found in {args.path}")
        return 1
    print(f"{args.path}: valid")
    return 0
