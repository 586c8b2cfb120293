"""Visualise an episode in rerun: predictions against ground truth, plus stills and video.

>>> from vopdata.viz import VizConfig, visualize
>>> result = visualize(VizConfig(path="data/test", out="ep.rrd", ckpt="runs/best.pt"))  # doctest: +SKIP

Modules: :mod:`~vopdata.viz.episode` (selection and predictions), :mod:`~vopdata.viz.geometry`
(what to draw, pure numpy), :mod:`~vopdata.viz.record` (the recording and its blueprint),
:mod:`~vopdata.viz.stills` (OpenCV PNG / MP4), :mod:`~vopdata.viz.rerun_adapter` (reading
recordings back), :mod:`~vopdata.viz.cli` (``vopdata viz``). rerun, OpenCV and torch are
imported only when used.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vopdata.errors import CheckpointError, ConfigError, DatasetError

__all__ = ["VIEWERS", "VizConfig", "VizResult", "parse_steps", "parse_step_list", "visualize"]

VIEWERS = ("none", "spawn", "serve")


def parse_steps(text: str | None) -> tuple[int | None, int | None]:
    """``"A:B"`` -> ``(A, B)``: steps ``A <= step < B``; either side may be empty.

    Raises:
        ConfigError: malformed text or ``A >= B`` (the message names ``--steps``).
    """
    if text is None:
        return (None, None)
    parts = str(text).split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a, b = (int(p) if p.strip() else None for p in parts)
    except ValueError:
        raise ConfigError(
            f"--steps: expected A:B with integer steps, either may be empty (e.g. 100:300, :50), "
            f"got {text!r}"
        ) from None
    if a is not None and b is not None and a >= b:
        raise ConfigError(f"--steps: A must be < B (steps A <= step < B), got {text!r}")
    if a is not None and a < 0 or b is not None and b < 0:
        raise ConfigError(f"--steps: steps are >= 0, got {text!r}")
    return (a, b)


def parse_step_list(text: str | None) -> tuple[int, ...] | None:
    """``"0,50,100"`` -> ``(0, 50, 100)``; None stays None (the default steps)."""
    if text is None:
        return None
    try:
        steps = tuple(int(p) for p in str(text).split(",") if p.strip())
    except ValueError:
        raise ConfigError(f"--png-steps: expected comma-separated steps, got {text!r}") from None
    if not steps:
        raise ConfigError(f"--png-steps: expected at least one step, got {text!r}")
    return steps


@dataclass(frozen=True)
class VizConfig:
    """Everything ``vopdata viz`` does, validated on construction (before any file is written).

    Attributes:
        path: a shard (.mcap) or dataset folder.
        out: the recording to write (``.rrd``).
        ckpt: a training checkpoint or an exported model (TorchScript / ``.pt2``), or None for
            ground truth only.
        env: env index within the shard (default: the first).
        episode: episode id within the shard (default: the env's first).
        steps: ``(A, B)``, keep steps ``A <= step < B``; None sides are open.
        label_set: label-set id to show (default: the model's, else the only one).
        vo: draw each obstacle's VO outline in velocity space.
        png_dir: write PNG stills here.
        png_steps: the steps to draw (default: first, middle and last).
        mp4: write an MP4 of the selection here.
        fps: video frame rate (default: real time from the sample spacing, at most 60).
        viewer: ``"none"``, ``"spawn"`` (open a native viewer on the file) or ``"serve"``
            (serve the file to a web viewer; blocks until interrupted).
        skip_damaged: use the readable part of damaged shards instead of refusing them.
    """

    path: str
    out: str
    ckpt: str | None = None
    env: int | None = None
    episode: int | None = None
    steps: tuple[int | None, int | None] = (None, None)
    label_set: str | None = None
    vo: bool = False
    png_dir: str | None = None
    png_steps: tuple[int, ...] | None = None
    mp4: str | None = None
    fps: float | None = None
    viewer: str = "none"
    skip_damaged: bool = False

    def __post_init__(self) -> None:
        if not Path(self.path).exists():
            raise DatasetError(
                f"{self.path}: no such file or folder; pass a shard (.mcap) or a dataset folder"
            )
        if self.ckpt is not None and not Path(self.ckpt).is_file():
            raise CheckpointError(f"{self.ckpt}: no such checkpoint or exported model (--ckpt)")
        if Path(self.out).suffix != ".rrd":
            raise ConfigError(f"--out: the recording must be an .rrd file, got {self.out!r}")
        if self.mp4 is not None and Path(self.mp4).suffix != ".mp4":
            raise ConfigError(f"--mp4: the video must be an .mp4 file, got {self.mp4!r}")
        for name in ("env", "episode"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
                raise ConfigError(f"--{name}: must be an integer >= 0, got {v!r}")
        steps = tuple(self.steps)
        if len(steps) != 2:
            raise ConfigError(f"--steps: expected (A, B), got {self.steps!r}")
        object.__setattr__(self, "steps", steps)
        if self.fps is not None and not (math.isfinite(self.fps) and 0 < self.fps <= 240):
            raise ConfigError(f"--fps: must be in (0, 240], got {self.fps!r}")
        if self.viewer not in VIEWERS:
            raise ConfigError(f"viewer: must be one of {VIEWERS}, got {self.viewer!r}")


@dataclass(frozen=True)
class VizResult:
    """What :func:`visualize` produced (paths, sizes, timings in seconds, remarks)."""

    episode: dict[str, Any]
    recording: Path
    recording_bytes: int
    record_seconds: float
    predict_seconds: float = 0.0
    pngs: tuple[Path, ...] = ()
    mp4: Path | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)


def _need(module: str, extra: str = "viz") -> None:
    import importlib

    try:
        importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise ConfigError(
            f"vopdata viz needs {module!r} (pip install 'vopdata[{extra}]'): {exc}"
        ) from exc


def visualize(config: VizConfig) -> VizResult:
    """Select the episode, predict (if a model is given), write the recording, stills, video.

    Raises:
        DatasetError: the data or the selection is empty.
        CheckpointError: the model file is unusable or does not fit the data.
        ConfigError: a bad argument (named in the message).
    """
    from vopdata.models.runtime import load_predictor
    from vopdata.viz.episode import describe, load_episode, with_predictions

    _need("rerun")
    from vopdata.io.outputs import check_output

    # Every output is checked before the (slow) prediction and drawing.
    check_output(config.out, flag="--out")
    if config.png_dir is not None:
        check_output(config.png_dir, flag="--png", kind="folder")
    if config.mp4 is not None:
        check_output(config.mp4, flag="--mp4")
    if config.png_dir is not None or config.mp4 is not None:
        _need("cv2")
    predictor = None
    if config.ckpt is not None:
        _need("torch", "train")
        predictor = load_predictor(config.ckpt)
    ep = load_episode(
        config.path,
        env=config.env,
        episode=config.episode,
        steps=config.steps,
        history=predictor.history if predictor else 1,
        label_set=config.label_set,
        predictor=predictor,
        skip_damaged=config.skip_damaged,
    )
    if config.png_steps is not None:  # checked before anything is written
        missing = sorted(set(config.png_steps) - {int(s) for s in ep.step})
        if missing:
            raise ConfigError(
                f"--png-steps: steps {', '.join(map(str, missing))} not in the selection "
                f"(steps {int(ep.step.min())}..{int(ep.step.max())})"
            )
    t_pred = 0.0
    if predictor is not None:
        t0 = time.perf_counter()
        ep = with_predictions(ep, predictor)
        t_pred = time.perf_counter() - t0
    from vopdata.viz.record import record_episode

    rec = record_episode(ep, config.out, vo=config.vo)
    pngs: tuple[Path, ...] = ()
    mp4 = None
    if config.png_dir is not None or config.mp4 is not None:
        from vopdata.viz.stills import StillConfig, write_mp4, write_pngs

        still = StillConfig(vo=config.vo)
        if config.png_dir is not None:
            pngs = tuple(write_pngs(ep, config.png_dir, config.png_steps, still))
        if config.mp4 is not None:
            mp4 = write_mp4(ep, config.mp4, fps=config.fps, config=still)
    notes = list(ep.notes)
    if ep.labels is None:
        notes.append("no labels for this selection: showing the prediction alone"
                     if ep.pred is not None else "no labels and no model: world view only")  # fmt: skip
    if ep.obstacles is None:
        notes.append("no obstacle states (real bag?): obstacle layer skipped")
    return VizResult(
        episode=describe(ep),
        recording=rec.path,
        recording_bytes=rec.bytes,
        record_seconds=rec.seconds,
        predict_seconds=t_pred,
        pngs=pngs,
        mp4=mp4,
        notes=tuple(notes),
    )
