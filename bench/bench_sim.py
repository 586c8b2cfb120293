"""Sim collector throughput: env-steps/s per core, ours against a plain MuJoCo loop, same run.

* **plain loop** (the issue's baseline): the training arena (same geoms, obstacles placed as in
  an episode at the chosen level), one ``MjData`` per env, per 50 Hz step ``4 x mj_step`` at
  5 ms plus one 360-beam ``mj_multiRay``, nothing moved, decided or written;
* **ours, sim only**: :class:`SimEnvs` stepping E envs (physics, LiDAR, obstacle model, basic
  driver, curriculum), nothing written;
* **ours, end to end**: :func:`collect` of two whole shards on one process, every step
  written as MCAP through ``vopdata.io.ShardWriter`` (no warm-up, labelling off); the writer
  alone is timed too, on the same kind of StepBatches;
* **scaling**: end to end with 1 and 2 worker processes on the same 4 shards (worker start-up
  included).

Each figure is the median of ``--repeats`` runs, interleaved with the baseline. Per-core rates
divide by CPU seconds (this process and its worker processes), which other load on the machine
barely disturbs; wall-clock rates are printed next to them. Scaling compares wall-clock rates.

With ``--envs 256 1024`` (the default) every figure but the scaling is printed for each shard
width; 1024 envs x 48 steps is the paper's shard. ``--depth`` adds the cost of the optional
22 x 40 depth camera (sim only, same envs). ``--compare-lidar`` adds the sim and the end-to-end
collection with MuJoCo's rays (``VOPDATA_LIDAR=mujoco``: ``mj_multiRay`` per env from MuJoCo
4.2, ``Batch.ray`` before) instead of the analytic LiDAR, timed in the same run.

``--cli`` adds the command itself: ``vopdata collect sim`` (a subprocess, one worker, no
warm-up, labels off) on 1 and on 3 shards of ``E`` envs; its **marginal rate** is the 2 extra
shards' env-steps over the extra CPU time (start-up, imports and recipe loading cancel out),
next to the whole 3-shard command's rate.

    python bench/bench_sim.py                       # mixed curriculum levels
    python bench/bench_sim.py --level 9             # every obstacle active (worst case)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from vopdata.collectors.sim.arena import RAY_GEOMGROUP, build_arena
from vopdata.collectors.sim.collect import CollectConfig, collect
from vopdata.collectors.sim.drivers import BasicDriver
from vopdata.collectors.sim.env import SimEnvs
from vopdata.collectors.sim.scenario import load_scenario
from vopdata.schema import beam_angles


def _scenario(level):
    sc = load_scenario("training")
    return dataclasses.replace(
        sc, curriculum=dataclasses.replace(sc.curriculum, initial_level=level)
    )


def _cpu() -> float:
    """CPU seconds of this process and of its reaped children (worker processes)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime


class _Timer:
    def __enter__(self):
        self.c0, self.w0 = _cpu(), time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.cpu, self.wall = _cpu() - self.c0, time.perf_counter() - self.w0


def plain_loop(sc, envs: int, steps: int) -> tuple[float, float]:
    """The baseline: 4 x mj_step (5 ms) + one 360-beam mj_multiRay per 50 Hz step and env."""
    sc4 = dataclasses.replace(sc, robot=dataclasses.replace(sc.robot, substeps=4))
    arena = build_arena(sc4)
    # Place the obstacles as an episode at this level would, through the real env.
    ref = SimEnvs(sc4, envs, 0, BasicDriver(envs, sc.dt), arena=arena)
    ref.start()
    models = [ref.batch.get_model(e) for e in range(envs)]
    datas = [ref.batch.get_data(e) for e in range(envs)]
    for m, d in zip(models, datas, strict=True):
        mujoco.mj_forward(m, d)
        d.ctrl[:] = (1.0, 0.2, 0.1)
    B = sc.lidar.beams
    a = beam_angles(B)
    vec = np.zeros((B, 3))
    vec[:, 0], vec[:, 1] = np.cos(a), np.sin(a)
    vec = vec.reshape(-1).copy()
    dist, gid = np.zeros(B), np.zeros(B, np.int32)
    pnt = np.zeros(3)
    base = arena.robot.base_body
    with _Timer() as t:
        _plain_steps(models, datas, steps, pnt, vec, gid, dist, base, sc)
    return envs * steps / t.cpu, envs * steps / t.wall


