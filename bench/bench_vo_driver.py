"""What the ``vo`` driver costs: a collection step with ``--driver vo --predictor MODEL`` against
the predictor's own batched inference plus the sim's step, same run, medians.

Three timings per repeat, interleaved so that load on the machine hits all three alike:

* **vo**: ``SimEnvs.step()`` with the :class:`VODriver` of MODEL (history bookkeeping, the batched
  prediction of all E envs, the nearest-safe-velocity rule, physics, LiDAR, obstacles);
* **predict**: ``Predictor.predict`` alone on an (E, T, N) history (with poses for an ego-motion
  model), the same call the driver makes;
* **sim**: ``SimEnvs.step()`` of the same scenario with a driver that returns a constant
  command (the sim's own cost, no driver work).

The ratio vo / (predict + sim) is the driver's overhead; the issue's target is <= 1.15. Shard
writing is left out of all three (the same for every driver).

    python bench/bench_vo_driver.py --predictor runs/h4/run/best.pt [--envs 1024] [--steps 15]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


class _Constant:
    """A driver that commands 0.5 m/s ahead everywhere (sim cost only)."""

    wants_footprints = False

    def __init__(self, envs: int) -> None:
        self.cmd = np.tile([0.5, 0.0, 0.0], (envs, 1))

    def reset(self, mask, rng) -> None:
        pass

    def act(self, obs, rng):
        return self.cmd

    def get_state(self) -> dict:
        return {}

    def set_state(self, state) -> None:
        pass


def main() -> None:
    import torch

    from vopdata.collectors.sim.arena import build_arena
    from vopdata.collectors.sim.drivers import VODriver, VODriverParams
    from vopdata.collectors.sim.env import SimEnvs
    from vopdata.collectors.sim.scenario import load_scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predictor", required=True, help="checkpoint, export, gt or baseline:NAME")
    ap.add_argument("--scenario", default="training")
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=15, help="timed steps of each kind")
    ap.add_argument("--warmup", type=int, default=3, help="untimed steps first")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    arena = build_arena(sc)
    vo = VODriver(VODriverParams(args.predictor), args.envs, sc.dt, sc.robot.radius)
    torch.set_num_threads(args.threads)  # after the driver, which sets one thread
    env_vo = SimEnvs(sc, args.envs, 0, vo, arena=arena)
    env_sim = SimEnvs(sc, args.envs, 0, _Constant(args.envs), arena=arena)
    env_vo.start()
    env_sim.start()
    pred = getattr(vo.source, "predictor", None)
    for _ in range(args.warmup):
        env_vo.step()
        env_sim.step()
    t_vo, t_pred, t_sim = [], [], []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        env_vo.step()
        t1 = time.perf_counter()
        if pred is not None:
            h = vo.source.history
            pred.predict(h.scans, h.poses)
        t2 = time.perf_counter()
        env_sim.step()
        t3 = time.perf_counter()
        t_vo.append(t1 - t0)
        t_pred.append(t2 - t1)
        t_sim.append(t3 - t2)
    m_vo, m_pred, m_sim = (float(np.median(x)) for x in (t_vo, t_pred, t_sim))
    res = {
        "predictor": args.predictor,
        "scenario": sc.name,
        "envs": args.envs,
        "steps": args.steps,
        "threads": args.threads,
        "vo_step_s": m_vo,
        "predict_s": m_pred,
        "sim_step_s": m_sim,
        "vo_us_per_env_step": 1e6 * m_vo / args.envs,
        "predict_plus_sim_us_per_env_step": 1e6 * (m_pred + m_sim) / args.envs,
        "ratio": m_vo / (m_pred + m_sim),
    }
    if args.json:
        print(json.dumps(res))
        return
    print(f"{sc.name}, {args.envs} envs, {args.steps} steps, medians, torch threads {args.threads}")
    print(
        f"  vo step (driver + sim)  {m_vo * 1e3:9.1f} ms  {res['vo_us_per_env_step']:8.1f} us/env-step"
    )
    print(f"  predict alone           {m_pred * 1e3:9.1f} ms")
    print(f"  sim step alone          {m_sim * 1e3:9.1f} ms")
    print(f"  ratio vo / (predict + sim) = {res['ratio']:.3f}  (target <= 1.15)")


if __name__ == "__main__":
    main()
