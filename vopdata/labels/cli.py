"""``vopdata label``: compute safe-velocity labels for every sample of a dataset."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from vopdata.io.lock import add_lock_timeout, dataset_lock

if TYPE_CHECKING:
    from vopdata.labels.hindsight import HindsightConfig

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("label", help="compute safe-velocity labels from stored obstacle states")
    p.add_argument("dataset", help="dataset folder or shard")
    p.add_argument("--directions", type=int, default=360, help="directions d (default 360)")
    p.add_argument("--v-max", type=float, default=4.5, help="max speed in m/s (default 4.5)")
    p.add_argument("--horizon", type=float, default=1.0, help="horizon tau in s (default 1.0)")
    p.add_argument("--robot-radius", type=float, default=0.35, help="robot radius in m")
    p.add_argument(
        "--box-model",
        choices=("exact", "corners"),
        default="exact",
        help="boxes as their exact Minkowski sum with the robot, or as 4 corner circles",
    )
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument("--ray", nargs="?", const="auto", default=None, metavar="ADDRESS",
                   help="run shards as Ray tasks on an existing cluster (default: auto)")  # fmt: skip
    p.add_argument("--replace", action="store_true", help="drop the other label sets")
    p.add_argument("--hindsight", action="store_true",
                   help="label obstacles estimated offline from the scans and robot poses alone "
                   "(tracked forward and backward), not the stored ones: label set "
                   "ID_hindsight; works without obstacle states (real bags)")  # fmt: skip
    # --quiet as on collect and train; --no-progress is the older spelling, kept working.
    p.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true",
                   help="no progress bar")  # fmt: skip
    add_lock_timeout(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vopdata.labels import LabelConfig
    from vopdata.labels.dataset import label_dataset

    config = LabelConfig(
        directions=args.directions,
        v_max=args.v_max,
        horizon=args.horizon,
        robot_radius=args.robot_radius,
        box_model=args.box_model,
    )
    target = Path(args.dataset)
    if not target.exists():  # no lock (and no folder created) for a path that is not there
        from vopdata.io import list_shards

        list_shards(target)  # raises its one-line error
    # One writer per dataset: a shard is locked through its folder.
    with dataset_lock(target if target.is_dir() else target.parent,
                      timeout=args.lock_timeout, verb="vopdata label", flag="DATASET"):  # fmt: skip
        report = label_dataset(
            args.dataset,
            config=config,
            workers=args.workers,
            ray_address=args.ray,
            replace=args.replace,
            progress=not args.quiet,
            hindsight=_hindsight(args),
        )
    print(
        f"label set {report.config_id}: {report.count('labelled')} shards labelled, "
        f"{report.count('skipped')} already labelled, {report.count('unlabelled')} unlabelled "
        f"(no obstacle states), {report.count('damaged')} damaged"
    )
    for s in report.shards:
        if s.status == "unlabelled":
            print(f"  unlabelled: {s.path} ({s.samples} samples without obstacle states)")
    damaged = [s.path for s in report.shards if s.status == "damaged"]
    if damaged:  # bad input: one line, exit 2, after the other shards were labelled
        from vopdata.errors import DamagedDataError
        from vopdata.io.reader import _names

        many = len(damaged) > 1
        raise DamagedDataError(
            f"{len(damaged)} damaged shard{'s' if many else ''}, not labelled: {_names(damaged)} (the other "
            f"shards were labelled); run `vopdata validate` on {'them' if many else 'it'}, "
            f"re-collect {'them' if many else 'it'}, then `vopdata label` again"
        )
    return 0


def _hindsight(args: argparse.Namespace) -> HindsightConfig | None:
    """The hindsight tracker's config with ``--hindsight``, else None."""
    if not args.hindsight:
        return None
    from vopdata.labels.hindsight import HindsightConfig

    return HindsightConfig()