def _plain_steps(models, datas, steps, pnt, vec, gid, dist, base, sc):
    B = sc.lidar.beams
    for _ in range(steps):
        for m, d in zip(models, datas, strict=True):
            for _ in range(4):
                mujoco.mj_step(m, d)
            pnt[0], pnt[1], pnt[2] = d.qpos[0], d.qpos[1], sc.lidar.mount_height
            mujoco.mj_multiRay(m, d, pnt, vec, RAY_GEOMGROUP, 1, base, gid, dist, None, B,
                               sc.lidar.range_max)  # fmt: skip


def with_depth(sc):
    return dataclasses.replace(sc, depth=dataclasses.replace(sc.depth, enabled=True))


def sim_only(sc, envs: int, steps: int) -> tuple[float, float]:
    env = SimEnvs(sc, envs, 0, BasicDriver(envs, sc.dt))
    env.start()
    for _ in range(5):
        env.step()
    with _Timer() as t:
        for _ in range(steps):
            env.step()
    return envs * steps / t.cpu, envs * steps / t.wall


class _MujocoRays:
    """``VOPDATA_LIDAR=mujoco`` inside the block: MuJoCo's rays instead of the analytic LiDAR."""

    def __enter__(self):
        self.old = os.environ.get("VOPDATA_LIDAR")
        os.environ["VOPDATA_LIDAR"] = "mujoco"

    def __exit__(self, *exc):
        if self.old is None:
            os.environ.pop("VOPDATA_LIDAR", None)
        else:
            os.environ["VOPDATA_LIDAR"] = self.old


def sim_other_lidar(sc, envs: int, steps: int) -> tuple[float, float]:
    """:func:`sim_only` with MuJoCo's rays (the back end this MuJoCo picks) instead of the
    analytic LiDAR."""
    with _MujocoRays():
        return sim_only(sc, envs, steps)


def writer_only(sc, envs: int, steps: int) -> tuple[float, float]:
    """``ShardWriter.write_step`` alone on StepBatches the sim made (samples/s)."""
    from vopdata.io import GeneratorInfo, ShardWriter
    from vopdata.records import ScanGeometry

    env = SimEnvs(sc, envs, 0, BasicDriver(envs, sc.dt))
    env.start()
    batches = [env.step() for _ in range(steps)]
    out = Path(tempfile.mkdtemp(prefix="bench_writer_"))
    try:
        with _Timer() as t:
            with ShardWriter(out / "w.mcap", scenario=sc.name, geometry=ScanGeometry(),
                             generator=GeneratorInfo("sim")) as w:  # fmt: skip
                for b in batches:
                    w.write_step(b)
        return envs * steps / t.cpu, envs * steps / t.wall
    finally:
        shutil.rmtree(out, ignore_errors=True)


def end_to_end(level, envs, steps, shards, workers, warmup) -> tuple[float, float]:
    out = Path(tempfile.mkdtemp(prefix="bench_sim_"))
    try:
        cfg = CollectConfig(scenario="training", out=str(out / "ds"), shards=shards, envs=envs,
                            steps=steps, chain_shards=1, warmup_steps=warmup, workers=workers,
                            initial_level=level, label=False, progress=False)  # fmt: skip
        with _Timer() as t:
            res = collect(cfg)
        return res.env_steps / t.cpu, res.env_steps / t.wall
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _children_cpu() -> float:
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ch.ru_utime + ch.ru_stime


def cli_run(level, envs: int, steps: int, shards: int) -> float:
    """CPU seconds of one ``vopdata collect sim`` command (the child process)."""
    out = Path(tempfile.mkdtemp(prefix="bench_sim_cli_"))
    try:
        exe = Path(sys.executable).with_name("vopdata")
        c0 = _children_cpu()
        subprocess.run([str(exe), "collect", "sim", "--scenario", "training", "--out",
                        str(out / "ds"), "--shards", str(shards), "--envs", str(envs), "--steps",
                        str(steps), "--chain-shards", "1", "--warmup-steps", "0",
                        "--initial-level", str(level), "--no-label", "--workers", "1", "--quiet"],
                       check=True, stdout=subprocess.DEVNULL)  # fmt: skip
        return _children_cpu() - c0
    finally:
        shutil.rmtree(out, ignore_errors=True)


