"""``vopdata collect COLLECTOR ...``: the collectors' verbs, dispatched through a registry.

Each entry of :data:`COLLECTORS` names a module whose ``register(subparsers)`` adds one
subcommand of ``vopdata collect``, exactly as ``vopdata/cli.py`` does for the top-level verbs.
The contract every collector keeps is in this package's docstring (:mod:`vopdata.collectors`).
"""

from __future__ import annotations

import argparse
import functools

from vopdata.extras import register_verbs
from vopdata.io.lock import add_lock_timeout, dataset_lock

__all__ = ["COLLECTORS", "register"]

# ``vopdata collect NAME`` -> the module that registers it, in --help order.
COLLECTORS = {
    "sim": "vopdata.collectors.sim.cli",
    "bag": "vopdata.collectors.bag.cli",
}


def register(subparsers) -> None:
    """Add ``collect`` and one subcommand per registered collector to the command line."""
    p = subparsers.add_parser(
        "collect",
        help="produce datasets: `vopdata collect COLLECTOR ...`",
        description="Produce a dataset folder of shards with one of the collectors.",
    )
    sub = p.add_subparsers(dest="collector", metavar="COLLECTOR")
    # A collector whose optional extra is missing simply is not offered (its REQUIRES).
    register_verbs(sub, COLLECTORS.values())
    for name, collector in sub.choices.items():
        # One writer per dataset folder, for every collector: taken here, around its verb.
        add_lock_timeout(collector)
        collector.set_defaults(func=functools.partial(_locked, collector.get_default("func"),
                                                      name))  # fmt: skip
    p.set_defaults(func=lambda args: _need_collector(p))


def _locked(func, name: str, args: argparse.Namespace) -> int:
    """Run a collector's verb holding the lock of its ``--out`` folder (none for a dry run)."""
    if not getattr(args, "out", None) or getattr(args, "dry_run", False):
        return func(args)
    with dataset_lock(args.out, timeout=args.lock_timeout, verb=f"vopdata collect {name}"):
        return func(args)


def _need_collector(p: argparse.ArgumentParser) -> int:
    p.print_help()
    return 2
