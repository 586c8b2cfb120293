"""The training loop: AdamW, warm-up + cosine, AMP, clipping, validation, checkpoints, DDP.

One call, :func:`train`, runs (or resumes) a run in a folder::

    RUN/last.pt      the latest state (every ``ckpt_every`` steps and at the end)
    RUN/best.pt      the state with the best validation IoU so far
    RUN/log.jsonl    one JSON record per line (see :mod:`vopdata.train.log`)

Under ``torchrun`` (``WORLD_SIZE`` > 1) every process loads the same shards and trains on its
slice of each global batch; gradients are averaged by DDP (gloo on CPU, NCCL on CUDA). Rank 0
validates and writes the files, in the same format as a single-process run.

Ctrl-C (SIGINT) and SIGTERM (what schedulers and spot instances send before they stop a job)
end the current step, write ``last.pt`` at that step and return with ``stopped`` naming the
signal; under torchrun every rank stops at the same step (the stop flag travels with the
per-step all-reduce) and rank 0 writes. A second Ctrl-C aborts at once.

Determinism: on CPU, the same data, config and seed give bit-identical weights, and a run
killed and resumed from ``last.pt`` ends with the same weights as one that never stopped:
the batch order and the learning rate are pure functions of the step, and the model,
optimizer and RNG states are restored exactly. A ``time_budget_min`` makes the schedule (and
the stopping step) depend on wall time, so it is not deterministic by design.
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vopdata.errors import CheckpointError, ConfigError, DamagedDataError, DatasetError
from vopdata.models import read_checkpoint
from vopdata.models.runtime import amp_context, predict, resolve_device
from vopdata.train.augment import Augmentation
from vopdata.train.checkpoint import (
    git_commit,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from vopdata.train.config import RESUME_IGNORED_FIELDS, TrainConfig
from vopdata.train.data import (
    BatchPlan,
    ShardSplit,
    TrainArrays,
    choose_label_set,
    make_train_arrays,
)
from vopdata.train.log import RunLog
from vopdata.train.loss import vop_loss_terms

__all__ = ["TrainResult", "train", "learning_rate", "build_model", "Distributed"]


@dataclass(frozen=True)
class TrainResult:
    """What a finished (or stopped) run left behind.

    Attributes:
        out: the run folder.
        step: optimiser steps completed.
        stopped: "max_steps", "time_budget", "complete" (nothing left to do on resume), or
            "SIGINT" / "SIGTERM" (stopped by that signal; ``last.pt`` holds this step).
        metrics: the final validation metrics.
        best: the best validation metrics (with their ``step``).
        train_samples / val_samples: labelled samples used; dropped_*: unlabelled ones dropped.
    """

    out: Path
    step: int
    stopped: str
    metrics: dict[str, float]
    best: dict[str, float]
    train_samples: int
    val_samples: int
    dropped_train: int
    dropped_val: int
    samples_seen: int = 0


# --------------------------------------------------------------------------- distributed


@dataclass(frozen=True)
class Distributed:
    """This process's place in a torchrun job (rank 0 of 1 without torchrun)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> Distributed:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        return cls(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))


def _init_distributed(dist_info: Distributed, device: torch.device) -> bool:
    """Join the process group torchrun set up; returns True if this call created it."""
    import torch.distributed as dist

    if not dist_info.enabled or dist.is_initialized():
        return False
    backend = "nccl" if device.type == "cuda" else "gloo"
    dist.init_process_group(backend=backend)
    return True


def _all_max(values: list[float], dist_info: Distributed, device: torch.device) -> list[float]:
    """The element-wise maximum of ``values`` over all ranks (identity without DDP)."""
    if not dist_info.enabled:
        return values
    import torch.distributed as dist

    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return t.tolist()


def _dense_grads(model: torch.nn.Module) -> None:
    """Give weights with a size-1 dimension gradients in their own (contiguous) layout.

    The CPU depthwise convolution returns the (C, 1, k, k) weight's gradient with stride 1 on
    the size-1 axis, which DDP's reducer finds different from its bucket view, and warns "Grad
    strides do not match bucket view strides" once per rank. A hook that copies such
    gradients into the contiguous layout before they are accumulated removes the cause.
    """
    for p in model.parameters():
        if p.requires_grad and 1 in p.shape[:-1]:
            p.register_hook(lambda g: g.clone(memory_format=torch.contiguous_format))


