"""The io stage's verbs: ``vopdata info`` and ``vopdata validate``."""

from __future__ import annotations

import argparse
import json

__all__ = ["register", "run_info", "run_validate"]


def register(sub) -> None:
    """Add ``info`` and ``validate`` to the ``vopdata`` command line."""
    _register_info(sub)
    _register_validate(sub)


def _register_info(sub) -> None:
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
        n, freed, where = clear_cache(args.path)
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
        f"episodes        {info['episodes']}",
        f"label sets      {', '.join(info['label_sets']) or 'none'}",
        f"bytes/sample    {bps:.0f}" if bps else "bytes/sample    -",
        f"scenario mix    {mix}",
        f"topics          {', '.join(info['topics'])}",
    ]
    if info["generator"]:
        g = info["generator"]
        lines.append(f"generator       {g.get('collector')} (seed {g.get('seed')})")
    if info["cache_bytes"]:
        lines.append(
            f"cache           {_size(info['cache_bytes'])} in {', '.join(info['cache_dirs'])} "
            "(VOPDATA_CACHE_DIR moves it, VOPDATA_CACHE=off turns it off, --clear-cache empties it)"
        )
    for d in info["damaged"]:
        lines.append(f"damaged         {d}")
    print("\n".join(lines))
    return 0


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 100_000 else f"{n / 1e3:.0f} kB"


def _register_validate(sub) -> None:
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
