"""Benchmark of the safe-velocity labeller on the training arena, one thread.

Times ``vopdata.labels.safe_velocity_regions`` (compiled, pruned) against the dense numpy
reference ``vopdata.labels.dense.safe_velocity_regions_dense`` (same exact maths, every
sample x obstacle x direction, no pruning) on identical inputs in the same run, and prints
both in labels/s (median over repeats), their largest disagreement, and the difference
between the paper's corner-circle box model and the exact box model.

Usage:
    python bench/bench_labels.py [--batch 2000] [--repeats 7] [--directions 360] [--seed 0] [--pin]
                                 [--oracle-scenes 200 --oracle-directions 24 --oracle-step 0.001]
                                 [--scenes 2000] [--no-scenes]

With the sim installed it also times the record path (``labels_from_records``, what
``vopdata label`` and the collector run) on sim scenes of ``training`` and ``office_mesh``
(mesh furniture as convex POLYGON pieces, ORCA pedestrians), at their densest curriculum
level, same run, same sample count; the
footprint time per built-in mesh, cold (mesh built, cut, unioned and decomposed) and cached;
and the bytes per sample the footprints topic adds to an office_mesh shard.

Numba, OpenMP and BLAS are limited to one thread; the labeller itself is single-threaded.
Absolute rates depend on machine load, so both implementations are timed in the same run.
"""

from __future__ import annotations

import os

# One thread everywhere, set before numpy/numba load their thread pools.
for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from vopdata.labels import LabelConfig, safe_velocity_regions  # noqa: E402
from vopdata.labels.dense import safe_velocity_regions_dense  # noqa: E402
from vopdata.labels.scenes import training_arena  # noqa: E402


def _median_rate(fn, n: int, repeats: int) -> tuple[float, list[float]]:
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates), rates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=2000, help="scenes per timed call")
    ap.add_argument("--repeats", type=int, default=7, help="timed calls per implementation")
    ap.add_argument("--dense-repeats", type=int, default=3, help="timed dense calls")
    ap.add_argument("--directions", type=int, default=360)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pin", action="store_true", help="also pin the process to one CPU")
    ap.add_argument(
        "--oracle-scenes",
        type=int,
        default=0,
        help="also compare N random scenes (moving boxes included) against the brute-force "
        "oracle of tests/labels/vo_oracle.py, --oracle-directions per scene (slow: ~2 s/scene)",
    )
    ap.add_argument("--oracle-directions", type=int, default=24)
    ap.add_argument("--oracle-step", type=float, default=0.001, help="oracle speed grid, m/s")
    ap.add_argument(
        "--scenes", type=int, default=2000,
        help="sim samples per scenario for the record-path timing (default: 2000)",
    )  # fmt: skip
    ap.add_argument(
        "--no-scenes", action="store_true",
        help="skip the sim scenes (training vs office_mesh), footprints and topic size (default: run them)",
    )  # fmt: skip
    args = ap.parse_args()

    if args.pin and hasattr(os, "sched_setaffinity"):
        cpu = sorted(os.sched_getaffinity(0))[-1]
        os.sched_setaffinity(0, {cpu})
        print(f"pinned to CPU {cpu}")

    cfg = LabelConfig(directions=args.directions)
    corners = LabelConfig(directions=args.directions, box_model="corners")
    scene = training_arena(args.batch, np.random.default_rng(args.seed), cfg.robot_radius)
    print(
        f"training arena: {args.batch} scenes, 8 moving circles r=0.5 (<=1.5 m/s), 2 posts "
        f"r=0.2, 4 static boxes, 2 walls; config {cfg.config_id}"
    )

    # Warm-up: numba compile (or cache load) is not timed.
    safe_velocity_regions(**{k: v[:4] for k, v in scene.items()}, config=cfg)
    safe_velocity_regions(**{k: v[:4] for k, v in scene.items()}, config=corners)

    fast, fast_all = _median_rate(
        lambda: safe_velocity_regions(**scene, config=cfg), args.batch, args.repeats
    )
    dense, dense_all = _median_rate(
        lambda: safe_velocity_regions_dense(**scene, config=cfg), args.batch, args.dense_repeats
    )
    print(
        f"vopdata.labels (numba, pruned): {fast:12,.0f} labels/s  "
        f"(median of {args.repeats}; min {min(fast_all):,.0f}, max {max(fast_all):,.0f})"
    )
    print(
        f"dense numpy reference:          {dense:12,.0f} labels/s  "
        f"(median of {args.dense_repeats}; min {min(dense_all):,.0f}, max {max(dense_all):,.0f})"
    )
    print(
        f"speed-up: {fast / dense:.1f}x   (load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs)"
    )

    a = safe_velocity_regions(**scene, config=cfg)
    b = safe_velocity_regions_dense(**scene, config=cfg)
    print(f"max |fast - dense| over all endpoints: {np.abs(a - b).max():.2e} m/s")

    c = safe_velocity_regions(**scene, config=corners)
    delta = np.abs(c - a)  # (B, d, 2)
    affected = (delta > 1e-3).any(axis=-1)  # (B, d)
    boxes_only = {"robots": scene["robots"], "boxes": scene["boxes"]}
    a_box = safe_velocity_regions(**boxes_only, config=cfg)
    c_box = safe_velocity_regions(**boxes_only, config=corners)
    d_box = np.abs(c_box - a_box)
    print(
        "corners vs exact box model on the training arena: "
        f"mean |delta| over interval endpoints {delta.mean():.4f} m/s, "
        f"directions affected (|delta| > 1 mm/s) {100.0 * affected.mean():.2f}%, "
        f"max |delta| {delta.max():.3f} m/s"
    )
    print(
        "  boxes alone (no other obstacles): "
        f"mean |delta| {d_box.mean():.4f} m/s, "
        f"directions affected {100.0 * (d_box > 1e-3).any(axis=-1).mean():.2f}%"
    )
    looser = ((c[..., 1] - c[..., 0]) > (a[..., 1] - a[..., 0]) + 1e-3).mean()
    print(f"  directions where the corner model allows more speed than exact: {100 * looser:.2f}%")
    if args.oracle_scenes:
        _oracle(args, cfg)
    if not args.no_scenes:
        _sim_scenes(args, cfg)
        _footprint_times()
        _footprint_bytes()


