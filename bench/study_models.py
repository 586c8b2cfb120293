"""The model study of issue 16: the paper's VOP-Net against ``vopnet-static`` and the baselines.

One command prints the issue's table on the CPU recipe's held-out test set::

    python bench/study_models.py --out runs/model_study            # ~2 h 20 min on 2 cores
    python bench/study_models.py --out runs/smoke --smoke          # a few minutes, smoke only

Rows (each a ``vopdata train`` run on the recipe's data, evaluated with ``vopdata eval``):

=========================  ========================================  ========  =====
row                        flags                                     budget    seeds
=========================  ========================================  ========  =====
paper T=5                  ``--model vopnet``                        headline  all
paper T=1                  ``--model vopnet --history 1``            headline  first
variant T=5                ``--model vopnet-static``                 headline  first
variant T=5 + ego          ``... --ego-motion``                      headline  all
variant T=1                ``... --history 1``                       headline  first
variant T=5 + ego, 50 %    ``... --ego-motion --fraction 0.5``       headline  first
variant T=5, gain 100      ``... --temporal-gain 100``               headline  first
variant T=5 + augment      ``... --augment rotate,mirror``           ablation  first
baselines 2 and 3          ``vopdata eval --baselines``              -         -
=========================  ========================================  ========  =====

(Ego-motion at T = 1 has no previous frame to warp, so that row is left out.) The headline
budget (``--minutes``, default 24) and the ablation budget (``--ablation-minutes``, default 12)
are wall-clock training minutes per run; ablation rows are marked in the table. Rows with
several seeds (``--seeds``, default 0,1) print their mean and spread (max - min), so a
difference of 0.005 can be told from noise. ``--variant-flags`` adds flags to every variant run
(for instance ``--augment rotate,mirror``), ``--compile`` trains every run through
``torch.compile``.

Columns: test IoU, MSE, FS, FU overall, IoU where the nearest obstacle moves (``by_dominant``
``moving``) and IoU within 0.5 m of the nearest obstacle (``by_distance`` ``<0.5m``).

Runs are pooled ``--parallel`` (default 2) at a time (the next starts when one ends) with ``--threads`` (default 1) each, so two
runs share the two cores as in ``bench/study_cpu_recipe.py``. The study resumes after a kill:
collections are kept, a run whose log has ended with the same budget and seed is reused, a run
that was killed resumes from its ``last.pt`` (the trainer does that for the same command), and
an evaluation is recomputed only with ``--reeval``. ``--rows`` trains some rows only and
``--train-only`` stops before the evaluations, so a study can run in parts (one per core with
``--parallel 1``); a last run without them evaluates every row and prints the table. The text
also goes to ``OUT/study.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_cpu_recipe import (  # noqa: E402 - the sibling study's helpers
    REPO,
    SPLITS,
    Stages,
    collect_cmd,
    evaluate_run,
    fmt,
    read_log,
    run_finished,
    table,
    write_report,
)

BASELINE_LABELS = {"cluster": "Baseline 2: cluster-track-VO", "static": "Baseline 3: static world"}
# A recipe small enough for a smoke run: same scenario and flags, far fewer samples.
SMOKE_COLLECT = {"train": (4, 8), "val": (1, 8), "test": (2, 8)}  # split: (shards, envs)


@dataclass(frozen=True)
class Row:
    """One trained row of the table.

    Attributes:
        key: run folder prefix. label: table label. model: ``--model`` NAME.
        flags: other ``vopdata train`` flags. ablation: trained on the ablation budget.
        all_seeds: trained with every ``--seeds`` (else the first only).
    """

    key: str
    label: str
    model: str
    flags: tuple[str, ...]
    ablation: bool
    all_seeds: bool


ROWS = (
    Row("paper-t5", "VOP-Net (paper) T=5", "vopnet", (), False, True),
    # T = 1 rows get the headline budget: T = 5 against T = 1 is the question, and a
    # shorter T = 1 run would confound the history with the budget.
    Row("paper-t1", "VOP-Net (paper) T=1", "vopnet", ("--history", "1"), False, False),
    Row("static-t5", "vopnet-static T=5", "vopnet-static", (), False, False),
    # The best variant, so its seeds are all run: ego-motion was worth +0.04 IoU to the paper's
    # model in bench/study_cpu_recipe.py, the largest gain measured before this study.
    Row(
        "static-t5-ego",
        "vopnet-static T=5 + ego-motion",
        "vopnet-static",
        ("--ego-motion",),
        False,
        True,
    ),  # fmt: skip
    Row("static-t1", "vopnet-static T=1", "vopnet-static", ("--history", "1"), False, False),
    Row(
        "static-t5-ego-half",
        "vopnet-static T=5 + ego-motion, 50% of train shards",
        "vopnet-static",
        ("--ego-motion", "--fraction", "0.5"),
        False,
        False,
    ),  # fmt: skip
    Row(
        "static-t5-gain",
        "vopnet-static T=5, temporal gain 100",
        "vopnet-static",
        ("--temporal-gain", "100"),
        False,
        False,
    ),  # fmt: skip
    Row(
        "static-t5-aug",
        "vopnet-static T=5 + augment rotate,mirror",
        "vopnet-static",
        ("--augment", "rotate,mirror"),
        True,
        False,
    ),  # fmt: skip
)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("runs/model_study"),
                   help="study folder: data/, runs/, eval/, logs/, study.md (default runs/model_study)")  # fmt: skip
    p.add_argument("--recipe", type=Path, default=REPO / "datasets" / "cpu_recipe.yaml",
                   help="recipe of collections and train config (default datasets/cpu_recipe.yaml)")  # fmt: skip
    p.add_argument("--minutes", type=float, default=24.0,
                   help="training minutes of a headline run (default 24)")  # fmt: skip
    p.add_argument("--ablation-minutes", type=float, default=12.0,
                   help="training minutes of an ablation run (default 12)")  # fmt: skip
    p.add_argument("--seeds", default="0,1",
                   help="comma-separated seeds of the multi-seed rows (default 0,1)")  # fmt: skip
    p.add_argument("--parallel", type=int, default=2, help="runs at a time (default 2)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads per run (default 1)")  # fmt: skip
    p.add_argument("--workers", type=int, default=2,
                   help="cap on the collector's worker processes (default 2)")  # fmt: skip
    p.add_argument("--variant-flags", default="",
                   help="extra `vopdata train` flags of every vopnet-static run (default none)")  # fmt: skip
    p.add_argument("--compile", action="store_true",
                   help="train every run with --compile (default off)")  # fmt: skip
    p.add_argument("--smoke", action="store_true",
                   help="a tiny collection and budget that only show the command works end to end")  # fmt: skip
    p.add_argument("--reeval", action="store_true", help="recompute existing evaluations")
    p.add_argument("--rows", default=None,
                   help="comma-separated row keys to train (default all): to run the study in "
                   "parts, for instance one part per core with --parallel 1")  # fmt: skip
    p.add_argument("--train-only", action="store_true",
                   help="stop after training (a last run without it evaluates and prints)")  # fmt: skip
    args = p.parse_args(argv)
    for name in ("minutes", "ablation_minutes"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            p.error(f"--{name.replace('_', '-')}: must be > 0, got {v}")
    try:
        args.seed_list = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        p.error(f"--seeds: expected comma-separated integers, got {args.seeds!r}")
    if not args.seed_list:
        p.error("--seeds: needs at least one seed")
    keys = [r.key for r in ROWS]
    args.row_keys = keys if args.rows is None else [k for k in args.rows.split(",") if k]
    bad = sorted(set(args.row_keys) - set(keys))
    if bad or not args.row_keys:
        p.error(f"--rows: unknown or no row key(s) {', '.join(bad)}; known: {', '.join(keys)}")
    if args.parallel < 1 or args.threads < 1 or args.workers < 1:
        p.error("--parallel, --threads and --workers must be >= 1")
    return args


def smoke_recipe(recipe: dict) -> dict:
    """The recipe with every collection cut to :data:`SMOKE_COLLECT` (and short warm-ups)."""
    out = json.loads(json.dumps(recipe))
    for split, (shards, envs) in SMOKE_COLLECT.items():
        sec = out["collect"][split]
        sec.update(shards=shards, envs=envs, warmup_steps=20)
        sec["chain_shards"] = 1
    out["train"]["eval_every"] = 50
    return out


def plan(args) -> list[tuple[Row, int, float]]:
    """(row, seed, minutes) of every training run, headline runs first."""
    runs = []
    for row in ROWS:
        seeds = args.seed_list if row.all_seeds else args.seed_list[:1]
        minutes = args.ablation_minutes if row.ablation else args.minutes
        runs += [(row, seed, minutes) for seed in seeds]
    return sorted(runs, key=lambda r: r[0].ablation)


def metrics_of(ev: dict) -> dict[str, float | None]:
    """The table's columns from a ``vopdata eval --json`` result (or a baseline's part)."""
    moving = ev.get("by_dominant", {}).get("moving", {})
    close = ev.get("by_distance", {}).get("<0.5m", {})
    return {
        "iou": ev["iou"],
        "mse": ev["mse"],
        "fs": ev["fs"],
        "fu": ev["fu"],
        "iou_moving": moving.get("iou"),
        "iou_close": close.get("iou"),
    }


COLUMNS = ("iou", "mse", "fs", "fu", "iou_moving", "iou_close")


def summarise(per_seed: list[dict]) -> list[str]:
    """Cells: the value, or ``mean ± spread/2 (n seeds)`` over seeds."""
    cells = []
    for c in COLUMNS:
        vals = [m[c] for m in per_seed if m[c] is not None]
        if not vals:
            cells.append("-")
        elif len(vals) == 1:
            cells.append(fmt(vals[0]))
        else:
            spread = max(vals) - min(vals)
            cells.append(f"{statistics.fmean(vals):.4f} (spread {spread:.4f})")
    return cells


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out = args.out.resolve()
    recipe_path = args.recipe.resolve()
    recipe = yaml.safe_load(recipe_path.read_text())
    if args.smoke:
        recipe = smoke_recipe(recipe)
    train_cfg = {**dict(recipe.get("train", {})), "num_threads": args.threads}
    data = {s: out / "data" / s for s in SPLITS}
    logs, evdir = out / "logs", out / "eval"
    evdir.mkdir(parents=True, exist_ok=True)
    config_path = out / "train_config.yaml"
    config_path.write_text(yaml.safe_dump({"train": train_cfg}, sort_keys=False))
    stages = Stages()
    t_all = time.perf_counter()
    kind = "SMOKE RUN (tiny data and budget; not the study's result)" if args.smoke else "study"
    print(f"{kind}: recipe {recipe_path}, headline {args.minutes:g} min, ablation "
          f"{args.ablation_minutes:g} min, seeds {args.seed_list}, out {out}")  # fmt: skip

    # ---- 1. collect (kept once complete)
    for s in SPLITS:
        cmd = collect_cmd(recipe, s, data[s], args.workers)
        if (data[s] / ".study_complete").exists():
            stages.skip(f"collect {s}")
            continue
        stages.run(f"collect {s}", cmd, logs / f"collect_{s}.log")
        (data[s] / ".study_complete").write_text(shlex.join(cmd) + "\n")

    # ---- 2. train, --parallel at a time (a killed run resumes from its last.pt)
    runs = plan(args)
    todo = []
    for row, seed, minutes in (r for r in runs if r[0].key in args.row_keys):
        name = f"{row.key}-s{seed}"
        run_dir = out / "runs" / name
        done = run_finished(read_log(run_dir / "log.jsonl"), minutes, seed)
        if done and (run_dir / "best.pt").exists() and (run_dir / "result.json").exists():
            stages.skip(f"train {name}")
            continue
        cmd = ["vopdata", "train", str(data["train"]), "--val", str(data["val"]),
               "--out", str(run_dir), "--config", str(config_path), "--model", row.model,
               "--time-budget", f"{minutes:g}", "--seed", str(seed), *row.flags, "--json"]  # fmt: skip
        if row.model == "vopnet-static":
            cmd += shlex.split(args.variant_flags)
        if args.compile:
            cmd.append("--compile")
        todo.append((f"train {name}", cmd, logs / f"train_{name}.log"))

    def keep_result(i: int, stdout: str) -> None:
        run_dir = out / "runs" / todo[i][0].removeprefix("train ")
        (run_dir / "result.json").write_text(stdout.strip().splitlines()[-1] + "\n")

    stages.run_pool(todo, args.parallel, on_done=keep_result)
    if args.train_only:
        print(f"trained {', '.join(args.row_keys)}; --train-only: no evaluation", flush=True)
        return 0

    # ---- 3. evaluate on the held-out test set (the baselines once, on the same samples)
    evals: dict[str, dict] = {}
    first = f"{ROWS[0].key}-s{args.seed_list[0]}"
    for row, seed, _ in runs:
        name = f"{row.key}-s{seed}"
        evals[name] = evaluate_run(stages, out, name, data["test"], baselines=name == first,
                                   reeval=args.reeval)  # fmt: skip
    total_s = time.perf_counter() - t_all

    # ---- 4. the table
    head = ["model", "budget", "seeds", "IoU", "MSE", "FS", "FU", "IoU moving", "IoU <0.5 m"]
    rows = []
    for row in ROWS:
        seeds = args.seed_list if row.all_seeds else args.seed_list[:1]
        per_seed = [metrics_of(evals[f"{row.key}-s{s}"]) for s in seeds]
        minutes = args.ablation_minutes if row.ablation else args.minutes
        budget = f"{minutes:g} min" + (" (ablation)" if row.ablation else "")
        rows.append([row.label, budget, ",".join(map(str, seeds)), *summarise(per_seed)])
    for b, label in BASELINE_LABELS.items():
        rows.append([label, "-", "-", *summarise([metrics_of(evals[first]["baselines"][b])])])
    md = [f"# Model study{' - SMOKE RUN, not a result' if args.smoke else ''} "
          f"({time.strftime('%Y-%m-%d %H:%M')})", "",
          f"Recipe `{recipe_path.name}`{' cut to a smoke size' if args.smoke else ''}; test set "
          f"{evals[first]['samples']} samples; checkpoints = best.pt; {args.threads} thread(s) "
          f"per run, {args.parallel} runs at a time; variant flags: "
          f"{args.variant_flags or 'none'}; compile: {args.compile}.", "",
          table(head, rows), ""]  # fmt: skip
    per_seed = {n: metrics_of(ev) for n, ev in evals.items()}

    def seen(name: str) -> list[str]:
        # Samples and steps in the budget: the models' step costs differ, so this differs too.
        res = json.loads((out / "runs" / name / "result.json").read_text())
        return [f"{res.get('samples_seen', 0):,}", str(res.get("step", "-"))]

    md += ["Per run:", "", table(["run", *COLUMNS, "samples seen", "steps"],
           [[n, *(fmt(m[c]) for c in COLUMNS), *seen(n)] for n, m in per_seed.items()]),
           ""]  # fmt: skip
    write_report(out, md, stages, total_s)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