class StopSignals:
    """While active, SIGINT and SIGTERM set ``signum`` instead of killing the process.

    The loop reads the flag between steps, so a stop always lands on a completed step. A
    second SIGINT raises KeyboardInterrupt at once (for a user who does not want to wait).
    Outside the main thread signals cannot be caught; there it does nothing.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum = 0
        self._old: dict[int, Any] = {}

    def _handle(self, signum, _frame) -> None:
        if self.signum and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)


def _barrier(dist_info: Distributed) -> None:
    if dist_info.enabled:
        import torch.distributed as dist

        dist.barrier()


def gather_rng_states(dist_info: Distributed) -> list[dict[str, Any]]:
    """Every rank's RNG states, in rank order (a collective under DDP)."""
    mine = rng_state()
    if not dist_info.enabled:
        return [mine]
    import torch.distributed as dist

    states: list[Any] = [None] * dist_info.world
    dist.all_gather_object(states, mine)
    return states


def restore_rng(ckpt: dict[str, Any], dist_info: Distributed) -> None:
    """Give this rank the RNG states it had when ``ckpt`` was saved.

    A checkpoint from a run with another world size (or one without ``rng_per_rank``) has no
    state for this rank; rank 0's is used then, so a resume stays reproducible per world size.
    """
    per_rank = ckpt.get("rng_per_rank") or []
    if len(per_rank) == dist_info.world:
        set_rng_state(per_rank[dist_info.rank])
    else:
        set_rng_state(ckpt["rng"])


# --------------------------------------------------------------------------- pieces