def _sim_samples(name: str, n: int, seed: int):
    """(robot, obstacles, footprints) of ``n`` samples of a sim scenario (16 envs)."""
    import dataclasses

    from vopdata.collectors.sim.drivers import BasicDriver
    from vopdata.collectors.sim.env import SimEnvs
    from vopdata.collectors.sim.scenario import load_scenario

    sc = load_scenario(name)
    # The densest curriculum level: every obstacle group at its max_count.
    top = dataclasses.replace(sc.curriculum, initial_level=sc.curriculum.levels - 1)
    sc = dataclasses.replace(sc, curriculum=top)
    env = SimEnvs(sc, 16, seed, BasicDriver(16, sc.dt))
    env.start()
    robot, obstacles, footprints = [], [], []
    while sum(len(r) for r in robot) < n:
        b = env.step()
        robot.append(b.robot)
        obstacles.append(b.obstacles)
        footprints.append(b.footprints)
    fp = None if footprints[0] is None else np.concatenate(footprints)[:n]
    return np.concatenate(robot)[:n], np.concatenate(obstacles)[:n], fp


def _sim_scenes(args, cfg: LabelConfig) -> None:
    """Record-path labels/s on training vs office_mesh sim scenes, same run, one thread."""
    from vopdata.labels import labels_from_records

    runs = {}
    for name in ("training", "office_mesh"):
        robot, ob, fp = _sim_samples(name, args.scenes, args.seed)
        labels_from_records(robot[:4], ob[:4], cfg, None if fp is None else fp[:4])  # compile
        rate, all_ = _median_rate(
            lambda robot=robot, ob=ob, fp=fp: labels_from_records(robot, ob, cfg, fp),
            len(robot), args.repeats,
        )  # fmt: skip
        per = {k: (ob[..., 1] == k).sum() / len(robot) for k in range(4)}  # rows per sample
        runs[name] = rate
        print(
            f"record path, {name:11s} ({len(robot)} sim samples; per sample {per[3]:.0f} polygons, "
            f"{per[0]:.0f} circles, {per[1]:.0f} boxes, {per[2]:.0f} walls): {rate:12,.0f} "
            f"labels/s  (median of {args.repeats}; min {min(all_):,.0f}, max {max(all_):,.0f})"
        )
    print(f"office_mesh / training: {runs['office_mesh'] / runs['training']:.2f}x")


