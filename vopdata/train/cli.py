"""``vopdata train DATA... --out RUN``: the command line of the trainer (also ``train_vopnet.py``).

Flags override ``--config FILE``, which overrides the defaults of
:class:`~vopdata.train.config.TrainConfig`. Re-running the same command on the same ``--out``
resumes from ``RUN/last.pt``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal

from vopdata.train.stream import STREAM_ABOVE_BYTES, StreamConfig

__all__ = ["add_arguments", "register", "run", "config_from_args"]


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the trainer's arguments to ``p`` (shared by ``vopdata train`` and train_vopnet.py)."""
    p.add_argument(
        "data",
        metavar="DATA",
        nargs="+",
        help="training shards or dataset folders (paths or s3://, gs://, file:// URLs)",
    )
    p.add_argument(
        "--out", required=True, metavar="RUN", help="run folder (last.pt, best.pt, log.jsonl)"
    )
    p.add_argument(
        "--val",
        nargs="+",
        default=None,
        metavar="DATA",
        help="validation shards/folders (default: hold out val_fraction of DATA's shards)",
    )
    p.add_argument(
        "--fraction",
        type=float,
        default=None,
        help="train on a seeded share of the training shards",
    )
    p.add_argument(
        "--seed", type=int, default=None, help="seed of the split, the init and the batch order"
    )
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="MINUTES",
        help="stop after this much training time",
    )
    p.add_argument(
        "--config", default=None, metavar="FILE", help="YAML/JSON file of TrainConfig keys"
    )
    p.add_argument(
        "--label-set",
        default=None,
        metavar="ID",
        help="label set to train on (default: the only one)",
    )
    p.add_argument(
        "--history", type=int, default=None, metavar="T", help="frames per sample (1 = baseline 1)"
    )
    from vopdata.models import MODELS

    p.add_argument(
        "--model",
        default=None,
        choices=tuple(MODELS),
        metavar="NAME",
        help="network to train (TrainConfig.model_name: vopnet): "
        + "; ".join(f"{name}: {spec.summary}" for name, spec in MODELS.items()),
    )
    p.add_argument(
        "--augment",
        default=None,
        metavar="NAMES",
        help="exact symmetry augmentation of training batches, comma-separated: rotate "
        "(whole grid steps shared by beams and directions), mirror (TrainConfig.augment: none)",
    )
    p.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="train through torch.compile: a one-off compile, then faster CPU steps "
        "(TrainConfig.compile: off)",
    )
    p.add_argument("--steps", type=int, default=None, help="optimiser steps (max_steps)")
    p.add_argument("--batch-size", type=int, default=None, help="global batch size")
    p.add_argument("--lr", type=float, default=None, help="peak learning rate")
    p.add_argument(
        "--ego-motion",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="warp previous scans into the current frame by odometry",
    )
    p.add_argument(
        "--temporal-gain",
        type=float,
        default=None,
        metavar="G",
        help="gain of the model's temporal-difference channel, clipped to +-1 after it; about "
        "range_max / (v_max * frame period), e.g. 100, reads a range rate "
        "(TrainConfig.model.temporal_gain: 1, the paper's channel)",
    )
    p.add_argument("--device", default=None, help="auto, cpu, cuda or cuda:K")
    p.add_argument("--amp", default=None, choices=("auto", "bf16", "off"), help="mixed precision")
    p.add_argument(
        "--rerun", action="store_true", default=None, help="also log scalars to RUN/scalars.rrd"
    )
    p.add_argument(
        "--restart", action="store_true", help="discard RUN's checkpoints and start over"
    )
    p.add_argument(
        "--ckpt-every",
        type=int,
        default=None,
        metavar="STEPS",
        help="write RUN/last.pt every this many steps (TrainConfig.ckpt_every: 250); Ctrl-C "
        "and SIGTERM also write it, at the step they stop",
    )
    p.add_argument(
        "--skip-damaged",
        action="store_true",
        help="train on the readable part of shards that fail their checks, instead of refusing "
        "them; says how many samples it skipped",
    )
    p.add_argument(
        "--stream",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="stream the training shards through a shuffle buffer (bounded memory) instead of "
        "loading them all (default: stream only above --stream-above)",
    )
    p.add_argument(
        "--stream-above",
        type=float,
        default=STREAM_ABOVE_BYTES / 1e9,
        metavar="GB",
        help="stream by itself when the training shards exceed this size (default: %(default)g)",
    )
    p.add_argument(
        "--shuffle-buffer",
        type=int,
        default=StreamConfig.shuffle_buffer,
        metavar="N",
        help="samples per loader worker the stream draws batches from (default: %(default)s)",
    )
    p.add_argument(
        "--loader-workers",
        type=int,
        default=StreamConfig.workers,
        metavar="N",
        help="stream loader processes per training process, 0 = none (default: %(default)s)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    return p


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "train",
        help="train VOP-Net on labelled shards",
        description="Train VOP-Net on labelled shards (resumes RUN/last.pt; torchrun for DDP).",
    )
    add_arguments(p)
    p.set_defaults(func=run)
    return p


