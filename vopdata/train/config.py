"""The training stage's one frozen config, and how it is resolved from a file and flags.

Resolution order (later wins): the defaults below < ``--config FILE`` (YAML or JSON, keys are
the field names; a ``train:`` section is used when present) < command-line flags. The resolved
config is validated before any side effect and stored in every checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vopdata.errors import ConfigError

__all__ = [
    "TrainConfig",
    "StreamConfig",
    "load_config_file",
    "resolve_config",
    "RESUME_IGNORED_FIELDS",
    "STREAM_ABOVE_BYTES",
]

# Fields a resumed run may change without invalidating the checkpoint it resumes from: they
# only decide how often and where it runs, never what a step computes. (The time budget is
# not among them: the cosine schedule follows it.)
RESUME_IGNORED_FIELDS = frozenset(
    {"log_every", "eval_every", "ckpt_every", "device", "num_threads", "rerun"}
)


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides what a training run computes.

    Attributes:
        history: T, frames per sample (current + T-1 previous). 1 gives baseline 1.
        history_stride: K, samples between those frames (1: consecutive, the paper's). The
            loaders read ``span`` consecutive samples and the model takes every K-th.
        label_set: label-set id to train on; None picks the only one present.
        ego_motion: feed odometry so the model warps previous scans into the current frame.
        model_name: which network to build, a name of ``vopdata.models.MODELS`` (``vopnet``,
            the paper's, or ``vopnet-static``, the static-world prior plus a learned correction).
        model: extra keyword arguments of ``vopdata.models.vopnet`` (e.g. ``{"width": 0.5}``, a channel multiplier);
            beams, history, directions, v_max and range_max always come from the data.
        augment: exact symmetry augmentations of every training batch, names of
            :data:`vopdata.train.augment.AUGMENTS` (``rotate``, ``mirror``); empty: none.
        compile: run the training step through ``torch.compile`` (inductor; same numbers to
            float tolerance, faster on CPU: see ``bench/bench_model_step.py --compare``).
        val_fraction: share of the shards held out for validation when no ``--val`` is given.
        fraction: share of the training shards trained on (seeded), the paper's 50%d study.
        batch_size: global batch size; each of W DDP processes takes batch_size / W.
        max_steps: optimiser steps of the whole run; the cosine schedule ends there.
        lr: peak learning rate of AdamW, reached after ``warmup_steps``.
        min_lr_ratio: the cosine decays to ``lr * min_lr_ratio``.
        warmup_steps: linear warm-up steps from ~0 to ``lr``.
        weight_decay: AdamW decoupled weight decay, on weight matrices/kernels only.
        grad_clip: max global gradient norm (<= 0 disables clipping).
        alpha: loss weight, L = alpha * L_IoU + (1 - alpha) * L_MSE (paper: 0.2).
        moving_weight: loss weight of a sample whose nearest obstacle moves, against 1 for
            the others (1: the paper's unweighted loss). Needs obstacle states and the
            in-memory loader.
        prior_penalty: ``vopnet-static`` only: adds ``prior_penalty * mean |v_hi - prior|``
            (m/s) to the loss, so the correction stays quiet unless it pays (0: none).
        amp: "auto" (bf16 autocast on a CUDA device that supports it, fp32 elsewhere),
            "bf16" (require it) or "off".
        seed: seeds the shard split, the shard fraction, weight init and the batch order.
        time_budget_min: stop after this many minutes of training (summed over resumes); the
            cosine then follows time, ``progress = max(step / max_steps, elapsed / budget)``.
        eval_every: validate (and maybe write best.pt) every this many steps, and at the end.
        ckpt_every: write last.pt every this many steps, and at the end.
        log_every: write a training record to log.jsonl every this many steps.
        val_max_samples: validate on at most this many evenly spaced val samples (None: all).
        device: "auto" (CUDA if available), "cpu", "cuda" or "cuda:K".
        num_threads: torch CPU threads per process (None: cores / processes).
        rerun: also log the scalars to ``RUN/scalars.rrd`` with rerun-sdk (a resumed run
            writes ``RUN/scalars-from-STEP.rrd``).
    """

    history: int = 5
    history_stride: int = 1
    label_set: str | None = None
    ego_motion: bool = False
    model: Mapping[str, Any] = field(default_factory=dict)
    model_name: str = "vopnet"
    augment: tuple[str, ...] = ()
    compile: bool = False
    val_fraction: float = 0.1
    fraction: float = 1.0
    batch_size: int = 256
    max_steps: int = 2000
    lr: float = 2e-3
    min_lr_ratio: float = 0.02
    warmup_steps: int = 100
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    alpha: float = 0.2
    moving_weight: float = 1.0
    prior_penalty: float = 0.0
    amp: str = "auto"
    seed: int = 0
    time_budget_min: float | None = None
    eval_every: int = 250
    ckpt_every: int = 250
    log_every: int = 25
    val_max_samples: int | None = 20000
    device: str = "auto"
    num_threads: int | None = None
    rerun: bool = False

    def __post_init__(self) -> None:
        # Store the model kwargs as a plain dict so the config round-trips through JSON.
        object.__setattr__(self, "model", dict(self.model))
        from vopdata.train.augment import parse_augment

        object.__setattr__(self, "augment", parse_augment(self.augment))
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first invalid field."""

        def need(ok: bool, name: str, what: str) -> None:
            if not ok:
                raise ConfigError(f"train config: {name}={getattr(self, name)!r} {what}")

        need(isinstance(self.history, int) and 1 <= self.history <= 64, "history", "must be 1..64")
        need(_pos_int(self.history_stride) and self.history_stride <= 16, "history_stride",
             "must be an int in 1..16")  # fmt: skip
        need(self.label_set is None or isinstance(self.label_set, str), "label_set", "must be str")
        need(isinstance(self.model, dict), "model", "must be a mapping of vopnet kwargs")
        from dataclasses import fields as _fields

        from vopdata.models import MODELS

        need(self.model_name in MODELS, "model_name", f"is not one of {', '.join(MODELS)}")
        spec = MODELS[self.model_name]
        known = {f.name for f in _fields(spec.config_cls)} - set(spec.label_fields)
        unknown = sorted(set(self.model) - known) if isinstance(self.model, dict) else []
        need(not unknown, "model", f"unknown vopnet arguments {', '.join(unknown)}; known: "
             f"{', '.join(sorted(known))}")  # fmt: skip
        for key in ("beams", "history", "history_stride", "directions", "v_max", "range_max",
                    "ego_motion"):  # fmt: skip
            need(key not in self.model, "model", f"must not set {key!r}: it comes from the data")
        need(isinstance(self.compile, bool), "compile", "must be true or false")
        need(0.0 < self.val_fraction < 1.0, "val_fraction", "must be in (0, 1)")
        need(0.0 < self.fraction <= 1.0, "fraction", "must be in (0, 1]")
        need(_pos_int(self.batch_size), "batch_size", "must be a positive int")
        need(_pos_int(self.max_steps), "max_steps", "must be a positive int")
        need(_finite(self.lr) and self.lr > 0.0, "lr", "must be > 0")
        need(_finite(self.min_lr_ratio) and 0 <= self.min_lr_ratio <= 1, "min_lr_ratio", "in [0,1]")
        need(isinstance(self.warmup_steps, int) and self.warmup_steps >= 0, "warmup_steps", ">= 0")
        need(_finite(self.weight_decay) and self.weight_decay >= 0, "weight_decay", "must be >= 0")
        need(_finite(self.grad_clip), "grad_clip", "must be a finite number (<= 0 disables)")
        need(_finite(self.alpha) and 0.0 <= self.alpha <= 1.0, "alpha", "must be in [0, 1]")
        need(_finite(self.moving_weight) and self.moving_weight > 0, "moving_weight", "must be > 0")
        need(_finite(self.prior_penalty) and self.prior_penalty >= 0, "prior_penalty",
             "must be >= 0")  # fmt: skip
        need(self.prior_penalty == 0 or self.model_name == "vopnet-static", "prior_penalty",
             "needs model_name 'vopnet-static' (the only model with a prior)")  # fmt: skip
        need(self.amp in ("auto", "bf16", "off"), "amp", "must be 'auto', 'bf16' or 'off'")
        need(isinstance(self.seed, int) and self.seed >= 0, "seed", "must be an int >= 0")
        need(
            self.time_budget_min is None
            or (_finite(self.time_budget_min) and self.time_budget_min > 0),
            "time_budget_min",
            "must be > 0 minutes",
        )
        for name in ("eval_every", "ckpt_every", "log_every"):
            need(_pos_int(getattr(self, name)), name, "must be a positive int")
        need(
            self.val_max_samples is None or _pos_int(self.val_max_samples),
            "val_max_samples",
            "must be a positive int or null",
        )
        need(
            self.device in ("auto", "cpu", "cuda") or str(self.device).startswith("cuda:"),
            "device",
            "must be 'auto', 'cpu', 'cuda' or 'cuda:K'",
        )
        need(self.num_threads is None or _pos_int(self.num_threads), "num_threads", "must be >= 1")

    @property
    def span(self) -> int:
        """Consecutive samples the loaders read per history: ``(T - 1) * K + 1``."""
        return (self.history - 1) * self.history_stride + 1

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (stored in checkpoints and the log)."""
        d = dataclasses.asdict(self)
        d["model"] = dict(self.model)
        d["augment"] = list(self.augment)
        return d

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], source: str = "train config") -> TrainConfig:
        """Build from a mapping, refusing unknown keys by name."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(
                f"{source}: unknown key {unknown[0]!r}; known keys: {', '.join(sorted(names))}"
            )
        try:
            return cls(**dict(values))
        except TypeError as exc:  # pragma: no cover - defensive: wrong arity cannot happen
            raise ConfigError(f"{source}: {exc}") from exc

    def replace(self, **changes: Any) -> TrainConfig:
        return dataclasses.replace(self, **changes)


# Above this many bytes of training shards `vopdata train` streams by itself. Decoded samples
# take about 2.3x their on-disk size (issue 17's figures: 1,893 B on disk, about 4.3 KB
# decoded, per sample; not measured by a bench here), so 8 GB of shards is ~20 GB in memory.
STREAM_ABOVE_BYTES = 8_000_000_000


@dataclass(frozen=True)
class StreamConfig:
    """How the streaming loader (:mod:`vopdata.train.stream`) reads (all of it decides the batch order, so resumes check it).

    Attributes:
        shuffle_buffer: samples each loader worker holds to draw batches from (>= 0).
        workers: DataLoader worker processes per rank (0: read in the training process).
        prefetch: batches each worker prepares ahead (DataLoader ``prefetch_factor``).
    """

    shuffle_buffer: int = 8192
    workers: int = 2
    prefetch: int = 2

    def __post_init__(self) -> None:
        flags = {"shuffle_buffer": "--shuffle-buffer", "workers": "--loader-workers"}

        def need(ok: bool, name: str, what: str) -> None:
            if not ok:
                flag = f" ({flags[name]})" if name in flags else ""
                raise ConfigError(f"stream config: {name}={getattr(self, name)!r}{flag} {what}")

        def is_int(v) -> bool:
            return isinstance(v, int) and not isinstance(v, bool)

        need(
            is_int(self.shuffle_buffer) and self.shuffle_buffer >= 0,
            "shuffle_buffer",
            "must be >= 0",
        )
        need(is_int(self.workers) and 0 <= self.workers <= 64, "workers", "must be 0..64")
        need(is_int(self.prefetch) and self.prefetch >= 1, "prefetch", "must be >= 1")

    @property
    def slots_per_rank(self) -> int:
        return max(1, self.workers)

    def to_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], source: str = "stream config") -> StreamConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(f"{source}: unknown key {unknown[0]!r}; known: {sorted(names)}")
        return cls(**dict(values))


def _pos_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Read a YAML or JSON config file; a top-level ``train:`` section is used when present.

    Raises:
        ConfigError: unreadable file, or not a mapping.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"--config {path}: cannot read ({exc.strerror})") from exc
    try:
        if path.suffix.lower() == ".json":
            values = json.loads(text)
        else:
            import yaml

            values = yaml.safe_load(text)
    except Exception as exc:  # yaml.YAMLError / json.JSONDecodeError
        raise ConfigError(f"--config {path}: not valid YAML/JSON ({exc})") from exc
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise ConfigError(f"--config {path}: must hold a mapping of train config keys")
    if "train" in values and isinstance(values["train"], dict):
        values = values["train"]
    return values


def resolve_config(
    file: str | Path | None = None, *, model_kwargs: dict[str, Any] | None = None, **overrides: Any
) -> TrainConfig:
    """Defaults < config file < overrides (overrides whose value is None are ignored).

    ``model_kwargs`` (None values ignored) are merged into the file's ``model`` mapping, key by
    key, so a flag such as ``--temporal-gain`` keeps the file's other model keys.
    """
    values: dict[str, Any] = {}
    source = "train config"
    if file is not None:
        values.update(load_config_file(file))
        source = f"--config {file}"
    values.update({k: v for k, v in overrides.items() if v is not None})
    extra = {k: v for k, v in (model_kwargs or {}).items() if v is not None}
    if extra:
        base = values.get("model") or {}
        values["model"] = {**base, **extra} if isinstance(base, dict) else base
    return TrainConfig.from_dict(values, source=source)
