"""Hindsight labels against the sim's exact labels, beside baselines 2 and 3 (issue 27, 2).

Collects (once, through ``vopdata collect sim``, which labels exactly) two small held-out sim
collections, of the training arena and of ``square``, with seeds no recipe uses; then, per
collection, on the same samples:

* **hindsight**: :func:`vopdata.labels.hindsight.hindsight_obstacles` per episode, from the scans
  and robot poses alone (the logged obstacles are never read), labelled by the exact labeller;
* **baseline 2** (cluster-track-VO, causal over the 5-frame history) and **baseline 3** (static
  world), as ``vopdata eval --baselines`` computes them;

and prints IoU, MSE, FS and FU overall and where the nearest obstacle moves, and the time of
the hindsight tracking, of its labelling and of both, in samples/s, one process (median of
``--repeats`` runs after one that compiles; the load average is printed with them).

    python bench/bench_hindsight.py [--out /tmp/vopdata_hindsight] [--envs 4] [--steps 200]
        [--repeats 5] [--seeds 101,102]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time
from pathlib import Path

import numpy as np

SETS = (("training", 101, ["--initial-level", "uniform"]), ("square", 102, []))
# The hindsight parameters were tuned on dev sets of seeds 201 (training) and 202 (square),
# 4 envs x 500 steps; the README's table is on seeds 301 and 302 (--seeds 301,302), which no
# tuning looked at.


def collect(out: Path, scenario: str, seed: int, extra: list[str], envs: int, steps: int) -> Path:
    """The collection's folder, collected (and exactly labelled) unless already there."""
    d = out / f"{scenario}_{seed}"
    if not (d / "manifest.json").is_file():
        cmd = ["vopdata", "collect", "sim", "--scenario", scenario, "--out", str(d), "--shards",
               "1", "--envs", str(envs), "--steps", str(steps), "--seed", str(seed), "--quiet",
               *extra]  # fmt: skip
        print("$", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return d


def hindsight_labels(a, meta, cfg=None):
    """(n, d, 2) hindsight labels of every sample of ``a``, the CPU seconds of tracking and of
    labelling, and the moving tracks' count, as ``vopdata label --hindsight`` makes them (still
    points beyond the label's reach left out)."""
    from vopdata.labels import LabelConfig, labels_from_records
    from vopdata.labels.hindsight import shard_obstacles
    from vopdata.schema import OBS_DYNAMIC, OBS_ID

    config = LabelConfig.from_meta(meta)
    reach = config.v_max * config.horizon + config.robot_radius + 0.05  # as label_shard's
    arrays = {"env": a.shard.astype(np.int64) << 20 | a.env, "episode": a.episode,
              "time_ns": a.time_ns, "scans": a.scans, "robot": a.robot}  # fmt: skip
    # CPU seconds of this process (one core: the kernels are single-threaded), not wall time,
    # so that other load on a shared machine does not count
    t0 = time.process_time()
    obstacles = shard_obstacles(arrays, a.geometry.range_max, cfg, reach)
    t1 = time.process_time()
    lab = labels_from_records(a.robot.astype(np.float64), obstacles, config)
    t2 = time.process_time()
    dyn = obstacles[..., OBS_DYNAMIC] == 1
    key = np.c_[np.broadcast_to(arrays["env"][:, None], dyn.shape)[dyn],
                np.broadcast_to(a.episode[:, None], dyn.shape)[dyn], obstacles[..., OBS_ID][dyn]]  # fmt: skip
    return lab, t1 - t0, t2 - t1, len(np.unique(key, axis=0))


def main(argv: list[str] | None = None) -> int:
    from vopdata.evaluate.baselines import cluster_track_labels, static_world_labels
    from vopdata.evaluate.core import evaluate_predictions
    from vopdata.io import load_samples

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("/tmp/vopdata_hindsight"))
    p.add_argument("--envs", type=int, default=4)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=5, help="timed runs per set (median)")
    p.add_argument("--seeds", default="101,102", help="the training and square sets' seeds")
    args = p.parse_args(argv)
    seeds = [int(x) for x in args.seeds.split(",")]
    sets = [(name, seed, extra) for (name, _, extra), seed in zip(SETS, seeds, strict=True)]
    print("| set | labels | IoU | MSE | FS | FU | IoU moving | samples (moving) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    speed = []
    for scenario, seed, extra in sets:
        d = collect(args.out, scenario, seed, extra, args.envs, args.steps)
        a = load_samples(d, history=5, cache=False)
        ((cid, gt),) = a.labels.items()
        meta = a.label_meta[cid]
        rows = np.arange(len(a))
        hindsight_labels(a, meta)  # compiles the kernels (cached on disk after the first run)
        runs_t = [hindsight_labels(a, meta) for _ in range(args.repeats)]
        lab, tracks = runs_t[0][0], runs_t[0][3]
        t_track = float(np.median([r[1] for r in runs_t]))
        t_label = float(np.median([r[2] for r in runs_t]))
        t_all = float(np.median([r[1] + r[2] for r in runs_t]))
        speed.append((scenario, len(a), t_track, t_label, t_all, tracks))
        runs = (("hindsight", lab),
                ("baseline 2 (cluster-track-VO)", cluster_track_labels(a, rows, meta)),
                ("baseline 3 (static world)", static_world_labels(a, rows, meta)))  # fmt: skip
        for name, pred in runs:
            r = evaluate_predictions(pred, gt, a, rows, meta.robot_radius)
            mv = r["by_dominant"].get("moving", {"iou": float("nan"), "samples": 0})
            print(f"| {scenario} (seed {seed}) | {name} | {r['iou']:.3f} | {r['mse']:.3f} | "
                  f"{r['fs']:.3f} | {r['fu']:.3f} | {mv['iou']:.3f} | {len(a)} ({mv['samples']}) |",
                  flush=True)  # fmt: skip
    for scenario, n, t_track, t_label, t_all, tracks in speed:
        print(f"{scenario}: {tracks} moving tracks; median of {args.repeats} runs, CPU time, "
              f"{a.scans.shape[1]}-beam scans, {n} samples: tracking {n / t_track:.0f} samples/s, "
              f"labelling {n / t_label:.0f} samples/s, hindsight labels end to end "
              f"{n / t_all:.0f} samples/s")  # fmt: skip
    print("load:", os.getloadavg(), f"({os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
