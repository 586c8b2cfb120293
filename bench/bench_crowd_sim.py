"""What ORCA crowds cost the sim: env-steps/s of a scenario with ``orca`` against ``linear``.

Both runs step the same scenario (default ``square``: 20 pedestrians, two walls) through
:class:`SimEnvs` (physics, LiDAR, obstacles, basic driver), nothing written; the only
difference is ``motion.model``. The runs alternate, ``--repeats`` times each, and the figures
are medians of CPU-time rates on one core. The issue's bar: ORCA's rate >= 0.8x linear's.

It also writes, with ``--stats-out DIR``, one ``.npz`` per model of the pedestrians'
positions, velocities and presence over the run, for ``bench/crowd_stats.py --synthetic``.

``--cli`` times the whole ``vopdata collect sim`` command instead (a subprocess each, writing
included, labels off, the recipe's own envs, shards, chains and warm-up unless given), the
linear run from a copy of the recipe whose ``motion`` section is the linear model's; CPU time
of the child process, start-up included.

    python bench/bench_crowd_sim.py
    python bench/bench_crowd_sim.py --scenario forest --envs 256
    python bench/bench_crowd_sim.py --cli       # square through vopdata collect sim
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
from pathlib import Path

import numpy as np

from vopdata.collectors.sim.drivers import BasicDriver
from vopdata.collectors.sim.env import SimEnvs
from vopdata.collectors.sim.scenario import MotionConfig, load_scenario


def _cpu() -> float:
    me = resource.getrusage(resource.RUSAGE_SELF)
    return me.ru_utime + me.ru_stime


def _variant(sc, model: str):
    if model == "linear":  # the paper's motion at the top level's speeds, same pedestrians
        return dataclasses.replace(sc, motion=MotionConfig(speed_min=1.0, speed_max=1.5))
    return sc


def _children_cpu() -> float:
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ch.ru_utime + ch.ru_stime


def _linear_recipe(path: Path, out: Path) -> Path:
    """A copy of recipe ``path`` with the linear model's motion at the top level's speeds."""
    import yaml

    raw = yaml.safe_load(path.read_text())
    raw["name"] = f"{raw['name']}_linear"
    raw["motion"] = {"speed_min": 1.0, "speed_max": 1.5}
    p = out / f"{raw['name']}.yaml"
    p.write_text(yaml.safe_dump(raw, sort_keys=False))
    return p


def run_cli(recipe: Path, extra: list[str]) -> float:
    """env-steps per CPU second of one ``vopdata collect sim`` run (child CPU time)."""
    import json

    out = Path(tempfile.mkdtemp(prefix="bench_crowd_cli_"))
    try:
        exe = Path(sys.executable).with_name("vopdata")
        c0 = _children_cpu()
        subprocess.run([str(exe), "collect", "sim", "--scenario", str(recipe), "--out",
                        str(out / "ds"), "--no-label", "--workers", "1", "--quiet", *extra],
                       check=True, stdout=subprocess.DEVNULL)  # fmt: skip
        cpu = _children_cpu() - c0
        m = json.loads((out / "ds" / "manifest.json").read_text())
        samples = sum(int(s["samples"]) for s in m["shards"])
        return samples / cpu
    finally:
        shutil.rmtree(out, ignore_errors=True)


def run(sc, envs: int, steps: int, seed: int, record: bool = False):
    """(env-steps per CPU second, recorded pedestrian arrays or None)."""
    env = SimEnvs(sc, envs, seed, BasicDriver(envs, sc.dt))
    env.start()
    for _ in range(20):  # numba compilation and first-episode effects stay out of the timing
        env.step()
    dyn = env.obstacles.layout.dynamic
    pos, vel, here = [], [], []
    c0 = _cpu()
    for _ in range(steps):
        env.step()
        if record:
            ob = env.obstacles
            pos.append(ob.pos[:, dyn].copy())
            vel.append(ob.vel[:, dyn].copy())
            here.append(ob.present[:, dyn].copy())
    rate = envs * steps / max(_cpu() - c0, 1e-9)
    if not record:
        return rate, None

    # (E * T, P, 2): each env's run after the other, so that every time slice is one arena's
    # crowd (densities and neighbour distances never mix envs).
    def by_env(x):
        x = np.stack(x)  # (T, E, P, ...)
        return np.swapaxes(x, 0, 1).reshape((-1,) + x.shape[2:])

    a = sc.arena.obstacle_zone
    return rate, {
        "positions": by_env(pos),
        "velocities": by_env(vel),
        "present": by_env(here),
        "area": (a[1] - a[0]) * (a[3] - a[2]),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="square")
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=48)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stats-out", type=Path, default=None, help="write crowd arrays here")
    ap.add_argument("--cli", action="store_true", help="time `vopdata collect sim`, writing")
    ap.add_argument("--cli-args", default="", help="extra collect flags with --cli (one string)")
    args = ap.parse_args(argv)
    base = load_scenario(args.scenario)
    if base.motion.model != "orca":
        ap.error(f"--scenario {args.scenario}: uses motion.model {base.motion.model}, not orca")
    if args.cli:
        return _main_cli(args, base)
    rates: dict[str, list[float]] = {"orca": [], "linear": []}
    for r in range(args.repeats):
        for model in ("orca", "linear"):
            rate, _ = run(_variant(base, model), args.envs, args.steps, seed=r)
            rates[model].append(rate)
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"scenario {args.scenario}: {args.envs} envs x {args.steps} steps, median of "
          f"{args.repeats}, sim only, env-steps per CPU second (one core)")  # fmt: skip
    for k in ("orca", "linear"):
        lo, hi = min(rates[k]), max(rates[k])
        print(f"  {k:<7} {med[k]:9.0f} env-steps/s  (range {lo:.0f}-{hi:.0f})")
    ratio = med["orca"] / med["linear"]
    us = 1e6 / med["orca"] - 1e6 / med["linear"]
    print(f"  orca / linear = {ratio:.2f} (bar: >= 0.80); ORCA adds {us:.1f} us per env-step")
    if args.stats_out is not None:
        args.stats_out.mkdir(parents=True, exist_ok=True)
        for model in ("orca", "linear"):
            sc = _variant(base, model)
            _, arrays = run(sc, min(args.envs, 16), 750, seed=0, record=True)
            out = args.stats_out / f"{args.scenario}_{model}.npz"
            np.savez_compressed(out, **arrays)
            print(f"  wrote {out}")
    return 0


def _main_cli(args, base) -> int:
    tmp = Path(tempfile.mkdtemp(prefix="bench_crowd_recipes_"))
    try:
        recipe = Path(base.source)
        recipes = {"orca": recipe, "linear": _linear_recipe(recipe, tmp)}
        extra = args.cli_args.split()
        rates: dict[str, list[float]] = {"orca": [], "linear": []}
        for _ in range(args.repeats):
            for model in ("orca", "linear"):
                rates[model].append(run_cli(recipes[model], extra))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"scenario {args.scenario} through `vopdata collect sim --no-label --workers 1 "
          f"{args.cli_args}` (writing, start-up included), median of {args.repeats}, "
          f"samples per CPU second of the command; VOPDATA_LIDAR="
          f"{os.environ.get('VOPDATA_LIDAR', 'auto')}")  # fmt: skip
    for k in ("orca", "linear"):
        print(f"  {k:<7} {med[k]:9.0f}  (range {min(rates[k]):.0f}-{max(rates[k]):.0f})")
    us = 1e6 / med["orca"] - 1e6 / med["linear"]
    print(f"  orca / linear = {med['orca'] / med['linear']:.2f} (issue 26's bar: >= 0.90); "
          f"ORCA adds {us:.1f} us per sample")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
