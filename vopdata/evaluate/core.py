"""Evaluation of a checkpoint (or a baseline) against labelled shards, with breakdowns.

Metrics are those of :mod:`vopdata.labels.metrics`: mean per-direction interval IoU, MSE
(m/s)^2, false-safe FS and false-unsafe FU. Each is reported overall and broken down

* ``by_scenario``: by the sample's scenario name;
* ``by_level``: by curriculum level (keys "0".."9");
* ``by_distance``: by the clearance to the nearest obstacle, i.e. the distance from the robot
  centre to the obstacle's true surface (circle, box, wall or polygon) minus the label's robot
  radius, in bins :data:`DISTANCE_BINS` (m); "none" when the sample has no obstacle;
* ``by_dominant``: "moving" or "static", whether the *dominant* obstacle, defined here as the
  nearest one by that clearance, moves faster than :data:`MOVING_SPEED` m/s.

An obstacle is an *object* (``OBS_OBJECT``, schema 1.3.0): a mesh's convex pieces count as
one obstacle, at the distance to the nearest of them (:func:`vopdata.kinds.object_clearance`).
The nearest distance is the same as over the pieces; what is per object is which row stands for
the dominant obstacle (the object's first row, moving with all its pieces).

A breakdown group holds ``samples`` plus the four metrics, computed on the group's samples
(FS/FU as ratios of sums within the group, not means of per-sample ratios).
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from vopdata.errors import CheckpointError, ConfigError, DatasetError
from vopdata.evaluate.baselines import cluster_track_labels, static_world_labels
from vopdata.io import load_samples
from vopdata.io.select import choose_label_set, expand_paths, labelled_rows, shard_groups
from vopdata.kinds import object_clearance
from vopdata.labels.metrics import region_metrics
from vopdata.records import LabelMeta, SampleArrays
from vopdata.schema import (
    OBS_VX,
    OBS_VY,
    ROBOT_X,
    ROBOT_Y,
    clear_unseen,
)

__all__ = [
    "DISTANCE_BINS",
    "MOVING_SPEED",
    "BASELINES",
    "sample_context",
    "evaluate_predictions",
    "evaluate",
    "format_report",
]

# Upper edges (m) of the clearance bins; the last bin is ">= 4m".
DISTANCE_BINS: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
# An obstacle slower than this (m/s) counts as static: halted cylinders, posts, boxes, walls.
MOVING_SPEED = 0.05
BASELINES = ("static", "cluster")


# --------------------------------------------------------------------------- sample context


def sample_context(
    arr: SampleArrays, rows: np.ndarray, robot_radius: float, crowd_radius: float = 3.0
) -> dict[str, np.ndarray]:
    """Per-sample facts the breakdowns group by.

    Returns:
        ``clearance`` (n,) float64 m to the nearest obstacle surface minus ``robot_radius``
        (NaN: no obstacle, or no obstacle states), ``dominant_moving`` (n,) bool (False
        where there is no obstacle), ``has_obstacles`` (n,) bool, ``speed`` (n,) float64 m/s
        of the nearest obstacle (NaN without one) and ``crowd`` (n,) int64: the moving
        obstacles whose surface is within ``crowd_radius`` m of the robot's centre.
    """
    n = len(rows)
    if arr.obstacles is None:
        nan = np.full(n, np.nan)
        return {
            "clearance": nan,
            "dominant_moving": np.zeros(n, bool),
            "has_obstacles": np.zeros(n, bool),
            "speed": nan,
            "crowd": np.zeros(n, np.int64),
        }
    ob = arr.obstacles[rows]  # (n, M, F)
    robot = arr.robot[rows]  # (n, 6)
    fp = None if arr.footprints is None else arr.footprints[rows]  # POLYGON rows' vertices
    # Per object (schema 1.3.0): a mesh is one obstacle, its distance on its first row.
    dist = object_clearance(robot[:, [ROBOT_X, ROBOT_Y]], ob, fp)  # (n, M)
    has = ~np.all(np.isnan(dist), axis=1)
    safe = np.where(np.isnan(dist), np.inf, dist)
    nearest = np.argmin(safe, axis=1)  # (n,)
    clearance = np.where(has, safe[np.arange(n), nearest] - robot_radius, np.nan)
    speeds = np.hypot(ob[..., OBS_VX], ob[..., OBS_VY])  # (n, M) m/s
    speed = np.where(has, speeds[np.arange(n), nearest], np.nan)
    moving = has & np.nan_to_num(speed > MOVING_SPEED, nan=False)
    crowd = ((safe < crowd_radius) & (speeds > MOVING_SPEED)).sum(axis=1)
    return {"clearance": clearance, "dominant_moving": moving, "has_obstacles": has,
            "speed": speed, "crowd": crowd.astype(np.int64)}  # fmt: skip


def _distance_keys(clearance: np.ndarray) -> np.ndarray:
    edges = DISTANCE_BINS
    names = [f"<{edges[0]:g}m"]
    names += [f"{a:g}-{b:g}m" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    names += [f">={edges[-1]:g}m"]
    idx = np.searchsorted(np.asarray(edges), np.nan_to_num(clearance, nan=np.inf), side="right")
    keys = np.asarray(names, dtype=object)[np.minimum(idx, len(names) - 1)]
    return np.where(np.isnan(clearance), "none", keys)


# --------------------------------------------------------------------------- metrics


def _metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    out = region_metrics(pred, gt)
    out["samples"] = int(pred.shape[0])
    return out


def _groups(pred, gt, keys: np.ndarray, order: Sequence[str] | None = None) -> dict[str, dict]:
    present = list(dict.fromkeys(keys.tolist()))
    if order is not None:
        present = [k for k in order if k in present] + sorted(k for k in present if k not in order)
    else:
        present = sorted(present)
    return {str(k): _metrics(pred[keys == k], gt[keys == k]) for k in present}


def evaluate_predictions(
    pred: np.ndarray, gt: np.ndarray, arr: SampleArrays, rows: np.ndarray, robot_radius: float
) -> dict[str, Any]:
    """Overall metrics plus the four breakdowns for predictions on ``arr``'s ``rows``.

    Args:
        pred: (n, d, 2) predictions.
        gt: (n, d, 2) ground-truth labels of the same samples.
        arr: the samples' source arrays (scenario, level, obstacles, robot).
        rows: (n,) rows of ``arr`` the predictions belong to.
        robot_radius: the label set's robot radius (for the clearance).
    """
    pred = np.asarray(pred, dtype=np.float32)
    gt = np.asarray(gt, dtype=np.float32)
    if pred.shape != gt.shape or pred.shape[0] != len(rows):
        raise ValueError(f"pred {pred.shape}, gt {gt.shape} and rows ({len(rows)},) disagree")
    out: dict[str, Any] = _metrics(pred, gt)
    names = np.asarray(arr.scenario_names or ("unknown",), dtype=object)
    scen = names[np.clip(arr.scenario[rows], 0, len(names) - 1)]
    out["by_scenario"] = _groups(pred, gt, scen.astype(str))
    levels = arr.curriculum_level[rows].astype(np.int64)
    out["by_level"] = _groups(pred, gt, levels.astype(str), order=[str(i) for i in range(10)])
    ctx = sample_context(arr, rows, robot_radius)
    dist_keys = _distance_keys(ctx["clearance"]).astype(str)
    order = [f"<{DISTANCE_BINS[0]:g}m"]
    order += [f"{a:g}-{b:g}m" for a, b in zip(DISTANCE_BINS[:-1], DISTANCE_BINS[1:], strict=True)]
    order += [f">={DISTANCE_BINS[-1]:g}m", "none"]
    out["by_distance"] = _groups(pred, gt, dist_keys, order=order)
    dom = np.where(
        ctx["dominant_moving"], "moving", np.where(ctx["has_obstacles"], "static", "none")
    )
    out["by_dominant"] = _groups(pred, gt, dom.astype(str), order=["moving", "static", "none"])
    return out


# --------------------------------------------------------------------------- top level


def evaluate(
    model_or_ckpt: str | Path,
    data: Sequence[str | Path],
    *,
    label_set: str | None = None,
    baselines: Sequence[str] = (),
    batch_size: int = 1024,
    device: str = "auto",
    max_samples: int | None = None,
    skip_damaged: bool = False,
    online: bool = False,
    keep_predictions: bool = False,
) -> dict[str, Any]:
    """Evaluate a model, or a baseline (``"baseline:static"``, ``"baseline:cluster"``).

    Args:
        model_or_ckpt: a training checkpoint, a TorchScript export, a ``.pt2`` program, or
            ``baseline:NAME``. Each model file carries the label config it was trained on.
        data: shard files or dataset folders.
        label_set: the label set to compare against (a model fixes it; a baseline takes
            the only one present unless given).
        baselines: names from :data:`BASELINES` also evaluated on the same samples; their
            results go under ``"baselines"``.
        batch_size: samples per forward pass.
        device: "auto", "cpu" or "cuda[:K]" for the model (a ``.pt2`` runs on the CPU).
        max_samples: evaluate at most this many evenly spaced labelled samples.
        skip_damaged: evaluate the readable part of damaged shards instead of refusing them
            (the result's ``damaged`` then lists them, and ``damage_note`` says what was
            skipped in one line).
        online: score only the paper's online states: those of successful whole episodes
            between 5 % and 95 % of their start-to-goal progress
            (:mod:`vopdata.evaluate.navigation`).
        keep_predictions: also return the scored samples' arrays under ``predictions``:
            ``rows`` (n,) into DATA's samples (as ``load_samples`` orders them), ``labels`` and
            one (n, d, 2) m/s array per predictor (``model`` or the baseline's name, and each
            baseline's). Not JSON-able: take it out before ``json.dumps``.

    Returns:
        A JSON-able dict with ``iou``, ``mse``, ``fs``, ``fu``, ``samples`` and the breakdowns
        (see the module docstring), plus ``model``, ``label_set``, ``dropped_unlabelled``,
        ``shards``, ``navigation`` (per-scenario episode outcomes, :func:`navigation_report`),
        with ``online`` the window's ``online`` summary and, if asked, ``baselines``.

    Raises:
        CheckpointError / DatasetError / ConfigError: one line naming the problem.
    """
    for b in baselines:
        if b not in BASELINES:
            raise ConfigError(f"--baselines: unknown baseline {b!r}; known: {', '.join(BASELINES)}")
    shards = expand_paths(data, what="DATA")
    source = str(model_or_ckpt)
    predictor = None
    if source.startswith("baseline:"):
        name = source.split(":", 1)[1]
        if name not in BASELINES:
            raise ConfigError(
                f"CKPT: unknown baseline {name!r}; known: baseline:{', baseline:'.join(BASELINES)}"
            )
        history = 5
    else:
        from vopdata.models.runtime import load_predictor, resolve_device

        predictor = load_predictor(source, map_location=resolve_device(device))
        if predictor.label_config is None:
            raise CheckpointError(
                f"{source}: records no label config, so the labels to compare with are unknown; "
                "export it again from a checkpoint written by `vopdata train`"
            )
        trained_set = predictor.label_set
        if label_set is not None and label_set != trained_set:
            raise ConfigError(f"--label-set {label_set}: the model was trained on {trained_set!r}")
        label_set = trained_set
        history = predictor.history
    # The tracking baseline always associates over 5 frames; a shorter model history is the
    # tail of the same rows (see make_train_arrays).
    load_t = max(history, 5) if (baselines or predictor is None) else history
    arr = load_samples(shards, history=load_t, label_set=label_set, skip_damaged=skip_damaged)
    label_set = choose_label_set(arr, label_set, "DATA")
    meta: LabelMeta = arr.label_meta[label_set]
    if predictor is not None:
        assert predictor.label_config is not None  # every loaded model records its label config
        trained = LabelMeta(**predictor.label_config)
        if trained != meta:
            raise DatasetError(
                f"DATA: label set {label_set!r} has config {asdict(meta)}, but {source} was "
                f"trained on {asdict(trained)}"
            )
        predictor.require_beams(arr.scans.shape[1], "DATA")
    warnings = [w for w in [predictor and predictor.period_warning(arr.sample_period_ns, "DATA")]
                if w]  # fmt: skip
    rows, dropped = labelled_rows(arr, label_set)
    if rows.size == 0:
        raise DatasetError(f"DATA: no sample carries a label of set {label_set!r}")
    navigation, rows, online_info = navigation_report(arr, rows, online)
    if max_samples is not None and rows.size > max_samples:
        rows = rows[np.linspace(0, rows.size - 1, max_samples).round().astype(np.int64)]
    gt = arr.labels[label_set][rows]

    def run_one(name: str) -> np.ndarray:
        if name == "model":
            assert predictor is not None  # "model" is run only when a model was loaded
            import torch

            from vopdata.models.inputs import make_train_arrays
            from vopdata.models.runtime import amp_context, predict

            data_t = make_train_arrays(
                arr, label_set, ego_motion=predictor.ego_motion, history=history
            )
            # data_t keeps exactly the labelled rows, sorted: locate ours by binary search.
            idx = torch.from_numpy(np.searchsorted(data_t.rows.numpy(), rows).astype(np.int64))
            # Autocast only for the trainer's own module; an export fixes its dtypes itself.
            amp = (
                amp_context("auto", predictor.device) if predictor.source == "checkpoint" else None
            )
            return predict(
                predictor.module, data_t, idx, batch_size=batch_size, device=predictor.device,
                autocast=amp or nullcontext,
            ).numpy()  # fmt: skip
        if name == "static":
            return static_world_labels(arr, rows, meta)
        return cluster_track_labels(arr, rows, meta)

    valid = None if arr.scan_valid is None else arr.scan_valid[rows]  # (n, B) or None

    def run_seen(name: str) -> np.ndarray:
        # A direction outside the LiDAR's field of view is not safe, whatever a model says.
        return clear_unseen(run_one(name), valid)

    main_name = "model" if predictor is not None else source.split(":", 1)[1]
    result: dict[str, Any] = {
        "model": source,
        "label_set": label_set,
        "label_config": asdict(meta),
        "shards": len(shards),
        "dropped_unlabelled": dropped,
        "sample_period_ns": arr.sample_period_ns,
        "warnings": warnings,
    }
    if arr.damage:
        from vopdata.io.reader import damage_summary

        result["damaged"] = [asdict(d) | {"samples_lost": d.samples_lost} for d in arr.damage]
        result["damage_note"] = damage_summary(arr.damage)
    result["navigation"] = navigation
    if online_info is not None:
        result["online"] = online_info
    kept: dict[str, np.ndarray] = {}  # filled only when asked: (n, d, 2) each, a lot of memory

    def scored(name: str) -> dict[str, Any]:
        pred = run_seen(name)
        if keep_predictions:
            kept[name] = pred
        return evaluate_predictions(pred, gt, arr, rows, meta.robot_radius)

    result.update(scored(main_name))
    if predictor is not None and predictor.step is not None:
        result["checkpoint_step"] = predictor.step
    if baselines:
        result["baselines"] = {b: scored(b) for b in baselines}
    if keep_predictions:  # arrays, not JSON: the CLI's --predictions writes them as .npz
        result["predictions"] = {"rows": rows, "labels": gt} | kept
    return result


def navigation_report(
    arr: SampleArrays, rows: np.ndarray, online: bool
) -> tuple[dict[str, dict], np.ndarray, dict | None]:
    """Episode outcomes per scenario, and the rows to score (the online window's with
    ``online``).

    Returns:
        (navigation, rows, online summary or None): ``navigation`` as
        :func:`vopdata.evaluate.navigation.navigation_outcomes`; the summary holds the
        ``window`` and the ``samples`` kept of ``labelled`` ones.

    Raises:
        DatasetError: ``online`` and no labelled state inside the window.
    """
    from vopdata.evaluate.navigation import (
        ONLINE_WINDOW,
        episode_table,
        navigation_outcomes,
        online_mask,
    )

    table = episode_table(arr, shard_groups(list(arr.shard_paths)) if arr.shard_paths else None)
    nav = navigation_outcomes(table)
    if not online:
        return nav, rows, None
    keep = rows[online_mask(arr, table)[rows]]
    if keep.size == 0:
        raise DatasetError(
            f"DATA: --online: no labelled state of a successful whole episode lies within "
            f"{ONLINE_WINDOW[0]:.0%}-{ONLINE_WINDOW[1]:.0%} of its progress to the goal "
            f"({nav['all']['episodes']} whole episodes, {nav['all']['successful']} successful); "
            "collect whole episodes (e.g. --chain-shards 1 --warmup-steps 0) or drop --online"
        )
    info = {"window": list(ONLINE_WINDOW), "samples": int(keep.size), "labelled": int(rows.size)}
    return nav, keep, info


def format_navigation(nav: dict[str, dict]) -> list[str]:
    """Text rows of a ``navigation`` result (empty when no episode is whole)."""
    if not nav or not nav.get("all", {}).get("episodes"):
        cut = nav.get("all", {}).get("cut", 0) if nav else 0
        return ["", f"navigation: no whole episode ({cut} cut)"]
    lines = ["", f"{'navigation':<22} {'episodes':>8} {'cut':>6} {'success%':>9} "
             f"{'collision%':>10} {'timeout%':>9} {'v_mean':>7} {'v_peak':>7}"]  # fmt: skip

    def f(x, w, p):
        return f"{x:>{w}.{p}f}" if x is not None else f"{'n/a':>{w}}"

    for name, m in nav.items():
        label = "all" if name == "all" else f"scenario {name}"
        lines.append(
            f"{label:<22} {m['episodes']:>8} {m['cut']:>6} {f(m['success'], 9, 2)} "
            f"{f(m['collision'], 10, 2)} {f(m['timeout'], 9, 2)} {f(m['v_mean'], 7, 3)} "
            f"{f(m['v_peak'], 7, 3)}"
        )
    return lines


def format_report(result: dict[str, Any]) -> str:
    """A plain-text table of an :func:`evaluate` result."""
    lines = [
        f"model {result['model']}  label set {result['label_set']}  {result['samples']} samples "
        f"({result['shards']} shards, {result['dropped_unlabelled']} unlabelled dropped)"
    ]

    def table(title: str, res: dict[str, Any]) -> None:
        lines.append("")
        lines.append(f"{title:<22} {'samples':>8} {'IoU':>7} {'MSE':>7} {'FS':>7} {'FU':>7}")

        def row(name, m):
            lines.append(
                f"{name:<22} {m['samples']:>8} {m['iou']:>7.4f} {m['mse']:>7.4f} "
                f"{m['fs']:>7.4f} {m['fu']:>7.4f}"
            )

        row("overall", res)
        for key, label in (
            ("by_scenario", "scenario"),
            ("by_level", "level"),
            ("by_distance", "clearance"),
            ("by_dominant", "dominant"),
        ):
            for name, m in res.get(key, {}).items():
                row(f"{label} {name}", m)

    lines += [f"WARNING: {w}" for w in result.get("warnings", ())]
    if "online" in result:
        o = result["online"]
        lines.append(
            f"online: {o['samples']} of {o['labelled']} labelled samples, states of successful "
            f"whole episodes within {o['window'][0]:.0%}-{o['window'][1]:.0%} of their progress"
        )
    table(result["model"], result)
    for name, res in result.get("baselines", {}).items():
        table(f"baseline:{name}", res)
    if "navigation" in result:
        lines += format_navigation(result["navigation"])
    return "\n".join(lines)