def config_from_args(args: argparse.Namespace):
    """The resolved :class:`TrainConfig`: defaults < --config FILE < flags."""
    from vopdata.train.config import resolve_config

    return resolve_config(
        args.config,
        label_set=args.label_set,
        history=args.history,
        model_name=args.model,
        augment=args.augment,
        compile=args.compile,
        max_steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        ego_motion=args.ego_motion,
        fraction=args.fraction,
        seed=args.seed,
        time_budget_min=args.time_budget,
        device=args.device,
        amp=args.amp,
        rerun=args.rerun,
        ckpt_every=args.ckpt_every,
        model_kwargs={"temporal_gain": args.temporal_gain},
    )


def choose_loader(args: argparse.Namespace, train_shards, *, verbose: bool) -> StreamConfig | None:
    """The stream config, or None for the in-memory loader, and one line saying which and why."""
    from vopdata.errors import ConfigError
    from vopdata.train.loop import Distributed

    if args.stream_above is None or not args.stream_above > 0:
        raise ConfigError(f"--stream-above: must be > 0 GB, got {args.stream_above}")
    from vopdata.io import remote

    urls = [s for s in train_shards if remote.is_remote(s)]
    size = sum(os.path.getsize(s) for s in train_shards if not remote.is_remote(s))
    size += sum(remote.sizes(urls)) if urls else 0
    limit = args.stream_above * 1e9
    streamed = args.stream if args.stream is not None else size > limit
    why = (
        ("--stream" if args.stream else "--no-stream")
        if args.stream is not None
        else f"{size / 1e9:.3g} GB of training shards {'>' if streamed else '<='} "
        f"--stream-above {args.stream_above:g} GB"
    )
    stream = None
    if streamed:
        stream = StreamConfig(shuffle_buffer=args.shuffle_buffer, workers=args.loader_workers)
    if verbose and Distributed.from_env().main:
        print(f"loader: {'stream' if streamed else 'in-memory'} ({why})", flush=True)
    return stream


def run(args: argparse.Namespace) -> int:
    """Resolve the config, split by shard (chains kept whole), train; returns the exit code."""
    from vopdata.train.data import expand_paths, shard_groups, split_shards
    from vopdata.train.loop import Distributed, train

    config = config_from_args(args)
    shards = expand_paths(args.data, what="DATA")
    val = expand_paths(args.val, what="--val") if args.val else None
    split = split_shards(
        shards,
        val=val,
        val_fraction=config.val_fraction,
        fraction=config.fraction,
        seed=config.seed,
        groups=shard_groups(shards),
    )
    stream = choose_loader(args, split.train, verbose=not args.quiet)
    result = train(
        config,
        split,
        args.out,
        restart=args.restart,
        verbose=not args.quiet,
        skip_damaged=args.skip_damaged,
        stream=stream,
    )
    if args.json and Distributed.from_env().main:
        print(
            json.dumps(
                {
                    "out": str(result.out),
                    "step": result.step,
                    "stopped": result.stopped,
                    "samples_seen": result.samples_seen,
                    "best": result.best,
                    "metrics": result.metrics,
                    "train_samples": result.train_samples,
                    "val_samples": result.val_samples,
                    "dropped_train": result.dropped_train,
                    "dropped_val": result.dropped_val,
                }
            )
        )
    # A run stopped by a signal exits as a process killed by it would (128 + signal number).
    return 128 + int(getattr(signal, result.stopped)) if result.stopped.startswith("SIG") else 0
