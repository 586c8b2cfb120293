"""What ``vopdata viz`` shows: one selected episode, its labels, and a model's predictions.

The episode is cut from :func:`vopdata.io.load_samples` output, loaded with the model's own
history length ``T``, so the predictions come from exactly the ``scans[history]`` frames the
model sees in training and evaluation (the first frame repeats at an episode's start).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vopdata.errors import CheckpointError, DamagedDataError, DatasetError
from vopdata.records import LabelMeta, ScanGeometry, ShardDamage
from vopdata.schema import ROBOT_X, ROBOT_Y, ROBOT_YAW, clear_unseen

if TYPE_CHECKING:  # torch is imported only where a model runs
    from vopdata.models.runtime import Predictor

__all__ = ["Episode", "describe", "load_episode", "with_predictions"]


@dataclass(frozen=True)
class Episode:
    """The ``n`` selected samples of one (shard, env, episode), in time order.

    Attributes:
        shard_path: the shard they come from.
        env, episode: the selection.
        time_ns: (n,) log time (sim or bag time).
        step: (n,) step within the episode.
        scans: (n, N) float32 current scans.
        history_scans: (n, T, N) the frames a model with history T sees (T = ``history``).
        odom: (n, T, 3) world poses of those frames (for ego-motion models).
        robot: (n, ROBOT_FIELDS); command: (n, 3); goal: (n, 2).
        obstacles: (n, M, OBSTACLE_FIELDS) or None (data without obstacle states).
        geometry: the scan layout.
        footprints: (n, M, K, 2) world-frame vertices of the POLYGON rows, or None.
        labels: (n, d, 2) ground truth of ``label_meta``, or None (no labels).
        label_meta: the label set shown.
        pred: (n, d', 2) predictions, or None without a model.
        pred_v_max: the model's v_max.
        notes: human-readable remarks on choices made (label set picked, metrics skipped).
        scan_valid: (n, N) bool field-of-view mask of ``scans``, or None (360 degrees).
        sample_period_ns: the data's sample period (:class:`~vopdata.records.SampleArrays`).
    """

    shard_path: str
    env: int
    episode: int
    time_ns: np.ndarray
    step: np.ndarray
    scans: np.ndarray
    history_scans: np.ndarray
    odom: np.ndarray
    robot: np.ndarray
    command: np.ndarray
    goal: np.ndarray
    obstacles: np.ndarray | None
    geometry: ScanGeometry
    labels: np.ndarray | None = None
    label_meta: LabelMeta | None = None
    pred: np.ndarray | None = None
    pred_v_max: float | None = None
    notes: tuple[str, ...] = ()
    scan_valid: np.ndarray | None = None
    sample_period_ns: int | None = None
    footprints: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.time_ns.shape[0])

    @property
    def v_max(self) -> float:
        """The speed bound of the velocity-space view."""
        if self.label_meta is not None:
            return float(self.label_meta.v_max)
        return float(self.pred_v_max or 4.5)

    @property
    def robot_radius(self) -> float:
        """r_A of the label set (or the labelling default), for the robot disk and VOs."""
        from vopdata.labels import LabelConfig

        return float(
            self.label_meta.robot_radius if self.label_meta else LabelConfig().robot_radius
        )

    @property
    def horizon(self) -> float:
        """tau of the label set (or the labelling default), for the VO outlines."""
        from vopdata.labels import LabelConfig

        return float(self.label_meta.horizon if self.label_meta else LabelConfig().horizon)

    @property
    def metrics_ok(self) -> bool:
        """Ground truth and prediction both present with the same number of directions."""
        return (
            self.labels is not None
            and self.pred is not None
            and self.labels.shape[1] == self.pred.shape[1]
        )


def _pick_label_set(
    arr, wanted: str | None, predictor: Predictor | None
) -> tuple[str | None, list]:
    notes: list[str] = []
    ids = sorted(arr.label_meta)
    if wanted is not None:
        if wanted not in ids:
            raise DatasetError(
                f"--label-set {wanted!r}: not in the data (present: {', '.join(ids) or 'none'})"
            )
        return wanted, notes
    if not ids:
        return None, notes
    if predictor is not None:
        if predictor.label_set in ids:
            return predictor.label_set, notes
        same_d = [k for k in ids if arr.label_meta[k].directions == predictor.directions]
        if same_d:
            ids = same_d
    if len(ids) > 1:
        notes.append(f"several label sets; showing {ids[0]} (choose with --label-set)")
    return ids[0], notes


def load_episode(
    path: str | os.PathLike[str],
    *,
    env: int | None = None,
    episode: int | None = None,
    steps: tuple[int | None, int | None] = (None, None),
    history: int = 1,
    label_set: str | None = None,
    predictor: Predictor | None = None,
    skip_damaged: bool = False,
) -> Episode:
    """Select one episode of a shard or dataset folder.

    Shards are tried in order; the first one holding env ``env`` (default: its first env)
    with episode ``episode`` (default: that env's first episode) is used, so a dataset's other
    shards are never decoded.

    Args:
        path: a shard file or dataset folder.
        env: env index within the shard.
        episode: episode id within the shard.
        steps: ``(A, B)``: keep steps ``A <= step < B`` (either may be None).
        history: T of the model (``history_scans`` then has T frames).
        label_set: label-set id to show (default: see :func:`_pick_label_set`).
        predictor: the model, used to pick a matching label set.
        skip_damaged: use the readable part of damaged shards instead of refusing them.

    Raises:
        DatasetError: no shards, or no sample matches the selection.
    """
    from vopdata.io import load_samples
    from vopdata.io.select import expand_paths

    shards = expand_paths([path], what="DATA")
    seen: list[str] = []
    skipped: list[ShardDamage] = []
    for shard in shards:
        try:
            arr = load_samples(shard, history=history, skip_damaged=skip_damaged)
        except DamagedDataError:
            if not skip_damaged:
                raise
            seen.append(f"{Path(shard).name}: damaged, nothing readable")
            continue
        skipped.extend(arr.damage)
        envs = np.unique(arr.env)
        k = int(arr.env[0]) if env is None and len(arr) else env
        if k is None or k not in envs:
            seen.append(f"{Path(shard).name}: envs {_ranges(envs)}")
            continue
        in_env = arr.env == k
        eps = np.unique(arr.episode[in_env])
        e = int(arr.episode[np.flatnonzero(in_env)[0]]) if episode is None else episode
        if e not in eps:
            seen.append(f"{Path(shard).name}: env {k} has episodes {_ranges(eps)}")
            continue
        rows = np.flatnonzero(in_env & (arr.episode == e))
        rows = rows[np.argsort(arr.time_ns[rows], kind="stable")]
        a, b = steps
        keep = np.ones(len(rows), bool)
        if a is not None:
            keep &= arr.step[rows] >= a
        if b is not None:
            keep &= arr.step[rows] < b
        if not keep.any():
            st = arr.step[rows]
            raise DatasetError(
                f"--steps {'' if a is None else a}:{'' if b is None else b}: episode {e} of env "
                f"{k} in {Path(shard).name} has steps {int(st.min())}..{int(st.max())}"
            )
        rows = rows[keep]
        ep = _episode_from(arr, rows, str(shard), k, e, label_set, predictor)
        if skipped:
            from vopdata.io.reader import damage_summary

            ep = replace(ep, notes=(*ep.notes, damage_summary(skipped)))
        return ep
    want = f"env {env}" if env is not None else "the first env"
    want += f", episode {episode}" if episode is not None else ""
    raise DatasetError(f"{path}: no samples for {want} ({'; '.join(seen[:3])})")


def _ranges(values: np.ndarray) -> str:
    v = [int(x) for x in values]
    if not v:
        return "none"
    if v == list(range(v[0], v[-1] + 1)) and len(v) > 2:
        return f"{v[0]}..{v[-1]}"
    return ", ".join(map(str, v[:8])) + (", ..." if len(v) > 8 else "")


def _episode_from(arr, rows, shard, env, episode, label_set, predictor) -> Episode:
    chosen, notes = _pick_label_set(arr, label_set, predictor)
    labels = meta = None
    if chosen is not None:
        labels = np.asarray(arr.labels[chosen][rows], np.float32)  # (n, d, 2)
        meta = arr.label_meta[chosen]
        if np.isnan(labels).all():
            labels, meta = None, None
            notes.append(f"label set {chosen} has no labels for this episode")
    hist = arr.history[rows]  # (n, T) row indices, oldest first
    robot = np.asarray(arr.robot[rows], np.float32)
    return Episode(
        shard_path=shard,
        env=int(env),
        episode=int(episode),
        time_ns=np.asarray(arr.time_ns[rows], np.int64),
        step=np.asarray(arr.step[rows], np.int64),
        scans=np.asarray(arr.scans[rows], np.float32),
        history_scans=np.asarray(arr.scans[hist], np.float32),  # (n, T, N)
        odom=np.asarray(arr.robot[hist][..., [ROBOT_X, ROBOT_Y, ROBOT_YAW]], np.float32),
        robot=robot,
        command=np.asarray(arr.command[rows], np.float32),
        goal=np.asarray(arr.goal[rows], np.float32),
        obstacles=None if arr.obstacles is None else np.asarray(arr.obstacles[rows], np.float32),
        geometry=arr.geometry,
        labels=labels,
        label_meta=meta,
        notes=tuple(notes),
        scan_valid=None if arr.scan_valid is None else np.asarray(arr.scan_valid[rows]),
        sample_period_ns=arr.sample_period_ns,
        footprints=None if arr.footprints is None else np.asarray(arr.footprints[rows], np.float32),
    )


def with_predictions(ep: Episode, predictor: Predictor) -> Episode:
    """Run the model on the episode's histories; returns a copy with ``pred`` set.

    Raises:
        CheckpointError: the model's T or N does not fit the data.
    """
    if ep.history_scans.shape[1] != predictor.history:
        raise CheckpointError(
            f"{predictor.path}: model wants T={predictor.history} frames, episode was loaded "
            f"with T={ep.history_scans.shape[1]}"
        )
    predictor.require_beams(ep.scans.shape[1], "the data")
    pred = predictor.predict(ep.history_scans, ep.odom if predictor.ego_motion else None)
    pred = clear_unseen(pred, ep.scan_valid)  # outside the field of view is never safe
    notes = list(ep.notes)
    if warning := predictor.period_warning(ep.sample_period_ns, "the data"):
        notes.append(f"WARNING: {warning}")
    if ep.labels is not None and ep.labels.shape[1] != pred.shape[1]:
        notes.append(
            f"model has d={pred.shape[1]} directions, labels d={ep.labels.shape[1]}; "
            "metrics skipped"
        )
    return replace(ep, pred=pred, pred_v_max=predictor.v_max, notes=tuple(notes))


def describe(ep: Episode) -> dict[str, Any]:
    """A JSON-ready summary, used as the recording's name and in the CLI output."""
    return {
        "shard": Path(ep.shard_path).name,
        "env": ep.env,
        "episode": ep.episode,
        "steps": [int(ep.step.min()), int(ep.step.max())] if len(ep) else [],
        "samples": len(ep),
        "label_set": ep.label_meta.config_id if ep.label_meta else None,
        "prediction": ep.pred is not None,
    }
