"""Label a dataset: a safe-velocity label set for every sample, from the stored obstacle states.

Each shard is rewritten atomically with the new label topics added, so relabelling with another
config never needs re-simulation, and earlier label sets stay readable side by side (unless
``replace``). A shard that already holds the label set is skipped, which makes a killed run
resume where it stopped. Shards run in parallel on local processes or as Ray tasks.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vopdata import schema
from vopdata.errors import ConfigError, DatasetError, ShardError
from vopdata.io import list_shards, open_raw, write_manifest
from vopdata.io.dataset import update_manifest_entry
from vopdata.io.outputs import check_output
from vopdata.io.reader import decode_shard
from vopdata.io.shard import ShardWriter
from vopdata.schema import METADATA_NAME, clear_unseen, fov_beam_mask, parse_topic

if TYPE_CHECKING:
    from vopdata.labels.config import LabelConfig
    from vopdata.labels.hindsight import HindsightConfig

__all__ = ["LabelReport", "ShardLabelResult", "label_dataset", "label_shard"]


@dataclass(frozen=True)
class ShardLabelResult:
    """What happened to one shard."""

    path: str
    # "labelled", "skipped" (already has the set), "unlabelled" (no obstacle states) or
    # "damaged" (truncated or corrupt: left untouched, so the damage stays visible)
    status: str
    samples: int


@dataclass(frozen=True)
class LabelReport:
    """Counts over a whole labelling run."""

    config_id: str
    shards: tuple[ShardLabelResult, ...]

    def count(self, status: str) -> int:
        return sum(1 for s in self.shards if s.status == status)


def label_shard(
    path: str | os.PathLike[str],
    config: LabelConfig,
    replace: bool = False,
    hindsight: HindsightConfig | None = None,
) -> ShardLabelResult:
    """Add (or replace) one label set in one shard, atomically.

    With ``hindsight`` (a :class:`~vopdata.labels.hindsight.HindsightConfig`) the obstacles are
    estimated from the scans and poses (:mod:`vopdata.labels.hindsight`), never read from the
    shard, and the label set is ``<config id>_hindsight``.
    """

    from vopdata.labels import labels_from_records

    path = Path(path)
    meta = config.to_meta()
    if hindsight is not None:
        from vopdata.labels.hindsight import hindsight_meta

        meta = hindsight_meta(config)
    raw = open_raw(path)
    if raw.damage or not raw.complete:
        # Rewriting would turn a salvaged prefix into a shard that looks complete.
        return ShardLabelResult(str(path), "damaged", 0)
    topics = [ch.topic for ch in raw.channels.values()]
    present = {p.label_set for t in topics if (p := parse_topic(t)) and p.label_set}
    if meta.config_id in present and not (replace and len(present) > 1):
        return ShardLabelResult(str(path), "skipped", 0)
    cols = decode_shard(path, raw)
    if hindsight is not None and schema.Version.parse(cols.schema_version) < schema.ESTIMATES_SINCE:
        # The estimates topic is 1.3.0's; an older shard keeps its own message texts when
        # copied, so 1.3.0 estimates beside them would be misread by rosbags.
        raise DatasetError(
            f"{path}: schema {cols.schema_version} shard: hindsight estimates need schema "
            f"{schema.ESTIMATES_SINCE} or later; re-collect or re-convert it with this vopdata, then "
            "`vopdata label --hindsight` again"
        )
    n = cols.arrays["scans"].shape[0]
    if not cols.has_obstacles and hindsight is None:
        return ShardLabelResult(str(path), "unlabelled", n)
    robot = np.asarray(cols.arrays["robot"], dtype=np.float64)
    if hindsight is not None:
        from vopdata.labels.hindsight import shard_obstacles

        # Still points out of the label's reach cannot change it: left out, for speed.
        reach = config.v_max * config.horizon + config.robot_radius + 0.05
        obstacles = shard_obstacles(cols.arrays, cols.geometry.range_max, hindsight, reach)
    else:
        obstacles = np.asarray(cols.arrays["obstacles"], dtype=np.float64)
    try:
        fp = None if hindsight is not None else cols.arrays.get("footprints")  # POLYGON rows
        labels = labels_from_records(robot, obstacles, config, footprints=fp)  # (n, d, 2)
    except ConfigError as exc:
        # The rows came from the file, not from the user's config: a data fault of this shard.
        raise ShardError(
            f"{path}: a stored obstacle row cannot be labelled ({exc}); the shard's obstacle "
            "states are invalid: re-collect it, or fix its producer"
        ) from None
    if cols.scan_fov is not None:  # directions the LiDAR never saw are not safe (1.2.0)
        labels = clear_unseen(labels, fov_beam_mask(*cols.scan_fov, cols.geometry.beams))
    shard_meta = dict(raw.metadata[METADATA_NAME])  # copied as it is, version included
    if replace:
        shard_meta = {k: v for k, v in shard_meta.items() if not k.startswith("estimates/")}
    if hindsight is not None:  # the estimates' provenance, in the shard beside them
        from vopdata.labels.hindsight import provenance

        shard_meta[f"estimates/{meta.config_id}"] = json.dumps(provenance(hindsight))

    def keep(topic: str) -> bool:
        p = parse_topic(topic)
        if p is not None and p.kind.startswith("estimates/"):  # goes with its label set
            return not replace and p.kind != f"estimates/{meta.config_id}"
        if p is None or not p.label_set:
            return True
        return not replace and p.label_set != meta.config_id

    with ShardWriter(
        path,
        scenario=shard_meta.get("scenario", ""),
        geometry=cols.geometry,
        extra_metadata=shard_meta,
    ) as w:
        w.copy_raw(raw, keep)
        w.write_labels(cols.arrays["env"], cols.arrays["time_ns"], meta, labels)
        if hindsight is not None:
            from vopdata.labels.hindsight import estimated_rows

            w.write_estimates(cols.arrays["env"], cols.arrays["time_ns"], meta.config_id,
                              estimated_rows(obstacles))  # fmt: skip
    return ShardLabelResult(str(path), "labelled", n)


def label_dataset(
    path: str | os.PathLike[str],
    *,
    config: LabelConfig,
    workers: int = 1,
    ray_address: str | None = None,
    replace: bool = False,
    progress: bool = True,
    hindsight: HindsightConfig | None = None,
) -> LabelReport:
    """Label every shard of a dataset folder (or one shard) with ``config``.

    Args:
        path: a dataset folder or a shard.
        config: a :class:`vopdata.labels.LabelConfig`.
        workers: local worker processes (ignored with ``ray_address``).
        ray_address: run shards as Ray tasks on this cluster (``"auto"`` or an address).
        replace: drop every other label set from the shards.
        progress: show a progress bar.
        hindsight: a :class:`~vopdata.labels.hindsight.HindsightConfig`: label the obstacles
            estimated from scans and poses instead (see :func:`label_shard`).
    """
    from tqdm import tqdm

    if workers < 1:
        raise ConfigError(f"workers: must be >= 1, got {workers}")
    root = Path(path)
    shards = [str(p) for p in list_shards(root)]
    # Shards are rewritten in place: their folder must take new files.
    check_output(root if root.is_dir() else root.parent, flag="DATASET", kind="folder")
    for s in shards:  # temp files of a killed relabel; the shards themselves are intact
        for stale in Path(s).parent.glob(Path(s).name + ".tmp*"):
            stale.unlink(missing_ok=True)
    configs = {config.config_id: config.to_dict()}
    if hindsight is not None:
        from vopdata.labels.hindsight import hindsight_meta, provenance

        configs = {hindsight_meta(config).config_id: {**config.to_dict(), **provenance(hindsight)}}
    (set_id,) = configs
    bar = tqdm(total=len(shards), desc=f"label {set_id}", disable=not progress)
    done: dict[str, ShardLabelResult] = {}

    def finished(r: ShardLabelResult) -> None:
        # Each rewritten shard is recorded at once: a run stopped later (Ctrl-C, a crash)
        # leaves a manifest that agrees with every shard on disk.
        if r.status == "labelled" and root.is_dir():
            update_manifest_entry(r.path, label_configs=configs)
        done[r.path] = r
        bar.update()

    try:
        if ray_address is not None:
            _run_ray(shards, config, replace, ray_address, finished, hindsight)
        elif workers == 1 or len(shards) == 1:
            for s in shards:
                finished(label_shard(s, config, replace, hindsight))
        else:
            ctx = get_context("spawn")
            with ProcessPoolExecutor(min(workers, len(shards)), mp_context=ctx) as ex:
                futures = [ex.submit(label_shard, s, config, replace, hindsight) for s in shards]
                for fut in as_completed(futures):
                    finished(fut.result())
    except BaseException:
        # Interrupted (Ctrl-C) or failed: a shard may have been rewritten after the last
        # manifest update, so rebuild the manifest from what is on disk before stopping.
        if root.is_dir():
            with contextlib.suppress(OSError):  # the first error is the one to report
                write_manifest(root, label_configs=configs)
        raise
    finally:
        bar.close()
    results = [done[s] for s in shards]
    if root.is_dir():
        write_manifest(root, label_configs=configs)
    return LabelReport(next(iter(configs)), tuple(results))


def _run_ray(
    shards: list[str],
    config: LabelConfig,
    replace: bool,
    address: str,
    finished: Callable[[ShardLabelResult], None],
    hindsight: HindsightConfig | None = None,
) -> None:
    from vopdata.ray_init import init_ray

    ray = init_ray(address)
    task = ray.remote(label_shard)
    pending = {task.remote(s, config, replace, hindsight): s for s in shards}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            pending.pop(ref)
            finished(ray.get(ref))
