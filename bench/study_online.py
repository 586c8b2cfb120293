"""The closed-loop study (issue 23, item 4): drivers x scenarios, navigation outcomes and the
online prediction quality, beside the paper's numbers.

For every scenario and driver it collects one chain of whole episodes (``--shards`` shards of
``--envs`` envs x 48 steps, no warm-up, so every episode but the last of each env is whole, at
the scenario's own episode limit), labels it, and runs ``vopdata eval ... --online`` on it:

* the five navigation columns (success, collision, timeout %, v_mean and v_peak of successful
  episodes, m/s) with the whole- and cut-episode counts;
* the online IoU / MSE / FS / FU of the driver's own predictor on the states of its successful
  episodes between 5 % and 95 % of their progress (for ``vo`` + a model: exactly the
  predictions the robot saw; for ``basic`` and ``vo`` + ``gt``, whose own region is not a
  prediction, the first ``--model`` is scored on their states, or ``baseline:static`` without
  one: the ``scored`` column says which).

Drivers: ``basic``, ``gt``, ``baseline:static``, ``baseline:cluster`` and ``NAME=PATH`` models
(``--model``, repeatable). The issue's full size is >= 500 whole episodes per scenario and
driver (e.g. ``--envs 64 --shards 60``); reduced runs say so.

    python bench/study_online.py --out runs/study --model mine=RUN/best.pt --envs 32 --shards 20
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

SCENARIOS = ("training", "forest", "office", "square", "slow")
SOURCES = ("gt", "baseline:static", "baseline:cluster")

# The paper's numbers (its robot is a legged one in Isaac Gym, its crowds its own).
PAPER_ONLINE = {  # VOP-Net online: IoU, MSE, FS %, FU %
    "training": (0.7005, 0.2972, 16.49, 10.21),
    "forest": (0.6883, 0.5581, 13.28, 16.22),
    "office": (0.7792, 0.1667, 8.52, 8.61),
    "square": (0.5520, 0.5368, 23.92, 14.44),
    "slow": (0.7891, 0.2309, 8.07, 10.12),
}
PAPER_NAV = {  # success / collision / timeout %, Basic then VOP-Nav
    "training": ((63.76, 35.31, 0.93), (78.35, 18.91, 2.74)),
    "forest": ((83.55, 16.34, 0.11), (94.48, 5.42, 0.10)),
    "office": ((56.65, 42.75, 0.60), (81.12, 14.93, 3.95)),
    "square": ((66.66, 32.79, 0.55), (83.67, 15.67, 0.65)),
    "slow": ((89.72, 9.92, 0.36), (92.24, 6.08, 1.69)),
}


def run_row(scenario: str, name: str, folder: Path, envs: int, shards: int, seed: int, *,
            driver: str, predictor: str | None, scored: str, online: bool = True) -> dict:  # fmt: skip
    """Collect, label and evaluate one (scenario, driver) into ``folder``; returns the row.

    Args:
        driver: ``basic``, ``vo`` or a policy's TorchScript file (``--driver``).
        predictor: its ``--predictor`` (the vo driver's region source, the policy's VOP-Net).
        scored: the predictor whose online metrics are reported on the rollouts' states.
        online: score only the windowed states of successful episodes (else every sample).
    """
    from vopdata.collectors.sim.collect import CollectConfig, collect
    from vopdata.evaluate import evaluate

    t0 = time.perf_counter()
    cfg = CollectConfig(scenario=scenario, out=str(folder), shards=shards, envs=envs, steps=48,
                        seed=seed, chain_shards=shards, warmup_steps=0, driver=driver,
                        predictor=predictor, progress=False)  # fmt: skip
    res = collect(cfg)
    t1 = time.perf_counter()
    ev = evaluate(scored, [folder], online=online, device="cpu")
    t2 = time.perf_counter()
    return {
        "scenario": scenario,
        "driver": name,
        "scored": scored,
        "navigation": ev["navigation"].get(scenario, ev["navigation"]["all"]),
        "online": {k: ev[k] for k in ("iou", "mse", "fs", "fu", "samples")},
        "env_steps": res.env_steps,
        "collect_s": t1 - t0,
        "eval_s": t2 - t1,
    }


def _job(args: tuple) -> dict:
    """One (scenario, driver) of the study: ``basic`` or ``vo`` + a region source."""
    scenario, name, source, scored, out, envs, shards, seed = args
    folder = Path(out) / scenario / name.replace(":", "_")
    basic = source == "basic"
    return run_row(scenario, name, folder, envs, shards, seed, driver="basic" if basic else "vo",
                   predictor=None if basic else source, scored=scored)  # fmt: skip


def _fmt(x, p=2):
    return "n/a" if x is None else f"{x:.{p}f}"


def table(rows: list[dict]) -> str:
    """A markdown table of the rows, the paper's numbers beside each scenario's first rows."""
    out = [
        "| scenario | driver | whole (cut) | success % | collision % | timeout % | v_mean | "
        "v_peak | scored | online samples | IoU | MSE | FS % | FU % |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for sc in dict.fromkeys(r["scenario"] for r in rows):
        for r in (r for r in rows if r["scenario"] == sc):
            n, o = r["navigation"], r["online"]
            out.append(
                f"| {sc} | {r['driver']} | {n['episodes']} ({n['cut']}) | {_fmt(n['success'])} | "
                f"{_fmt(n['collision'])} | {_fmt(n['timeout'])} | {_fmt(n['v_mean'])} | "
                f"{_fmt(n['v_peak'])} | {r['scored']} | {o['samples']} | {o['iou']:.4f} | "
                f"{o['mse']:.4f} | {100 * o['fs']:.2f} | {100 * o['fu']:.2f} |"
            )
        if sc in PAPER_NAV:
            (b, v), on = PAPER_NAV[sc], PAPER_ONLINE[sc]
            out.append(f"| {sc} | paper: Basic | | {b[0]} | {b[1]} | {b[2]} | | | | | | | | |")
            out.append(
                f"| {sc} | paper: VOP-Nav | | {v[0]} | {v[1]} | {v[2]} | | | VOP-Net | | "
                f"{on[0]} | {on[1]} | {on[2]} | {on[3]} |"
            )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--drivers", default="basic," + ",".join(SOURCES),
                    help="comma-separated from basic, gt, baseline:static, baseline:cluster")  # fmt: skip
    ap.add_argument("--model", action="append", default=[], metavar="NAME=PATH",
                    help="a checkpoint or export driving vo (repeatable)")  # fmt: skip
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--shards", type=int, default=60, help="48-step shards of one chain")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--parallel", type=int, default=1, help="jobs at a time (processes)")
    ap.add_argument("--with", dest="earlier", action="append", default=[], metavar="STUDY.json",
                    help="print an earlier run's rows in the table too (same sizes)")  # fmt: skip
    args = ap.parse_args()
    models = [tuple(m.split("=", 1)) for m in args.model]
    for m in models:
        if len(m) != 2:
            raise SystemExit("--model: NAME=PATH")
    first = models[0][1] if models else "baseline:static"
    jobs = []
    for sc in args.scenarios.split(","):
        for d in [d for d in args.drivers.split(",") if d]:
            if d != "basic" and d not in SOURCES:
                raise SystemExit(f"--drivers: unknown {d!r}")
            scored = first if d in ("basic", "gt") else d
            jobs.append((sc, d if d == "basic" else f"vo+{d}", d, scored))
        for name, path in models:
            p = str(Path(path).resolve())
            jobs.append((sc, f"vo+{name}", p, p))
    work = [(sc, n, s, q, args.out, args.envs, args.shards, args.seed) for sc, n, s, q in jobs]
    t0 = time.perf_counter()
    if args.parallel > 1:
        with ProcessPoolExecutor(args.parallel) as pool:
            rows = list(pool.map(_job, work))
    else:
        rows = [_job(w) for w in work]
    wall = time.perf_counter() - t0
    Path(args.out).mkdir(parents=True, exist_ok=True)
    meta = {"envs": args.envs, "shards": args.shards, "seed": args.seed, "wall_s": wall,
            "models": dict(models)}  # fmt: skip
    (Path(args.out) / "study.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    earlier = [r for f in args.earlier for r in json.loads(Path(f).read_text())["rows"]]
    print(table(earlier + rows))
    print(
        f"\n{len(rows)} runs in {wall:.0f} s wall; {args.envs} envs x {args.shards} x 48 steps each"
    )


if __name__ == "__main__":
    main()
