"""``vopdata train DATA... --out RUN``: the command line of the trainer (also ``train_vopnet.py``).

Flags override ``--config FILE``, which overrides the defaults of
:class:`~vopdata.train.config.TrainConfig`. Re-running the same command on the same ``--out``
resumes from ``RUN/last.pt``.

The path of ``DATA``: the flags become a config (:func:`config_from_args`), the shards are
selected once (:func:`vopdata.io.select.select_shards`: listed, grouped, split), the loader is
chosen (:func:`vopdata.train.batches.choose_loader`), and :func:`vopdata.train.loop.train` runs.
Importing this module imports neither torch nor the trainer: only :func:`run` does.
"""

from __future__ import annotations

import argparse
import json
import signal

from vopdata.model_names import DEFAULT_MODEL, MODEL_SUMMARIES, RECOMMENDED
from vopdata.train.config import STREAM_ABOVE_BYTES, StreamConfig

__all__ = ["REQUIRES", "add_arguments", "register", "run", "config_from_args"]

REQUIRES = ("torch",)  # vopdata.extras: `train` is offered only with it


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the trainer's arguments to ``p`` (shared by ``vopdata train`` and train_vopnet.py)."""
    _data_flags(p)
    _model_flags(p)
    _run_flags(p)
    _loader_flags(p)
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    return p


def _data_flags(p: argparse.ArgumentParser) -> None:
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
    p.add_argument(
        "--history-stride",
        type=int,
        default=None,
        metavar="K",
        help="samples between those frames, so T frames span (T-1)*K sample periods: motion "
        "shows over a longer stretch (TrainConfig.history_stride: 1, consecutive)",
    )


def _model_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--model",
        default=None,
        metavar="NAME",
        help=f"network to train (TrainConfig.model_name: {DEFAULT_MODEL}, the paper's model, kept "
        f"as the default for reproduction; recommended: {RECOMMENDED}): "
        + "; ".join(f"{name}: {summary}" for name, summary in MODEL_SUMMARIES.items()),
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
        "--moving-weight",
        type=float,
        default=None,
        metavar="W",
        help="loss weight of samples whose nearest obstacle moves, against 1 for the rest "
        "(TrainConfig.moving_weight: 1, the paper's loss)",
    )
    p.add_argument(
        "--prior-penalty",
        type=float,
        default=None,
        metavar="L",
        help="vopnet-static: add L * mean |v_hi - prior| (m/s) to the loss, so the correction "
        "stays quiet unless it pays (TrainConfig.prior_penalty: 0)",
    )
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


def _run_flags(p: argparse.ArgumentParser) -> None:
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


def _loader_flags(p: argparse.ArgumentParser) -> None:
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


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "train",
        help="train VOP-Net on labelled shards",
        description="Train VOP-Net on labelled shards (resumes RUN/last.pt; torchrun for DDP). "
        f"The default is the paper's {DEFAULT_MODEL}; the recommended model is {RECOMMENDED}.",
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
        history_stride=args.history_stride,
        model_name=args.model,
        augment=args.augment,
        compile=args.compile,
        max_steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        moving_weight=args.moving_weight,
        prior_penalty=args.prior_penalty,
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


def run(args: argparse.Namespace) -> int:
    """Resolve the config, select the shards (groups kept whole), train; returns the exit code."""
    from vopdata.io.select import select_shards
    from vopdata.train.batches import choose_loader
    from vopdata.train.dist import Distributed
    from vopdata.train.loop import train

    config = config_from_args(args)
    split = select_shards(args.data, args.val, val_fraction=config.val_fraction,
                          fraction=config.fraction, seed=config.seed)  # fmt: skip
    loader = choose_loader(split.train, stream=args.stream, stream_above_gb=args.stream_above,
                           shuffle_buffer=args.shuffle_buffer, workers=args.loader_workers,
                           verbose=not args.quiet)  # fmt: skip
    result = train(
        config,
        split,
        args.out,
        restart=args.restart,
        verbose=not args.quiet,
        skip_damaged=args.skip_damaged,
        stream=loader,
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