def cli_marginal(level, envs: int, steps: int) -> tuple[float, float]:
    """(marginal env-steps/s of 2 more shards, whole-command rate of 3 shards), per core."""
    c1 = cli_run(level, envs, steps, 1)
    c3 = cli_run(level, envs, steps, 3)
    return 2 * envs * steps / (c3 - c1), 3 * envs * steps / c3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--level", default="uniform", help="initial curriculum level, or 'uniform'")
    ap.add_argument("--envs", type=int, nargs="+", default=[256, 1024])
    ap.add_argument("--steps", type=int, default=48, help="recorded steps per shard")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline-envs", type=int, default=16)
    ap.add_argument("--baseline-steps", type=int, default=100)
    ap.add_argument("--depth", action="store_true", help="also time the depth camera")
    ap.add_argument("--compare-lidar", action="store_true",
                    help="also time the sim and collect() with MuJoCo's rays")  # fmt: skip
    ap.add_argument("--cli", action="store_true",
                    help="also time `vopdata collect sim` (marginal rate of 2 more shards)")  # fmt: skip
    ap.add_argument("--no-scaling", action="store_true", help="skip the 1 -> 2 worker figure")
    args = ap.parse_args()
    level = args.level if args.level == "uniform" else int(args.level)
    sc = _scenario(level)
    base = []
    keys = ("sim", "e2e", "wr", "depth", "other", "e2e_mj", "cli", "cli_mj")
    per_e = {E: {k: [] for k in keys} for E in args.envs}
    for _ in range(args.repeats):
        base.append(plain_loop(sc, args.baseline_envs, args.baseline_steps))
        for E, r in per_e.items():
            r["sim"].append(sim_only(sc, E, args.steps))
            if args.depth:
                r["depth"].append(sim_only(with_depth(sc), E, args.steps))
            shards = max(1, 512 // E)  # at least 512 x 48 env-steps per figure
            if args.compare_lidar:
                r["other"].append(sim_other_lidar(sc, E, args.steps))
                with _MujocoRays():
                    r["e2e_mj"].append(end_to_end(level, E, args.steps, shards, 1, 0))
            r["wr"].append(writer_only(sc, E, args.steps))
            r["e2e"].append(end_to_end(level, E, args.steps, shards, 1, 0))  # every step written
            if args.cli:
                r["cli"].append(cli_marginal(args.level, E, args.steps))
                if args.compare_lidar:
                    with _MujocoRays():
                        r["cli_mj"].append(cli_marginal(args.level, E, args.steps))

    def med(xs, i):
        return statistics.median(x[i] for x in xs)

    print(f"mujoco {mujoco.__version__}; training arena, 360 beams, curriculum level {args.level}, median of {args.repeats}; "
          f"env-steps/s per core (CPU time) | wall clock:")  # fmt: skip
    print(f"  {'plain loop (4x mj_step + mj_multiRay, nothing written)':64s} "
          f"{med(base, 0):8.0f} | {med(base, 1):8.0f}")  # fmt: skip
    for E, r in per_e.items():
        rows = [(f"E={E}: ours, sim only (1 substep, no writing)", r["sim"]),
                (f"E={E}: ours, end to end (collect, MCAP writing)", r["e2e"]),
                (f"E={E}:   of which: ShardWriter.write_step alone, samples/s", r["wr"])]  # fmt: skip
        if args.depth:
            rows.insert(1, (f"E={E}: ours, sim only with the 22 x 40 depth camera", r["depth"]))
        if args.compare_lidar:
            from vopdata.collectors.sim.lidar import MULTIRAY_FASTER

            other = "mj_multiRay per env" if MULTIRAY_FASTER else "Batch.ray"
            rows.insert(1, (f"E={E}: ours, sim only, LiDAR through {other}", r["other"]))
            rows.insert(3, (f"E={E}: ours, end to end, LiDAR through {other}", r["e2e_mj"]))
        if args.cli:
            rows.append((f"E={E}: vopdata collect sim, marginal | whole 3-shard command", r["cli"]))
            if args.compare_lidar:
                rows.append((f"E={E}:   the same with LiDAR through {other}", r["cli_mj"]))
        for name, xs in rows:
            ratio = "" if xs is r["wr"] else f"  x{med(xs, 0) / med(base, 0):.2f}"
            print(f"  {name:64s} {med(xs, 0):8.0f} | {med(xs, 1):8.0f}{ratio}")
    E = args.envs[0]
    w1, w2 = [], []
    for _ in range(0 if args.no_scaling else max(1, args.repeats // 2)):
        w1.append(end_to_end(level, E, 2 * args.steps, 4, 1, 0))
        w2.append(end_to_end(level, E, 2 * args.steps, 4, 2, 0))
    if w1:
        print(f"scaling, E={E}, 4 shards end to end, wall clock: 1 worker {med(w1, 1):8.0f}, "
              f"2 workers {med(w2, 1):8.0f} env-steps/s (x{med(w2, 1) / med(w1, 1):.2f}); "
              f"per core {med(w1, 0):8.0f} | {med(w2, 0):8.0f}")  # fmt: skip
    print(f"load average during the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