def learning_rate(config: TrainConfig, step: int, elapsed_s: float = 0.0) -> float:
    """Linear warm-up to ``lr``, then a cosine to ``lr * min_lr_ratio``.

    The cosine's progress is ``(step - warmup) / (max_steps - warmup)``, or the share of the
    time budget used if that is further along, so a time-limited run still anneals.
    """
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    span = max(1, config.max_steps - config.warmup_steps)
    progress = (step - config.warmup_steps) / span
    if config.time_budget_min is not None:
        progress = max(progress, elapsed_s / (60.0 * config.time_budget_min))
    progress = min(1.0, max(0.0, progress))
    floor = config.lr * config.min_lr_ratio
    return floor + (config.lr - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_model(config: TrainConfig, arrays: TrainArrays, geometry) -> torch.nn.Module:
    """The ``config.model_name`` network for this data: beams/range from the scans, d/v_max
    (and, for the static prior, r_A and tau) from the label set."""
    from vopdata.models import build_named

    return build_named(
        config.model_name,
        label_meta=arrays.meta,
        beams=int(arrays.scans.shape[1]),
        history=config.history,
        directions=int(arrays.meta.directions),
        v_max=float(arrays.meta.v_max),
        range_max=float(geometry.range_max),
        ego_motion=config.ego_motion,
        **config.model,
    )


def _param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    # Decay only kernels and weight matrices; biases and norm scales are left free.
    decay, free = [], []
    for p in model.parameters():
        if p.requires_grad:
            (decay if p.ndim >= 2 else free).append(p)
    return [
        {"params": decay, "weight_decay": weight_decay},
        {"params": free, "weight_decay": 0.0},
    ]


def _schema_version() -> str:
    from vopdata.schema import SCHEMA_VERSION

    return str(SCHEMA_VERSION)


def _check_resume(ckpt: dict, config: TrainConfig, split: ShardSplit, path: Path) -> None:
    old = dict(ckpt["train_config"])
    old.setdefault("model_name", "vopnet")  # a checkpoint from before --model trained vopnet
    old.setdefault("augment", [])  # ... and from before --augment, without augmentation
    old.setdefault("compile", False)
    new = config.to_dict()
    for key in sorted(set(old) | set(new)):
        if key in RESUME_IGNORED_FIELDS:
            continue
        if old.get(key) != new.get(key):
            raise ConfigError(
                f"{path}: cannot resume: {key}={old.get(key)!r} in the checkpoint but "
                f"{new.get(key)!r} now; use the same settings, another --out, or --restart"
            )
    data = ckpt.get("data", {})
    if list(data.get("train", [])) != list(split.train) or list(data.get("val", [])) != list(
        split.val
    ):
        raise ConfigError(
            f"{path}: cannot resume: the DATA/--val shards differ from the checkpoint's; "
            "pass the same data, another --out, or --restart"
        )


# --------------------------------------------------------------------------- validation


@torch.no_grad()
def validate(
    model: torch.nn.Module,
    data: TrainArrays,
    *,
    alpha: float,
    device: torch.device,
    autocast=nullcontext,
    max_samples: int | None = None,
    batch_size: int = 1024,
) -> dict[str, float]:
    """Validation metrics (iou, mse, fs, fu, loss) over ``data`` (evenly thinned to max_samples)."""
    from vopdata.labels.metrics import region_metrics

    n = len(data)
    if max_samples is not None and n > max_samples:
        idx = torch.from_numpy(np.linspace(0, n - 1, max_samples).round().astype(np.int64))
    else:
        idx = torch.arange(n)
    pred = predict(model, data, idx, batch_size=batch_size, device=device, autocast=autocast)
    target = data.labels[idx.to(data.labels.device)].cpu()
    out = region_metrics(pred.numpy(), target.numpy())
    # The loss from the same metrics: L = alpha * (1 - IoU) + (1 - alpha) * MSE.
    out["loss"] = alpha * (1.0 - out["iou"]) + (1.0 - alpha) * out["mse"]
    out["samples"] = int(idx.numel())
    return out


# --------------------------------------------------------------------------- the loop


def train(
    config: TrainConfig,
    split: ShardSplit,
    out: str | Path,
    *,
    restart: bool = False,
    on_step: Callable[[int], None] | None = None,
    verbose: bool = True,
    skip_damaged: bool = False,
    stream=None,
) -> TrainResult:
    """Train (or resume) a VOP-Net run in ``out``.

    Args:
        config: the resolved, validated :class:`TrainConfig`.
        split: the shard split (see :func:`vopdata.train.data.split_shards`).
        out: the run folder. If it holds ``last.pt``, the run resumes from it (the config,
            apart from :data:`RESUME_IGNORED_FIELDS`, and the shards must match).
        restart: ignore and replace an existing ``last.pt``/``best.pt``/``log.jsonl``.
        on_step: called with the completed step count after every step (tests use it to kill
            a run in the middle).
        verbose: print one progress line per log record (rank 0).
        skip_damaged: train on the readable part of damaged shards instead of refusing them.
        stream: a :class:`~vopdata.train.stream.StreamConfig` to stream the training shards
            (bounded memory) instead of loading them all; None: the in-memory path.

    Returns:
        A :class:`TrainResult`.

    Raises:
        ConfigError / DatasetError / CheckpointError: bad settings, data or checkpoint.
    """
    from vopdata.io.outputs import check_output

    out = check_output(out, flag="--out", kind="folder")  # checked now, created later
    dist_info = Distributed.from_env()
    device = resolve_device(config.device, dist_info.local_rank)
    threads = config.num_threads or max(1, (os.cpu_count() or 1) // dist_info.world)
    torch.set_num_threads(threads)
    created_group = _init_distributed(dist_info, device)
    try:
        return _train(config, split, out, dist_info, device, restart, on_step, verbose,
                      skip_damaged, stream)  # fmt: skip
    finally:
        if created_group:
            import torch.distributed as dist

            dist.destroy_process_group()


def _train(
    config, split, out, dist_info, device, restart, on_step, verbose, skip_damaged, stream
) -> TrainResult:
    t_setup = time.perf_counter()
    last_path, best_path, log_path = out / "last.pt", out / "best.pt", out / "log.jsonl"
    ckpt = None
    if last_path.exists() and not restart:
        ckpt = read_checkpoint(last_path)
        _check_resume(ckpt, config, split, last_path)
        from vopdata.train.stream import check_resume

        check_resume(ckpt, stream, last_path)
    # ---- data: both sides of the split, one label set, unlabelled samples dropped
    from vopdata.io import load_samples
    from vopdata.io.reader import damage_message, damage_summary

    # Streaming reads only its first shard here, for the label set and the model's shapes.
    train_in = list(split.train) if stream is None else list(split.train[:1])
    if stream is None:
        val_in = list(split.val)
    else:
        from vopdata.train.stream import val_shards

        val_in = val_shards(split.val, config.val_max_samples)

    def load(files):
        # Both sides are read before refusing, so that one line names every damaged shard.
        try:
            arr = load_samples(
                files, history=config.history, label_set=config.label_set, skip_damaged=True
            )
        except DamagedDataError as exc:  # nothing readable is left on this side
            return None, exc.damage
        return arr, arr.damage

    (train_arr, d_train), (val_arr, d_val) = load(train_in), load(val_in)
    damage = (*d_train, *d_val)
    if damage and not skip_damaged:
        raise DamagedDataError(damage_message(damage), damage)
    if train_arr is None or val_arr is None:
        side = "training" if train_arr is None else "validation"
        raise DamagedDataError(f"{damage_message(damage)}: no {side} shard is readable", damage)
    if damage and verbose and dist_info.main:
        print(damage_summary(damage), flush=True)
    label_set = choose_label_set(train_arr, config.label_set, "DATA")
    if label_set not in val_arr.labels:
        # The validation shards may be held out of DATA: say which files, not only "--val".
        first = Path(split.val[0]).name if split.val else "?"
        more = f" and {len(split.val) - 1} more" if len(split.val) > 1 else ""
        raise DatasetError(
            f"the validation shards ({first}{more}) have no label set {label_set!r} (they "
            f"have: {', '.join(sorted(val_arr.labels)) or 'none'}); label them with "
            f"`vopdata label`, or pass --val with data that has it"
        )
    if train_arr.label_meta[label_set] != val_arr.label_meta[label_set]:
        raise DatasetError(f"--val: label set {label_set!r} was computed with another LabelConfig")
    if train_arr.geometry.beams != val_arr.geometry.beams:
        raise DatasetError(
            f"--val: {val_arr.geometry.beams}-beam scans, but DATA has {train_arr.geometry.beams}"
        )
    geometry = train_arr.geometry
    sample_period_ns = train_arr.sample_period_ns  # recorded, so eval/viz can warn on others
    train_data = make_train_arrays(train_arr, label_set, ego_motion=config.ego_motion, what="DATA")
    val_data = make_train_arrays(val_arr, label_set, ego_motion=config.ego_motion, what="--val")
    meta = train_data.meta
    augment = Augmentation.for_layout(config.augment, geometry.beams, meta.directions)
    del train_arr, val_arr
    # The run folder appears only once the inputs are checked: a refused run leaves nothing.
    if dist_info.main:
        out.mkdir(parents=True, exist_ok=True)
        if restart:
            for p in (last_path, best_path, log_path):
                p.unlink(missing_ok=True)
    _barrier(dist_info)
    if device.type == "cuda" and stream is None:
        # Gather batches on the GPU when the columns fit comfortably; else copy each batch.
        free, _ = torch.cuda.mem_get_info(device)
        if train_data.nbytes() + val_data.nbytes() < 0.4 * free:
            train_data, val_data = train_data.to(device), val_data.to(device)

    # ---- model and optimiser (seeded: every rank builds the same initial weights)
    torch.manual_seed(config.seed)
    model = build_model(config, train_data, geometry).to(device)
    optimizer = torch.optim.AdamW(_param_groups(model, config.weight_decay), lr=config.lr)
    step, samples_seen, elapsed_prev = 0, 0, 0.0
    best: dict[str, Any] = {}
    metrics: dict[str, Any] = {}
    if ckpt is not None:
        try:
            model.load_state_dict(ckpt["model_state"])
            optimizer.load_state_dict(ckpt["optimizer_state"])
        except (RuntimeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"{last_path}: does not fit this model ({exc})") from exc
        restore_rng(ckpt, dist_info)
        step = int(ckpt["step"])
        samples_seen = int(ckpt.get("samples_seen", 0))
        elapsed_prev = float(ckpt.get("elapsed_s", 0.0))
        best = dict(ckpt.get("best", {}))
        metrics = dict(ckpt.get("metrics", {}))
    net: torch.nn.Module = model
    if dist_info.enabled:
        from torch.nn.parallel import DistributedDataParallel as DDP

        _dense_grads(model)
        net = DDP(model, device_ids=[device.index] if device.type == "cuda" else None)
    if config.compile:
        net = torch.compile(net)  # the step only; validation and checkpoints use ``model``
    autocast = amp_context(config.amp, device)
    plan = BatchPlan(
        len(train_data), config.batch_size, config.seed, dist_info.rank, dist_info.world
    )
    # (The plan's batch shrinks to a small dataset; a stream's data size is not known here.)
    global_batch = plan.batch_size if stream is None else config.batch_size
    batches = None
    if stream is not None:
        from vopdata.train.stream import ShardStream, StreamBatches, resume_position

        start, offset, note = resume_position(
            (ckpt or {}).get("stream"), rank=dist_info.rank, world=dist_info.world, config=stream
        )
        if note and verbose and dist_info.main:
            print(f"resume: {note}", flush=True)
        batches = StreamBatches(
            ShardStream(split.train, label_set=label_set, history=config.history,
                        ego_motion=config.ego_motion, batch=global_batch // dist_info.world,
                        seed=config.seed, rank=dist_info.rank, world=dist_info.world,
                        config=stream, start=start, offset=offset),
            pin_memory=device.type == "cuda",
        )  # fmt: skip

    # rerun cannot append to an .rrd: a resumed run writes its own file next to the first.
    rrd = out / ("scalars.rrd" if ckpt is None else f"scalars-from-{step}.rrd")
    log = RunLog(log_path, enabled=dist_info.main, rerun_path=rrd if config.rerun else None)
    commit = git_commit()
    common = {
        "model_config": model.config.to_dict(),
        "model_name": config.model_name,
        "train_config": config.to_dict(),
        "schema_version": _schema_version(),
        "label_config": asdict(meta),
        "data": split.to_dict(),
        "sample_period_ns": sample_period_ns,
        "git_commit": commit,
        "world_size": dist_info.world,
        "stream_config": None if stream is None else stream.to_dict(),
    }

    def say(msg: str) -> None:
        if verbose and dist_info.main:
            print(msg, flush=True)

    def checkpoint_body(rng_per_rank: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        rng = rng_per_rank if rng_per_rank is not None else [rng_state()]
        return {
            **common,
            "model_state": model.state_dict(),
            "optimizer_state": optimizer.state_dict(),
            "metrics": metrics,
            "best": best,
            "step": step,
            "epoch": plan.epoch_of(max(0, step - 1)) if batches is None else batches.epoch,
            "samples_seen": samples_seen,
            "elapsed_s": elapsed,
            "rng": rng[0],
            "rng_per_rank": rng,
        }

    def run_validation() -> None:
        nonlocal metrics, best
        if dist_info.main:
            model.eval()
            metrics = validate(
                model,
                val_data,
                alpha=config.alpha,
                device=device,
                autocast=autocast,
                max_samples=config.val_max_samples,
            )
            model.train()
            metrics["step"] = step
            metrics["samples_seen"] = samples_seen
            log.write("val", **metrics)
            say(
                f"val   step {step:>7}  iou {metrics['iou']:.4f}  mse {metrics['mse']:.4f}  "
                f"fs {metrics['fs']:.4f}  fu {metrics['fu']:.4f}"
            )
            if not best or metrics["iou"] > best["iou"]:
                best = dict(metrics)
                save_checkpoint(best_path, checkpoint_body())
        _barrier(dist_info)

    def save_last() -> None:
        rng = gather_rng_states(dist_info)  # a collective: every rank takes part
        body = checkpoint_body(rng)
        if batches is not None:  # where each rank's stream stands (also a collective)
            from vopdata.train.stream import gather_positions

            body["stream"] = gather_positions(batches, dist_info.world, stream)
        if dist_info.main:
            save_checkpoint(last_path, body)
        _barrier(dist_info)

    header = {
        # A stream learns its sample count only as it reads: null there.
        "train_samples": len(train_data) if batches is None else None,
        "val_samples": len(val_data),
        "dropped_train": train_data.dropped if batches is None else None,
        "dropped_val": val_data.dropped,
        "label_set": label_set,
        "world_size": dist_info.world,
        "device": str(device),
        "global_batch": global_batch,
        "steps_per_epoch": plan.steps_per_epoch if batches is None else None,
        "loader": "in-memory" if batches is None else "stream",
        "setup_s": time.perf_counter() - t_setup,
    }
    if ckpt is None:
        log.write(
            "start", config=config.to_dict(), data=split.to_dict(), git_commit=commit, **header
        )
    else:
        log.write("resume", step=step, **header)
    if ckpt is not None:
        say(f"resuming at step {step} from {last_path}")
    elif restart:
        say(f"--restart: starting {out} over at step 0")
    else:
        say(f"no checkpoint in {out}: starting at step 0")
    what = (
        f"{len(train_data)} train samples ({len(split.train)} shards, {train_data.dropped} "
        "unlabelled dropped)"
        if batches is None
        else f"{len(split.train)} train shards streamed ({stream.workers} loader worker(s), "
        f"shuffle buffer {stream.shuffle_buffer})"
    )
    say(
        f"{'resume' if ckpt else 'start'}: {what}, {len(val_data)} val "
        f"({len(split.val)} shards, {val_data.dropped} dropped), label set {label_set}, "
        f"{dist_info.world} process(es) on {device}"
    )

    budget_s = None if config.time_budget_min is None else 60.0 * config.time_budget_min
    t0 = time.perf_counter()
    elapsed = elapsed_prev
    stopped = "max_steps" if step < config.max_steps else "complete"
    window_t, window_n = time.perf_counter(), 0
    sums = {"loss": 0.0, "iou": 0.0, "mse": 0.0, "n": 0}
    model.train()

    # Signals are caught only around the loop: before it, Ctrl-C simply interrupts the setup.
    with StopSignals() as stop:
        while step < config.max_steps:
            # One all-reduce per step carries both the wall time and any rank's stop signal.
            elapsed, signum = _all_max(
                [elapsed_prev + time.perf_counter() - t0, float(stop.signum)], dist_info, device
            )
            if signum:
                stopped = signal.Signals(int(signum)).name
                break
            if budget_s is not None and elapsed >= budget_s:
                stopped = "time_budget"
                break
            lr = learning_rate(config, step, elapsed)
            for group in optimizer.param_groups:
                group["lr"] = lr
            if batches is None:
                idx = plan.rows(step).to(train_data.history.device)
                scans, target, odom = train_data.gather(idx)
            else:
                scans, target, odom = batches.next()
            if augment is not None:
                turn, flip = augment.draw(scans.shape[0], config.seed, step, dist_info.rank)
                scans, target, odom = augment.apply(scans, target, odom, turn, flip)
            scans = scans.to(device, non_blocking=True)
            target = target.to(device, non_blocking=True)
            if odom is not None:
                odom = odom.to(device, non_blocking=True)
            with autocast():
                pred = net(scans, odom) if odom is not None else net(scans)
            pred = pred.float()
            l_iou, l_mse = vop_loss_terms(pred, target)
            loss = (
                config.alpha * l_iou + (1.0 - config.alpha) * l_mse
            )  # = vop_loss(); the terms are logged
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip > 0:
                grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            else:
                grad_norm = torch.tensor(float("nan"))
            optimizer.step()
            step += 1
            samples_seen += global_batch
            window_n += global_batch
            # Running sums stay on the device; reading them (a sync) happens only at log time.
            sums["loss"] = sums["loss"] + loss.detach()
            sums["iou"] = sums["iou"] + (1.0 - l_iou.detach())
            sums["mse"] = sums["mse"] + l_mse.detach()
            sums["n"] += 1
            if step % config.log_every == 0 or step == config.max_steps:
                now = time.perf_counter()
                n = max(1, sums["n"])
                rec = {
                    "step": step,
                    "epoch": plan.epoch_of(step - 1) if batches is None else batches.epoch,
                    "samples_seen": samples_seen,
                    "loss": float(sums["loss"]) / n,
                    "iou": float(sums["iou"]) / n,
                    "mse": float(sums["mse"]) / n,
                    "lr": lr,
                    "grad_norm": float(grad_norm),
                    "samples_per_s": window_n / max(1e-9, now - window_t),
                    "elapsed_s": elapsed_prev + now - t0,
                }
                log.write("train", **rec)
                say(
                    f"train step {step:>7}  loss {rec['loss']:.4f}  iou {rec['iou']:.4f}  "
                    f"lr {lr:.2e}  {rec['samples_per_s']:.0f} samples/s"
                )
                window_t, window_n = now, 0
                sums = {"loss": 0.0, "iou": 0.0, "mse": 0.0, "n": 0}
            elapsed = elapsed_prev + time.perf_counter() - t0
            if step % config.eval_every == 0 and step < config.max_steps:
                run_validation()
            if step % config.ckpt_every == 0 and step < config.max_steps:
                save_last()
            if on_step is not None:
                on_step(step)

    elapsed = elapsed_prev + time.perf_counter() - t0
    if stopped in ("SIGINT", "SIGTERM"):
        save_last()  # at once: a scheduler's grace period is short, so no validation first
        say(f"{stopped}: saved {last_path} at step {step}; run the same command to resume")
    elif stopped != "complete":
        run_validation()
        save_last()
    if batches is not None:
        batches.close()
    log.write(
        "end", step=step, stopped=stopped, samples_seen=samples_seen, elapsed_s=elapsed, best=best
    )
    log.close()
    say(
        f"end   step {step} ({stopped}); best val iou {best.get('iou', float('nan')):.4f} -> {best_path}"
    )
    return TrainResult(
        out=out,
        step=step,
        stopped=stopped,
        metrics=dict(metrics),
        best=dict(best),
        samples_seen=samples_seen,
        **{k: header[k] for k in ("train_samples", "val_samples", "dropped_train", "dropped_val")},
    )
