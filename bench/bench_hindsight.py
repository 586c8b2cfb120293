"""Hindsight labels against the sim's exact labels, beside baselines 2 and 3 (issue 27, 2).

Collects (once, through ``vopdata collect sim``, which labels exactly) two small held-out sim
collections, of the training arena and of ``square``, with seeds no recipe uses; then, per
collection, on the same samples:

* **hindsight**: :func:`vopdata.labels.hindsight.hindsight_obstacles` per episode, from the scans
  and robot poses alone (the logged obstacles are never read), labelled by the exact labeller;
* **baseline 2** (cluster-track-VO, causal over the 5-frame history) and **baseline 3** (static
  world), as ``vopdata eval --baselines`` computes them;

and prints IoU, MSE, FS and FU overall and where the nearest obstacle moves, and the time of
the hindsight tracking and of its labelling, in samples/s, one process.

    python bench/bench_hindsight.py [--out /tmp/vopdata_hindsight] [--envs 4] [--steps 200]
"""

from __future__ import annotations

import argparse
import subprocess
import time
from pathlib import Path

import numpy as np

SETS = (("training", 101, ["--initial-level", "uniform"]), ("square", 102, []))


def collect(out: Path, scenario: str, seed: int, extra: list[str], envs: int, steps: int) -> Path:
    """The collection's folder, collected (and exactly labelled) unless already there."""
    d = out / scenario
    if not (d / "manifest.json").is_file():
        cmd = ["vopdata", "collect", "sim", "--scenario", scenario, "--out", str(d), "--shards",
               "1", "--envs", str(envs), "--steps", str(steps), "--seed", str(seed), "--quiet",
               *extra]  # fmt: skip
        print("$", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return d


def hindsight_labels(a, meta, cfg=None):
    """(n, d, 2) hindsight labels of every sample of ``a``, and the seconds of both steps."""
    from vopdata.labels import LabelConfig, labels_from_records
    from vopdata.labels.hindsight import hindsight_obstacles
    from vopdata.schema import OBSTACLE_FIELDS

    t0 = time.perf_counter()
    key = a.shard.astype(np.int64) << 40 | a.env.astype(np.int64) << 20 | a.episode
    parts, tracks = [], 0
    for k in np.unique(key):
        rows = np.flatnonzero(key == k)
        rows = rows[np.argsort(a.time_ns[rows], kind="stable")]
        ob, tr = hindsight_obstacles(a.time_ns[rows], a.scans[rows], a.robot[rows],
                                     a.geometry.range_max, cfg)  # fmt: skip
        parts.append((rows, ob))
        tracks += len(tr)
    m = max(ob.shape[1] for _, ob in parts)
    obstacles = np.full((len(a), m, OBSTACLE_FIELDS), np.nan)
    for rows, ob in parts:
        obstacles[rows, : ob.shape[1]] = ob
    t1 = time.perf_counter()
    lab = labels_from_records(a.robot.astype(np.float64), obstacles, LabelConfig.from_meta(meta))
    return lab, t1 - t0, time.perf_counter() - t1, tracks, len(parts)


def main(argv: list[str] | None = None) -> int:
    from vopdata.evaluate.baselines import cluster_track_labels, static_world_labels
    from vopdata.evaluate.core import evaluate_predictions
    from vopdata.io import load_samples

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("/tmp/vopdata_hindsight"))
    p.add_argument("--envs", type=int, default=4)
    p.add_argument("--steps", type=int, default=200)
    args = p.parse_args(argv)
    print("| set | labels | IoU | MSE | FS | FU | IoU moving | samples (moving) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    speed = []
    for scenario, seed, extra in SETS:
        d = collect(args.out, scenario, seed, extra, args.envs, args.steps)
        a = load_samples(d, history=5, cache=False)
        ((cid, gt),) = a.labels.items()
        meta = a.label_meta[cid]
        rows = np.arange(len(a))
        lab, t_track, t_label, tracks, episodes = hindsight_labels(a, meta)
        speed.append((scenario, len(a), t_track, t_label, tracks, episodes))
        runs = (("hindsight", lab),
                ("baseline 2 (cluster-track-VO)", cluster_track_labels(a, rows, meta)),
                ("baseline 3 (static world)", static_world_labels(a, rows, meta)))  # fmt: skip
        for name, pred in runs:
            r = evaluate_predictions(pred, gt, a, rows, meta.robot_radius)
            mv = r["by_dominant"].get("moving", {"iou": float("nan"), "samples": 0})
            print(f"| {scenario} (seed {seed}) | {name} | {r['iou']:.3f} | {r['mse']:.3f} | "
                  f"{r['fs']:.3f} | {r['fu']:.3f} | {mv['iou']:.3f} | {len(a)} ({mv['samples']}) |",
                  flush=True)  # fmt: skip
    for scenario, n, t_track, t_label, tracks, episodes in speed:
        print(f"{scenario}: {tracks} moving tracks in {episodes} episodes; tracking "
              f"{n / t_track:.0f} samples/s, labelling {n / t_label:.0f} samples/s "
              f"(one process, {n} samples)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
