"""``vopdata eval CKPT DATA... [--json]``: metrics of a checkpoint or baseline on labelled shards."""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["register", "run"]


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a checkpoint (or a baseline) on labelled shards",
        description=(
            "Evaluate a VOP-Net (a checkpoint or an export) against the labels of DATA: IoU, MSE, FS, FU overall, "
            "per scenario, per curriculum level, by clearance to the nearest obstacle and by "
            "whether the dominant (nearest) obstacle moves, and the navigation outcomes of "
            "DATA's whole episodes per scenario (success, collision, timeout, speeds). CKPT may also be baseline:static "
            "(every LiDAR point a static obstacle) or baseline:cluster (cluster, track, VO)."
        ),
    )
    p.add_argument(
        "ckpt",
        metavar="CKPT",
        help="checkpoint .pt, TorchScript export, .pt2 program, or baseline:static / baseline:cluster",
    )
    p.add_argument(
        "data", metavar="DATA", nargs="+", help="shard files or dataset folders (paths or URLs)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument(
        "--label-set",
        default=None,
        help="label-set id (default: the checkpoint's, or the only one)",
    )
    # A flag without a value: with nargs="*" it swallowed the positionals after it.
    p.add_argument(
        "--baselines",
        action="store_true",
        help="also evaluate every baseline (static, cluster) on the same samples",
    )
    p.add_argument(
        "--baseline",
        action="append",
        default=None,
        metavar="NAME",
        help="also evaluate this baseline (static or cluster); repeatable",
    )
    p.add_argument("--batch-size", type=int, default=1024, help="samples per forward pass")
    p.add_argument("--device", default="auto", help="auto, cpu or cuda[:K]")
    p.add_argument(
        "--max-samples", type=int, default=None, help="evaluate at most N evenly spaced samples"
    )
    p.add_argument(
        "--online",
        action="store_true",
        help="score only the paper's online states: those of successful whole episodes between "
        "5%% and 95%% of their start-to-goal progress (docs/closed_loop.md)",
    )
    p.add_argument(
        "--predictions",
        default=None,
        metavar="FILE.npz",
        help="also write the scored samples' predictions, labels and rows (NumPy .npz: rows, "
        "labels, model or the baseline, and each --baseline), for analyses of your own",
    )
    p.add_argument(
        "--skip-damaged",
        action="store_true",
        help="evaluate the readable part of shards that fail their checks, instead of refusing "
        "them; says how many samples it skipped",
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from vopdata.errors import ConfigError
    from vopdata.evaluate.core import BASELINES, evaluate, format_report

    if args.batch_size < 1:
        raise ConfigError(f"--batch-size: must be >= 1, got {args.batch_size}")
    if args.max_samples is not None and args.max_samples < 1:
        raise ConfigError(f"--max-samples: must be >= 1, got {args.max_samples}")
    picked = tuple(dict.fromkeys(args.baseline or ()))
    for name in picked:  # checked here, not by argparse, so that the parser needs no core
        if name not in BASELINES:
            raise ConfigError(
                f"--baseline: unknown baseline {name!r}; known: {', '.join(BASELINES)}"
            )
    baselines = BASELINES if args.baselines else picked
    if args.predictions is not None:
        from vopdata.io.outputs import check_output

        check_output(args.predictions, flag="--predictions")  # before the work, not after
    result = evaluate(
        args.ckpt,
        args.data,
        label_set=args.label_set,
        baselines=baselines,
        batch_size=args.batch_size,
        device=args.device,
        max_samples=args.max_samples,
        skip_damaged=args.skip_damaged,
        online=args.online,
        keep_predictions=args.predictions is not None,
    )
    preds = result.pop("predictions", None)
    if preds is not None:
        import io

        import numpy as np

        from vopdata.io.outputs import write_bytes_atomic

        buf = io.BytesIO()
        np.savez(buf, **preds)
        write_bytes_atomic(args.predictions, buf.getvalue())
    if result.get("damage_note"):
        print(result["damage_note"], file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    else:
        print(format_report(result))
    return 0