def _footprint_times(repeats: int = 7) -> None:
    """Footprint time per built-in mesh in the built-in band, cold and cached (medians, ms)."""
    from vopdata.meshes import BUILTIN, mesh_footprint
    from vopdata.meshes.footprint import clear_cache
    from vopdata.meshes.furniture import _built

    for name in BUILTIN:
        cold, warm = [], []
        for _ in range(repeats):
            clear_cache()
            _built.cache_clear()
            t0 = time.perf_counter()
            fp = mesh_footprint(name, z_lo=0.0, z_hi=0.6)
            cold.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            mesh_footprint(name, z_lo=0.0, z_hi=0.6)
            warm.append(time.perf_counter() - t0)
        print(
            f"footprint {name:9s} ({len(fp.pieces)} pieces): cold {1e3 * statistics.median(cold):7.2f} ms, "
            f"cached {1e6 * statistics.median(warm):6.1f} us  (median of {repeats})"
        )


def _footprint_bytes(steps: int = 100) -> None:
    """Bytes per sample the footprints topic adds to an office_mesh shard: the same steps
    written with and without it (zstd chunks, MCAP framing included)."""
    import dataclasses
    import tempfile
    from pathlib import Path

    from vopdata.collectors.sim.drivers import BasicDriver
    from vopdata.collectors.sim.env import SimEnvs
    from vopdata.collectors.sim.scenario import load_scenario
    from vopdata.io import ShardWriter, open_raw
    from vopdata.records import ScanGeometry

    sc = load_scenario("office_mesh")
    env = SimEnvs(sc, 16, 0, BasicDriver(16, sc.dt))
    env.start()
    batches = [env.step() for _ in range(steps)]
    n = steps * 16
    sizes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for with_fp in (True, False):
            path = Path(tmp) / f"s{int(with_fp)}.mcap"
            geom = ScanGeometry(sc.lidar.beams, sc.lidar.range_min, sc.lidar.range_max)
            with ShardWriter(path, scenario=sc.name, geometry=geom) as w:
                for b in batches:
                    w.write_step(b if with_fp else dataclasses.replace(b, footprints=None))
            sizes[with_fp] = path.stat().st_size
            if with_fp:
                raw = open_raw(path)
                cids = [i for i, c in raw.channels.items() if c.topic.endswith("/footprints")]
                payload = raw.length[np.isin(raw.channel, cids)].sum()
    print(
        f"footprints topic, office_mesh ({n} samples): {payload / n:.0f} B/sample of CDR payload; "
        f"shard {sizes[True] / n:.0f} vs {sizes[False] / n:.0f} B/sample with vs without it "
        f"(+{(sizes[True] - sizes[False]) / n:.0f} B/sample after zstd)"
    )


def _oracle(args, cfg: LabelConfig) -> None:
    """Largest |label - brute-force oracle| over random arena scenes with moving boxes."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "labels"))
    from vo_oracle import oracle_region, scene_to_oracle

    rng = np.random.default_rng(args.seed + 1)
    sc = training_arena(args.oracle_scenes, rng, cfg.robot_radius)
    speed = rng.uniform(0.0, 1.5, sc["boxes"].shape[:2])
    head = rng.uniform(-np.pi, np.pi, sc["boxes"].shape[:2])
    sc["boxes"][..., 5], sc["boxes"][..., 6] = speed * np.cos(head), speed * np.sin(head)
    labels = safe_velocity_regions(**sc, config=cfg)
    worst, compared = 0.0, 0
    for i in range(args.oracle_scenes):
        which = np.sort(rng.choice(cfg.directions, args.oracle_directions, replace=False))
        obs = scene_to_oracle(sc["robots"][i], sc["circles"][i], sc["boxes"][i], sc["segments"][i])
        ref = oracle_region(
            sc["robots"][i], obs, cfg.directions, cfg.v_max, cfg.horizon, cfg.robot_radius,
            which, args.oracle_step,
        )  # fmt: skip
        got = labels[i, which].astype(np.float64)
        for g, r in zip(got, ref, strict=True):
            g_empty, r_empty = g[1] <= g[0], r[1] <= r[0]
            if g_empty and r_empty:
                continue
            compared += 1
            if g_empty != r_empty:  # then the non-empty one must be tiny
                err = (r[1] - r[0]) if g_empty else (g[1] - g[0])
            else:
                err = float(np.abs(g - r).max())
            worst = max(worst, err)
    print(
        f"oracle: {args.oracle_scenes} scenes (moving boxes) x {args.oracle_directions} "
        f"directions, speed grid {args.oracle_step} m/s, {compared} non-empty comparisons: "
        f"max |label - oracle| = {worst:.5f} m/s"
    )


if __name__ == "__main__":
    main()
