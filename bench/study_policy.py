"""The policy ablation (issue 23, item 5), after the paper's: five PPO policies, one budget each.

Trains, with ``examples/train_policy.py`` (SB3 PPO on the training arena's vector env), the
paper's five policies for the same wall-clock budget (``--minutes``):

* ``basic``: the sim's vector, the env's reward (no VOP input, no r_VO);
* ``input``: vector + the VOP-Net's predicted region, the env's reward;
* ``reward``: the sim's vector, the env's reward + r_VO of the predicted region;
* ``vopnav``: vector + region, reward + r_VO (VOP-Nav);
* ``gt``: vector + the exact region, reward + r_VO of it (GT-VOP-Nav).

Each is saved as TorchScript, rolled out through ``vopdata collect sim --driver POLICY.pt
[--predictor P | gt]`` in every scenario (one chain of whole episodes, the scenarios' own
episode limits, as ``bench/study_online.py`` does), and scored by ``vopdata eval``'s navigation
outcomes. The trainings run ``--parallel`` at a time with one torch thread each, so the budget
is wall-clock time on a shared machine: the table gives each policy's env-steps and updates.
A wall-clock budget is not deterministic (the steps that fit vary from run to run); the
rollouts of a saved policy are.

    python bench/study_policy.py --predictor RUN/best.pt --out runs/ablation --minutes 20
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_online import PAPER_NAV, SCENARIOS, _fmt, run_row  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
VARIANTS = ("basic", "input", "reward", "vopnav", "gt")
NAMES = {"basic": "Basic", "input": "only input", "reward": "only reward",
         "vopnav": "VOP-Nav", "gt": "GT-VOP-Nav"}  # fmt: skip


def _train(args: tuple) -> dict:
    """Train one variant (or reuse its saved result); returns train_policy's JSON."""
    variant, out, predictor, minutes, ppo = args
    done = Path(out) / variant / "train.json"
    if done.is_file():
        return json.loads(done.read_text())
    done.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, str(REPO / "examples" / "train_policy.py"), "--variant", variant,
           "--minutes", str(minutes), "--out", str(done.parent / "policy.pt"), "--json", *ppo]  # fmt: skip
    if variant not in ("basic", "gt"):
        cmd += ["--predictor", predictor]
    p = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if p.returncode != 0:
        sys.exit(f"training {variant} failed (exit {p.returncode}):\n{p.stderr[-2000:]}")
    res = json.loads(p.stdout.strip().splitlines()[-1])
    done.write_text(json.dumps(res))
    return res


def _rollout(args: tuple) -> dict:
    """Roll one policy out in one scenario; returns study_online's row."""
    variant, scenario, out, predictor, envs, shards, seed = args
    pred = {"basic": None, "reward": None, "gt": "gt"}.get(variant, predictor)
    folder = Path(out) / variant / scenario
    return run_row(scenario, NAMES[variant], folder, envs, shards, seed,
                   driver=str(Path(out) / variant / "policy.pt"), predictor=pred,
                   scored="baseline:static", online=False)  # fmt: skip


def table(rows: list[dict], trained: dict[str, dict]) -> str:
    """Navigation outcomes per scenario and policy, the paper's Basic and VOP-Nav beside them."""
    out = [
        "| scenario | policy | env-steps trained | whole (cut) | success % | collision % | "
        "timeout % | v_mean | v_peak |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    by_name = {NAMES[v]: v for v in VARIANTS}
    for sc in dict.fromkeys(r["scenario"] for r in rows):
        for r in (r for r in rows if r["scenario"] == sc):
            n, t = r["navigation"], trained[by_name[r["driver"]]]
            out.append(
                f"| {sc} | {r['driver']} | {t['env_steps']} | {n['episodes']} ({n['cut']}) | "
                f"{_fmt(n['success'])} | {_fmt(n['collision'])} | {_fmt(n['timeout'])} | "
                f"{_fmt(n['v_mean'])} | {_fmt(n['v_peak'])} |"
            )
        if sc in PAPER_NAV:
            for who, (s, c, t_) in zip(("Basic", "VOP-Nav"), PAPER_NAV[sc], strict=True):
                out.append(f"| {sc} | paper: {who} | | | {s} | {c} | {t_} | | |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predictor", required=True, help="the VOP-Net the policies read")
    ap.add_argument("--out", required=True)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--minutes", type=float, default=20.0, help="wall-clock budget per policy")
    ap.add_argument("--parallel", type=int, default=len(VARIANTS),
                    help="trainings (then rollouts) at a time")  # fmt: skip
    ap.add_argument("--ppo-envs", type=int, default=16)
    ap.add_argument("--n-steps", type=int, default=128, help="PPO steps per env per update")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--envs", type=int, default=64, help="rollout envs")
    ap.add_argument("--shards", type=int, default=16, help="48-step rollout shards of one chain")
    ap.add_argument("--rollout-parallel", type=int, default=2, help="rollouts at a time")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    variants = [v for v in args.variants.split(",") if v]
    for v in variants:
        if v not in VARIANTS:
            raise SystemExit(f"--variants: unknown {v!r} (from {', '.join(VARIANTS)})")
    pred = str(Path(args.predictor).resolve())
    ppo = ["--envs", str(args.ppo_envs), "--n-steps", str(args.n_steps), "--batch-size",
           str(args.batch_size), "--epochs", str(args.epochs), "--seed", str(args.seed)]  # fmt: skip
    t0 = time.perf_counter()
    jobs = [(v, args.out, pred, args.minutes, ppo) for v in variants]
    with ThreadPoolExecutor(args.parallel) as pool:  # each training is its own process already
        trained = dict(zip(variants, pool.map(_train, jobs), strict=True))
    t1 = time.perf_counter()
    scenarios = [s for s in args.scenarios.split(",") if s]
    work = [(v, sc, args.out, pred, args.envs, args.shards, args.seed)
            for sc in scenarios for v in variants]  # fmt: skip
    with ProcessPoolExecutor(args.rollout_parallel) as pool:
        rows = list(pool.map(_rollout, work))
    t2 = time.perf_counter()
    meta = {"minutes": args.minutes, "parallel": args.parallel, "ppo": ppo, "predictor": pred,
            "envs": args.envs, "shards": args.shards, "train_wall_s": t1 - t0,
            "rollout_wall_s": t2 - t1}  # fmt: skip
    Path(args.out, "ablation.json").write_text(
        json.dumps({"meta": meta, "trained": trained, "rows": rows}, indent=1)
    )
    print(table(rows, trained))
    print(f"\ntrainings {t1 - t0:.0f} s wall ({args.parallel} at a time); rollouts {t2 - t1:.0f} s")


if __name__ == "__main__":
    main()
