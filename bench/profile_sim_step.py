"""Per-stage profile of one sim step (issue 26): ``SimEnvs.step`` with the basic driver, in µs
per env-step, under cProfile with CPU time, after an unprofiled run of the same length.

    python bench/profile_sim_step.py training uniform 1024 10 auto     # the analytic LiDAR
    python bench/profile_sim_step.py training uniform 1024 10 mujoco   # MuJoCo's rays

Arguments: scenario (name or recipe path), initial curriculum level (``uniform`` or an int),
envs, steps, LiDAR back end (``VOPDATA_LIDAR``).
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import os
import pstats
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("level")
    ap.add_argument("envs", type=int)
    ap.add_argument("steps", type=int)
    ap.add_argument("backend", choices=("auto", "mujoco"))
    ap.add_argument("--top", type=int, default=18, help="rows of the profile to print")
    a = ap.parse_args()
    os.environ["VOPDATA_LIDAR"] = a.backend  # read when the env builds its Lidar
    from vopdata.collectors.sim.drivers import BasicDriver
    from vopdata.collectors.sim.env import SimEnvs
    from vopdata.collectors.sim.scenario import load_scenario

    sc = load_scenario(a.scenario)
    level = a.level if a.level == "uniform" else int(a.level)
    sc = dataclasses.replace(sc, curriculum=dataclasses.replace(sc.curriculum, initial_level=level))
    E, n = a.envs, a.steps
    env = SimEnvs(sc, E, 0, BasicDriver(E, sc.dt))
    env.start()
    for _ in range(5):  # numba loads and first-touch memory out of the figures
        env.step()
    c0 = time.process_time()
    for _ in range(n):
        env.step()
    plain = (time.process_time() - c0) / (n * E) * 1e6
    prof = cProfile.Profile(time.process_time)
    prof.enable()
    for _ in range(n):
        env.step()
    prof.disable()
    # {(file, line, name): (calls, ncalls, tottime, cumtime, callers)}
    stats = pstats.Stats(prof).stats
    rows = sorted(((v[2], v[3], f"{k[0].split('/')[-1]}:{k[2]}", v[1]) for k, v in stats.items()),
                  reverse=True)  # fmt: skip
    print(f"{a.scenario} level {a.level} E={E} backend={a.backend}: unprofiled step "
          f"{plain:.1f} µs/env-step; profiled (tottime, cumtime) µs/env-step:")  # fmt: skip
    for tt, ct, name, calls in rows[: a.top]:
        print(
            f"  {1e6 * tt / (n * E):6.2f} {1e6 * ct / (n * E):6.2f}  {calls // n:6d}/step  {name}"
        )


if __name__ == "__main__":
    main()
