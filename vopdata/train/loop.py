"""The training loop: AdamW, warm-up + cosine, AMP, clipping, validation, checkpoints, DDP.

One call, :func:`train`, runs (or resumes) a run in a folder::

    RUN/last.pt      the latest state (every ``ckpt_every`` steps and at the end)
    RUN/best.pt      the state with the best validation IoU so far
    RUN/log.jsonl    one JSON record per line (see :mod:`vopdata.train.log`)

A :class:`Run` holds what the loop needs (model, optimizer, batches, log) and its state; its
methods are the steps of a run: :meth:`Run.start` checks the checkpoint to resume and the data
(:func:`load_inputs`), builds the model and opens the loader's batches
(:mod:`vopdata.train.batches`, one interface for the in-memory and the streaming loader);
:meth:`Run.loop` trains; :meth:`Run.finish` validates, saves and closes.

Under ``torchrun`` (``WORLD_SIZE`` > 1) every process loads the same shards and trains on its
slice of each global batch; gradients are averaged by DDP (gloo on CPU, NCCL on CUDA; see
:mod:`vopdata.train.dist`). Rank 0 validates and writes the files, in the same format as a
single-process run.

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
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch

from vopdata.errors import CheckpointError, ConfigError, DamagedDataError, DatasetError
from vopdata.io.select import ShardSplit, choose_label_set
from vopdata.models import read_checkpoint
from vopdata.models.inputs import TrainArrays, make_train_arrays
from vopdata.models.runtime import amp_context, predict, resolve_device
from vopdata.records import ScanGeometry
from vopdata.train.augment import Augmentation
from vopdata.train.batches import Batches, Loader, OpenArgs, loader_for
from vopdata.train.checkpoint import git_commit, rng_state, save_checkpoint
from vopdata.train.config import RESUME_IGNORED_FIELDS, StreamConfig, TrainConfig
from vopdata.train.dist import (
    Distributed,
    StopSignals,
    all_max,
    barrier,
    dense_grads,
    gather_rng_states,
    init_distributed,
    restore_rng,
)
from vopdata.train.log import RunLog
from vopdata.train.loss import vop_loss_terms
from vopdata.train.stream import check_resume as check_loader

if TYPE_CHECKING:
    from vopdata.models.static_prior import StaticPriorVOPNet
    from vopdata.models.vopnet import VOPNet
    from vopdata.train.batches import MemoryBatches

__all__ = [
    "TrainResult",
    "train",
    "learning_rate",
    "build_model",
    "Distributed",
    "Inputs",
    "load_inputs",
    "Run",
    "restore_rng",
]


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


def build_model(config: TrainConfig, arrays: TrainArrays, geometry: ScanGeometry) -> VOPNet:
    """The ``config.model_name`` network for this data: beams/range from the scans, d/v_max
    (and, for the static prior, r_A and tau) from the label set."""
    from vopdata.models import build_named

    return build_named(
        config.model_name,
        label_meta=arrays.meta,
        beams=int(arrays.scans.shape[1]),
        history=config.history,
        history_stride=config.history_stride,
        directions=int(arrays.meta.directions),
        v_max=float(arrays.meta.v_max),
        range_max=float(geometry.range_max),
        ego_motion=config.ego_motion,
        **config.model,
    )


def _param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    # Decay only kernels and weight matrices; biases and norm scales are left free.
    decay: list[torch.nn.Parameter] = []
    free: list[torch.nn.Parameter] = []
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


# --------------------------------------------------------------------------- inputs


@dataclass(frozen=True)
class Inputs:
    """Both sides of the split, loaded and checked: what a run trains and validates on.

    Attributes:
        train / val: the labelled samples of each side as tensors (a stream's ``train`` holds
            only its first shard: the model's shapes).
        label_set: the label set trained on.
        geometry: the scans' geometry (beams, range).
        sample_period_ns: the data's sample period, recorded so eval/viz can warn on others.
        weights: (S,) float32 loss weight of each training sample (``moving_weight`` where
            its nearest obstacle moves, else 1), or None: the unweighted loss.
    """

    train: TrainArrays
    val: TrainArrays
    label_set: str
    geometry: ScanGeometry
    sample_period_ns: int | None
    weights: torch.Tensor | None = None


def moving_weights(arr, data: TrainArrays, weight: float, what: str = "DATA") -> torch.Tensor:
    """(S,) float32: ``weight`` for the kept samples whose nearest obstacle moves, else 1.

    Raises:
        ConfigError: the samples carry no obstacle states (a converted bag), so which obstacle
            moves is unknown.
    """
    from vopdata.evaluate.core import sample_context

    if arr.obstacles is None:
        raise ConfigError(f"moving_weight={weight:g}: {what} has no obstacle states to tell "
                          "moving samples apart; train on simulated data or drop the flag")  # fmt: skip
    ctx = sample_context(arr, data.rows.numpy(), data.meta.robot_radius)
    w = np.where(ctx["dominant_moving"], np.float32(weight), np.float32(1.0))
    return torch.from_numpy(w.astype(np.float32))


def _load_side(files: list[str], config: TrainConfig):
    """(samples or None, damage) of one side, damaged shards' readable parts included."""
    from vopdata.io import load_samples

    try:
        arr = load_samples(
            files, history=config.span, label_set=config.label_set, skip_damaged=True
        )
    except DamagedDataError as exc:  # nothing readable is left on this side
        return None, exc.damage
    return arr, arr.damage


def _check_val(train_arr, val_arr, label_set: str, split: ShardSplit) -> None:
    """Refuse validation samples that cannot be compared with the training ones."""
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


def load_inputs(
    config: TrainConfig,
    split: ShardSplit,
    loader: Loader,
    *,
    skip_damaged: bool,
    say: Callable[[str], None],
) -> Inputs:
    """Read the shards ``loader`` needs before the run, choose the label set, check both sides.

    Both sides are read before refusing, so that one line names every damaged shard.

    Raises:
        DamagedDataError: a shard is damaged and not ``skip_damaged``, or a side has nothing
            readable left.
        DatasetError: no usable label set, or validation data unlike the training data.
    """
    from vopdata.io.reader import damage_message, damage_summary

    train_in, val_in = loader.setup_shards(split, config.val_max_samples)
    (train_arr, d_train), (val_arr, d_val) = (
        _load_side(train_in, config),
        _load_side(val_in, config),
    )
    damage = (*d_train, *d_val)
    if damage and not skip_damaged:
        raise DamagedDataError(damage_message(damage), damage)
    if train_arr is None or val_arr is None:
        side = "training" if train_arr is None else "validation"
        raise DamagedDataError(f"{damage_message(damage)}: no {side} shard is readable", damage)
    if damage:
        say(damage_summary(damage))
    label_set = choose_label_set(train_arr, config.label_set, "DATA")
    _check_val(train_arr, val_arr, label_set, split)
    train_t = make_train_arrays(train_arr, label_set, ego_motion=config.ego_motion, what="DATA")
    weights = None
    if config.moving_weight != 1.0:
        if loader.kind != "in-memory":
            raise ConfigError(f"moving_weight={config.moving_weight:g}: needs the in-memory "
                              "loader (its weights are per sample); pass --no-stream")  # fmt: skip
        weights = moving_weights(train_arr, train_t, config.moving_weight)
    return Inputs(
        train=train_t,
        val=make_train_arrays(val_arr, label_set, ego_motion=config.ego_motion, what="--val"),
        label_set=label_set,
        geometry=train_arr.geometry,
        sample_period_ns=train_arr.sample_period_ns,
        weights=weights,
    )


# --------------------------------------------------------------------------- the run


class _Window:
    """The training terms summed since the last log record.

    The sums stay on the device; reading them (a sync) happens only at log time.
    """

    def __init__(self) -> None:
        self.reset(time.perf_counter())

    def reset(self, now: float) -> None:
        self.t, self.samples, self.n = now, 0, 0
        self.loss: Any = 0.0
        self.iou: Any = 0.0
        self.mse: Any = 0.0

    def add(self, loss, l_iou, l_mse, samples: int) -> None:
        self.loss = self.loss + loss.detach()
        self.iou = self.iou + (1.0 - l_iou.detach())
        self.mse = self.mse + l_mse.detach()
        self.n += 1
        self.samples += samples


class Run:
    """One training run in its folder: set up or resumed (:meth:`start`), stepped
    (:meth:`loop`), checkpointed, and finished (:meth:`finish`).

    Its state is what ``last.pt`` restores: ``step``, ``samples_seen``, the elapsed time, the
    latest and the best validation metrics, the model, the optimizer and the RNG states.
    """

    model: VOPNet
    net: Callable[..., Any]  # the module stepped: model, or its DDP / compiled wrapper
    optimizer: torch.optim.Optimizer
    augment: Augmentation | None
    train_data: TrainArrays
    val_data: TrainArrays
    batches: Batches
    log: RunLog

    def __init__(self, config: TrainConfig, split: ShardSplit, out: Path, *,
                 dist: Distributed, device: torch.device, loader: Loader,
                 verbose: bool) -> None:  # fmt: skip
        self.t_setup = time.perf_counter()
        self.config, self.split, self.out = config, split, out
        self.dist, self.device, self.loader, self.verbose = dist, device, loader, verbose
        self.last_path, self.best_path = out / "last.pt", out / "best.pt"
        self.log_path = out / "log.jsonl"
        self.step, self.samples_seen = 0, 0
        self.elapsed_prev = self.elapsed = 0.0
        self.t0 = time.perf_counter()
        self.best: dict[str, Any] = {}
        self.metrics: dict[str, Any] = {}
        self.header: dict[str, Any] = {}
        self.common: dict[str, Any] = {}
        self.weights: torch.Tensor | None = None  # per-sample loss weights (moving_weight)

    # ---- setup

    @classmethod
    def start(cls, config: TrainConfig, split: ShardSplit, out: Path, *, dist: Distributed,
              device: torch.device, loader: Loader, restart: bool, verbose: bool,
              skip_damaged: bool) -> Run:  # fmt: skip
        """Check the checkpoint to resume and the data, then build everything the loop needs."""
        run = cls(config, split, out, dist=dist, device=device, loader=loader, verbose=verbose)
        ckpt = run.resume_checkpoint(restart)
        inputs = load_inputs(config, split, loader, skip_damaged=skip_damaged, say=run.say)
        run.augment = Augmentation.for_layout(
            config.augment, inputs.geometry.beams, inputs.train.meta.directions
        )
        run.make_folder(restart)  # only now: a refused run leaves nothing behind
        run.train_data, run.val_data = loader.place(inputs.train, inputs.val, device)
        run.build_model(inputs.geometry, ckpt)
        run.weights = inputs.weights
        # After the model and the restored RNG states: the stream's DataLoader draws its seed.
        run.batches = loader.open(OpenArgs(data=run.train_data, split=split,
                                           label_set=inputs.label_set, config=config, dist=dist,
                                           device=device, saved=ckpt, say=run.say,
                                           warn=run.warn,
                                           skip_damaged=skip_damaged))  # fmt: skip
        run.open_log(inputs, ckpt, restart)
        return run

    def say(self, msg: str) -> None:
        """A progress line (rank 0, unless quiet)."""
        if self.verbose and self.dist.main:
            print(msg, flush=True)

    def warn(self, msg: str) -> None:
        """A line about what this rank alone met (any rank, unless quiet)."""
        if self.verbose:
            prefix = f"rank {self.dist.rank}: " if self.dist.enabled else ""
            print(f"{prefix}{msg}", flush=True)

    def resume_checkpoint(self, restart: bool) -> dict[str, Any] | None:
        """``last.pt`` to resume from, checked against this run's settings; None: a new run."""
        if restart or not self.last_path.exists():
            return None
        ckpt = read_checkpoint(self.last_path)
        _check_resume(ckpt, self.config, self.split, self.last_path)
        check_loader(ckpt, self.loader.stream_config(), self.last_path)
        return ckpt

    def make_folder(self, restart: bool) -> None:
        if self.dist.main:
            self.out.mkdir(parents=True, exist_ok=True)
            if restart:
                for p in (self.last_path, self.best_path, self.log_path):
                    p.unlink(missing_ok=True)
        barrier(self.dist)

    def build_model(self, geometry: ScanGeometry, ckpt: dict[str, Any] | None) -> None:
        """Model and optimiser, seeded (every rank builds the same weights), then restored."""
        cfg = self.config
        torch.manual_seed(cfg.seed)
        self.model = build_model(cfg, self.train_data, geometry).to(self.device)
        self.optimizer = torch.optim.AdamW(_param_groups(self.model, cfg.weight_decay), lr=cfg.lr)
        if ckpt is not None:
            self.restore(ckpt)
        self.net = self.model
        if self.dist.enabled:
            from torch.nn.parallel import DistributedDataParallel as DDP

            dense_grads(self.model)
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = DDP(self.model, device_ids=ids)
        if cfg.compile:
            self.net = torch.compile(self.net)  # the step only; validation and checkpoints: model
        self.autocast = amp_context(cfg.amp, self.device)

    def restore(self, ckpt: dict[str, Any]) -> None:
        try:
            self.model.load_state_dict(ckpt["model_state"])
            self.optimizer.load_state_dict(ckpt["optimizer_state"])
        except (RuntimeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"{self.last_path}: does not fit this model ({exc})") from exc
        restore_rng(ckpt, self.dist)
        self.step = int(ckpt["step"])
        self.samples_seen = int(ckpt.get("samples_seen", 0))
        self.elapsed_prev = float(ckpt.get("elapsed_s", 0.0))
        self.best = dict(ckpt.get("best", {}))
        self.metrics = dict(ckpt.get("metrics", {}))

    def open_log(self, inputs: Inputs, ckpt: dict[str, Any] | None, restart: bool) -> None:
        """The log and its start (or resume) record, the checkpoints' fixed entries, and the
        start lines."""
        cfg, dist, b = self.config, self.dist, self.batches
        # rerun cannot append to an .rrd: a resumed run writes its own file next to the first.
        rrd = self.out / ("scalars.rrd" if ckpt is None else f"scalars-from-{self.step}.rrd")
        self.log = RunLog(self.log_path, enabled=dist.main, rerun_path=rrd if cfg.rerun else None)
        commit = git_commit()
        self.common = {
            "model_config": self.model.config.to_dict(), "model_name": cfg.model_name,
            "train_config": cfg.to_dict(), "schema_version": _schema_version(),
            "label_config": asdict(inputs.train.meta), "data": self.split.to_dict(),
            "sample_period_ns": inputs.sample_period_ns, "git_commit": commit,
            "world_size": dist.world, "stream_config": self.loader.stream_config(),
        }  # fmt: skip
        self.header = {
            "train_samples": b.train_samples, "val_samples": len(self.val_data),
            "dropped_train": b.dropped, "dropped_val": self.val_data.dropped,
            "label_set": inputs.label_set, "world_size": dist.world, "device": str(self.device),
            "global_batch": b.global_batch, "steps_per_epoch": b.steps_per_epoch,
            "loader": b.kind, "setup_s": time.perf_counter() - self.t_setup,
        }  # fmt: skip
        if ckpt is None:
            self.log.write("start", config=cfg.to_dict(), data=self.split.to_dict(),
                           git_commit=commit, **self.header)  # fmt: skip
        else:
            self.log.write("resume", step=self.step, **self.header)
        if ckpt is not None:
            self.say(f"resuming at step {self.step} from {self.last_path}")
        elif restart:
            self.say(f"--restart: starting {self.out} over at step 0")
        else:
            self.say(f"no checkpoint in {self.out}: starting at step 0")
        v = self.val_data
        self.say(
            f"{'resume' if ckpt else 'start'}: {b.describe(self.split)}, {len(v)} val "
            f"({len(self.split.val)} shards, {v.dropped} dropped), label set "
            f"{inputs.label_set}, {dist.world} process(es) on {self.device}"
        )

    # ---- checkpoints and validation

    def checkpoint_body(self, rng_per_rank: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        rng = rng_per_rank if rng_per_rank is not None else [rng_state()]
        return {
            **self.common,
            "model_state": self.model.state_dict(),
            "optimizer_state": self.optimizer.state_dict(),
            "metrics": self.metrics,
            "best": self.best,
            "step": self.step,
            "epoch": self.batches.epoch(self.step),
            "samples_seen": self.samples_seen,
            "elapsed_s": self.elapsed,
            "rng": rng[0],
            "rng_per_rank": rng,
        }

    def validate_now(self) -> None:
        """Validate (rank 0), log it, and write ``best.pt`` on a new best IoU."""
        if self.dist.main:
            self.model.eval()
            self.metrics = validate(self.model, self.val_data, alpha=self.config.alpha,
                                    device=self.device, autocast=self.autocast,
                                    max_samples=self.config.val_max_samples)  # fmt: skip
            self.model.train()
            m = self.metrics
            m["step"] = self.step
            m["samples_seen"] = self.samples_seen
            self.log.write("val", **m)
            self.say(
                f"val   step {self.step:>7}  iou {m['iou']:.4f}  mse {m['mse']:.4f}  "
                f"fs {m['fs']:.4f}  fu {m['fu']:.4f}"
            )
            if not self.best or m["iou"] > self.best["iou"]:
                self.best = dict(m)
                save_checkpoint(self.best_path, self.checkpoint_body())
        barrier(self.dist)

    def save_last(self) -> None:
        """Write ``last.pt`` (collectives: every rank takes part; rank 0 writes)."""
        body = self.checkpoint_body(gather_rng_states(self.dist))
        body.update(self.batches.checkpoint_entries())  # e.g. where each rank's stream stands
        if self.dist.main:
            save_checkpoint(self.last_path, body)
        barrier(self.dist)

    # ---- the loop

    def loop(self, on_step: Callable[[int], None] | None = None) -> str:
        """Train up to ``max_steps`` (or a stop); returns why it stopped."""
        cfg = self.config
        budget_s = None if cfg.time_budget_min is None else 60.0 * cfg.time_budget_min
        self.t0 = time.perf_counter()
        self.elapsed = self.elapsed_prev
        stopped = "max_steps" if self.step < cfg.max_steps else "complete"
        window = _Window()
        self.model.train()
        # Signals are caught only around the loop: before it, Ctrl-C simply interrupts the setup.
        with StopSignals() as stop:
            while self.step < cfg.max_steps:
                why = self._stop_reason(stop.signum, budget_s)
                if why is not None:
                    stopped = why
                    break
                lr = learning_rate(cfg, self.step, self.elapsed)
                loss, l_iou, l_mse, grad_norm = self.train_step(lr)
                window.add(loss, l_iou, l_mse, self.batches.global_batch)
                if self.step % cfg.log_every == 0 or self.step == cfg.max_steps:
                    self._log_train(window, lr, grad_norm)
                self.elapsed = self._clock()
                if self.step % cfg.eval_every == 0 and self.step < cfg.max_steps:
                    self.validate_now()
                if self.step % cfg.ckpt_every == 0 and self.step < cfg.max_steps:
                    self.save_last()
                if on_step is not None:
                    on_step(self.step)
        return stopped

    def _clock(self) -> float:
        return self.elapsed_prev + time.perf_counter() - self.t0

    def _stop_reason(self, signum: int, budget_s: float | None) -> str | None:
        # One all-reduce per step carries both the wall time and any rank's stop signal.
        self.elapsed, any_signum = all_max([self._clock(), float(signum)], self.dist, self.device)
        if any_signum:
            return signal.Signals(int(any_signum)).name
        if budget_s is not None and self.elapsed >= budget_s:
            return "time_budget"
        return None

    def train_step(self, lr: float):
        """One optimiser step at learning rate ``lr``; returns (loss, l_iou, l_mse, grad_norm)."""
        cfg, device = self.config, self.device
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        scans, target, odom = self.batches.next(self.step)
        if self.augment is not None:
            turn, flip = self.augment.draw(scans.shape[0], cfg.seed, self.step, self.dist.rank)
            scans, target, odom = self.augment.apply(scans, target, odom, turn, flip)
        scans = scans.to(device, non_blocking=True)
        target = target.to(device, non_blocking=True)
        if odom is not None:
            odom = odom.to(device, non_blocking=True)
        with self.autocast():
            pred = self.net(scans, odom) if odom is not None else self.net(scans)
        weight = None
        if self.weights is not None:  # the in-memory plan's rows of this step (a pure function)
            plan = cast("MemoryBatches", self.batches).plan  # load_inputs refused a stream
            weight = self.weights[plan.rows(self.step)].to(device)  # (b,)
        l_iou, l_mse = vop_loss_terms(pred.float(), target, weight)
        loss = cfg.alpha * l_iou + (1.0 - cfg.alpha) * l_mse  # = vop_loss(); terms are logged
        if cfg.prior_penalty > 0:
            # Computed again (the wrapped net, DDP or compiled, returns only the region); the
            # prior has no weights, so only v_hi carries the gradient.
            with torch.no_grad():
                prior = cast("StaticPriorVOPNet", self.model).prior(scans)  # (b, d) m/s
            loss = loss + cfg.prior_penalty * (pred[..., 1].float() - prior).abs().mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
        else:
            grad_norm = torch.tensor(float("nan"))
        self.optimizer.step()
        self.step += 1
        self.samples_seen += self.batches.global_batch
        return loss, l_iou, l_mse, grad_norm

    def _log_train(self, window: _Window, lr: float, grad_norm) -> None:
        now = time.perf_counter()
        n = max(1, window.n)
        rec = {
            "step": self.step,
            "epoch": self.batches.epoch(self.step),
            "samples_seen": self.samples_seen,
            "loss": float(window.loss) / n,
            "iou": float(window.iou) / n,
            "mse": float(window.mse) / n,
            "lr": lr,
            "grad_norm": float(grad_norm),
            "samples_per_s": window.samples / max(1e-9, now - window.t),
            "elapsed_s": self.elapsed_prev + now - self.t0,
        }
        self.log.write("train", **rec)
        self.say(
            f"train step {self.step:>7}  loss {rec['loss']:.4f}  iou {rec['iou']:.4f}  "
            f"lr {lr:.2e}  {rec['samples_per_s']:.0f} samples/s"
        )
        window.reset(now)

    # ---- the end

    def finish(self, stopped: str) -> TrainResult:
        """Validate and save as ``stopped`` requires, close the loader and the log."""
        self.elapsed = self._clock()
        if stopped in ("SIGINT", "SIGTERM"):
            self.save_last()  # at once: a scheduler's grace period is short, so no validation
            self.say(f"{stopped}: saved {self.last_path} at step {self.step}; run the same "
                     "command to resume")  # fmt: skip
        elif stopped != "complete":
            self.validate_now()
            self.save_last()
        self.batches.close()
        self.log.write("end", step=self.step, stopped=stopped, samples_seen=self.samples_seen,
                       elapsed_s=self.elapsed, best=self.best)  # fmt: skip
        self.log.close()
        best_iou = self.best.get("iou", float("nan"))
        self.say(f"end   step {self.step} ({stopped}); best val iou {best_iou:.4f} -> "
                 f"{self.best_path}")  # fmt: skip
        counts = ("train_samples", "val_samples", "dropped_train", "dropped_val")
        return TrainResult(out=self.out, step=self.step, stopped=stopped,
                           metrics=dict(self.metrics), best=dict(self.best),
                           samples_seen=self.samples_seen,
                           **{k: self.header[k] for k in counts})  # fmt: skip


def train(
    config: TrainConfig,
    split: ShardSplit,
    out: str | Path,
    *,
    restart: bool = False,
    on_step: Callable[[int], None] | None = None,
    verbose: bool = True,
    skip_damaged: bool = False,
    stream: StreamConfig | Loader | None = None,
) -> TrainResult:
    """Train (or resume) a VOP-Net run in ``out``.

    Args:
        config: the resolved, validated :class:`TrainConfig`.
        split: the shard split (see :func:`vopdata.io.select.split_shards`).
        out: the run folder. If it holds ``last.pt``, the run resumes from it (the config,
            apart from :data:`RESUME_IGNORED_FIELDS`, and the shards must match).
        restart: ignore and replace an existing ``last.pt``/``best.pt``/``log.jsonl``.
        on_step: called with the completed step count after every step (tests use it to kill
            a run in the middle).
        verbose: print one progress line per log record (rank 0).
        skip_damaged: train on the readable part of damaged shards instead of refusing them.
        stream: a :class:`~vopdata.train.stream.StreamConfig` to stream the training shards
            (bounded memory), or a loader from :func:`~vopdata.train.batches.choose_loader`;
            None: the in-memory loader.

    Returns:
        A :class:`TrainResult`.

    Raises:
        ConfigError / DatasetError / CheckpointError: bad settings, data or checkpoint.
    """
    from vopdata.io.outputs import check_output

    out = check_output(out, flag="--out", kind="folder")  # checked now, created later
    dist_info = Distributed.from_env()
    device = resolve_device(config.device, dist_info.local_rank)
    torch.set_num_threads(config.num_threads or max(1, (os.cpu_count() or 1) // dist_info.world))
    created_group = init_distributed(dist_info, device)
    try:
        run = Run.start(config, split, out, dist=dist_info, device=device,
                        loader=loader_for(stream), restart=restart, verbose=verbose,
                        skip_damaged=skip_damaged)  # fmt: skip
        return run.finish(run.loop(on_step))
    finally:
        if created_group:
            import torch.distributed as dist

            dist.destroy_process_group()
