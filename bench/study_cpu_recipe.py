"""The CPU recipe's accuracy study, end to end through the ``vopdata`` CLI.

Runs ``datasets/cpu_recipe.yaml`` (or ``--recipe``) and prints the issue's accuracy figures:

1. **collect** the recipe's three disjoint collections (train pool, val, held-out test) with
   ``vopdata collect sim`` (which labels them);
2. **train** four runs on the same data, seed and time budget (``--minutes``), changing one
   flag each: the full model (T = 5), ``--fraction 0.5`` (the 50%d study), ``--history 1``
   (baseline 1) and ``--ego-motion``;
3. **evaluate** each run's ``best.pt`` on the test set with ``vopdata eval --json``, the full
   model once more with ``--baselines`` (baseline 2, cluster-track-VO, and baseline 3, the
   static world, on the same samples);
4. **print** one table of IoU, MSE, FS and FU per model and baseline, the learning curves
   (val IoU against samples seen, from each ``RUN/log.jsonl``), the data-size comparison
   (full against 50%), breakdowns per curriculum level, clearance and dominant obstacle, and the
   wall time of every stage. The same text goes to ``OUT/study.md``.

SIGTERM (or Ctrl-C) ends the study and its jobs with it: each running job's process group
gets the same signal (a training saves ``last.pt`` and exits), and whatever is left after
``GRACE_S`` is killed; no training is left running. Rerun the same command to resume.

Stages whose outputs exist are reused: collection resumes (the collector is resumable), a
run whose ``log.jsonl`` has ended under the same budget is not retrained, and evaluations are
recomputed only with ``--reeval``. ``--parallel N`` trains N runs at a time (give each
``--threads 1`` on a machine with N cores, so that every run gets the same compute); the time
budget is wall clock, so runs that share cores see fewer samples.

    python bench/study_cpu_recipe.py --minutes 7 --out runs/cpu_study [--recipe FILE] [--workers 2]
    python bench/study_cpu_recipe.py --out runs/cpu_study --parallel 2 --threads 1   # 2 cores
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent

# (run name, extra `vopdata train` flags, table label)
RUNS = (
    ("full", [], "VOP-Net T=5 (full data)"),
    ("half", ["--fraction", "0.5"], "VOP-Net T=5, 50% of train shards"),
    ("t1", ["--history", "1"], "Baseline 1: VOP-Net T=1"),
    ("ego", ["--ego-motion"], "VOP-Net T=5 + ego-motion"),
)
BASELINE_LABELS = {
    "cluster": "Baseline 2: cluster-track-VO",
    "static": "Baseline 3: static world",
}
SPLITS = ("train", "val", "test")
GRACE_S = 30.0  # s a job has after the study's SIGTERM (a training saves last.pt) before SIGKILL


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=None,
                   help="training budget per run in minutes (default: the recipe's time_budget_min)")  # fmt: skip
    p.add_argument("--out", type=Path, default=Path("runs/cpu_study"),
                   help="study folder: data/, runs/, eval/, logs/, study.md")  # fmt: skip
    p.add_argument("--recipe", type=Path, default=REPO / "datasets" / "cpu_recipe.yaml")
    p.add_argument("--workers", type=int, default=2,
                   help="cap on the collector's worker processes")  # fmt: skip
    p.add_argument("--seed", type=int, default=None,
                   help="training seed of every run (default: the recipe's)")  # fmt: skip
    p.add_argument("--eval-every", type=int, default=None,
                   help="override the recipe's eval_every (more points on the learning curve)")  # fmt: skip
    p.add_argument("--val-max-samples", type=int, default=None,
                   help="override the recipe's val_max_samples (cheaper validations)")  # fmt: skip
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads per training (TrainConfig.num_threads; default: cores)")  # fmt: skip
    p.add_argument("--parallel", type=int, default=1,
                   help="training runs at a time (default 1)")  # fmt: skip
    p.add_argument("--reeval", action="store_true", help="recompute existing evaluations")
    args = p.parse_args(argv)
    if args.minutes is not None and not (math.isfinite(args.minutes) and args.minutes > 0):
        p.error(f"--minutes: must be > 0, got {args.minutes}")
    if args.workers < 1:
        p.error(f"--workers: must be >= 1, got {args.workers}")
    if args.parallel < 1:
        p.error(f"--parallel: must be >= 1, got {args.parallel}")
    return args


class Terminated(SystemExit):
    """SIGTERM reached the study; it exits with status 128 + 15, as the signal would."""


def _on_sigterm(signum, frame):
    raise Terminated(128 + signum)


def end_jobs(procs: list[subprocess.Popen], sig: int, grace_s: float) -> None:
    """End jobs started in their own sessions: ``sig`` to each one's process group, up to
    ``grace_s`` to exit, then SIGKILL to the groups (children they left included)."""
    for p in procs:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, sig)
    deadline = time.monotonic() + grace_s
    for p in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
    for p in procs:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        p.wait()


class Stages:
    """Wall time of each stage, in the order run."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, float, str]] = []

    def run(self, name: str, cmd: list[str], log: Path, stdout: Path | None = None) -> str:
        """Run ``cmd``; stderr (and stdout unless captured) to ``log``; returns stdout text."""
        (out,) = self.run_many([(name, cmd, log)])
        if stdout is not None:
            stdout.write_text(out)
        return out

    def run_many(self, jobs: list[tuple[str, list[str], Path]]) -> list[str]:
        """Run (name, cmd, log) jobs at the same time; returns their stdout texts in order."""
        return self.run_pool(jobs, len(jobs))

    def run_pool(self, jobs: list[tuple[str, list[str], Path]], parallel: int,
                 on_done=None) -> list[str]:  # fmt: skip
        """Run (name, cmd, log) jobs, ``parallel`` at a time; returns their stdouts in order.

        ``on_done(i, stdout)`` runs as each job succeeds, so its results are kept even when a
        later job fails (the study then exits once the others have ended).

        A job starts as soon as a running one ends, so a short run never waits for a long one
        to free its core (runs of unequal budgets would otherwise idle a core).

        On SIGTERM or Ctrl-C the running jobs are ended with it (:func:`end_jobs`), then the
        study exits (SIGTERM: :class:`Terminated`, status 143).
        """
        pending, running, outs, failed = list(enumerate(jobs)), [], {}, []
        tag = "ran" if parallel == 1 or len(jobs) == 1 else f"ran ({parallel} at a time)"
        old = signal.signal(signal.SIGTERM, _on_sigterm)
        try:
            self._pool(pending, running, outs, failed, parallel, tag, on_done)
        except BaseException as exc:  # the study goes away: its jobs go with it
            ctrl_c = isinstance(exc, KeyboardInterrupt)
            why = "SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C" if ctrl_c else (
                type(exc).__name__)  # fmt: skip
            if running:
                names = ", ".join(j[1] for j in running)
                print(f"study: {why}: ending {names} (rerun to resume)", file=sys.stderr,
                      flush=True)  # fmt: skip
                end_jobs([j[5] for j in running], signal.SIGINT if ctrl_c else signal.SIGTERM,
                         GRACE_S)  # fmt: skip
            raise
        finally:
            signal.signal(signal.SIGTERM, old)
            for job in running:
                for f in job[4]:
                    f.close()
        if failed:
            sys.exit("\n".join(failed))
        return [outs[i] for i in range(len(jobs))]

    def _pool(self, pending, running, outs, failed, parallel, tag, on_done) -> None:
        """The loop of :meth:`run_pool`: ``running`` holds the jobs started and not ended."""
        while pending or running:
            while pending and len(running) < parallel:
                i, (name, cmd, log) = pending.pop(0)
                log.parent.mkdir(parents=True, exist_ok=True)
                print(f"[{time.strftime('%H:%M:%S')}] {name}: {shlex.join(cmd)}", flush=True)
                out = log.with_suffix(".stdout")
                # Files, not pipes: a pipe nobody reads while another job runs could fill.
                files = (open(log, "w"), open(out, "w"))  # noqa: SIM115 - closed when it ends
                # Its own session: the study's signal reaches the job's whole process tree.
                # Signals wait until the job is in `running`, so none is started and forgotten.
                mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT})
                try:
                    p = subprocess.Popen(cmd, stdout=files[1], stderr=files[0], text=True,
                                         cwd=REPO, start_new_session=True)  # fmt: skip
                    running.append((i, name, log, out, files, p, time.perf_counter()))
                finally:
                    signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            time.sleep(0.5)
            for job in [j for j in running if j[5].poll() is not None]:
                running.remove(job)
                i, name, log, out, files, p, t0 = job
                dt = time.perf_counter() - t0
                for f in files:
                    f.close()
                if p.returncode != 0:
                    # The others go on: a rerun of the study reuses every job that finished.
                    tail = (log.read_text() + out.read_text()).splitlines()[-15:]
                    failed.append(
                        f"{name} failed (exit {p.returncode}); see {log}:\n" + "\n".join(tail)
                    )
                    print(failed[-1], flush=True)
                    continue
                self.rows.append((name, dt, tag))
                print(f"[{time.strftime('%H:%M:%S')}] {name}: {dt:.0f} s", flush=True)
                outs[i] = out.read_text()
                if on_done is not None:
                    on_done(i, outs[i])

    def skip(self, name: str) -> None:
        self.rows.append((name, 0.0, "reused"))
        print(f"{name}: reused", flush=True)


def evaluate_run(stages: Stages, out: Path, name: str, test: Path, *, baselines: bool,
                 reeval: bool) -> dict:  # fmt: skip
    """``vopdata eval`` of run ``name``'s best.pt on ``test`` (kept in OUT/eval/NAME.json).

    An existing result is reused unless ``reeval``; ``baselines`` adds baselines 2 and 3.
    """
    path = out / "eval" / f"{name}.json"
    cmd = ["vopdata", "eval", str(out / "runs" / name / "best.pt"), str(test), "--json"]
    if baselines:
        cmd.append("--baselines")
    if path.exists() and not reeval:
        stages.skip(f"eval {name}")
    else:
        stages.run(f"eval {name}", cmd, out / "logs" / f"eval_{name}.log", stdout=path)
    return json.loads(path.read_text())


def collect_cmd(recipe: dict, split: str, out: Path, workers: int) -> list[str]:
    """``vopdata collect sim`` for one split of the recipe's ``collect`` section."""
    sec = recipe["collect"]
    flags = dict(sec[split])
    flags["workers"] = min(int(flags.get("workers", workers)), workers)
    cmd = ["vopdata", "collect", "sim", "--scenario", str(sec["scenario"]), "--out", str(out)]
    for key, value in flags.items():
        cmd += [f"--{key.replace('_', '-')}", str(value)]
    return cmd + ["--quiet"]


def read_log(path: Path) -> list[dict]:
    """The run's log records (none before it starts); a torn last line is skipped."""
    from vopdata.train.log import read_log as read_run_log

    return read_run_log(path) if path.exists() else []


def run_finished(log: list[dict], minutes: float, seed: int) -> bool:
    """Whether a run's log shows a finished run with this budget and seed."""
    starts = [r for r in log if r["event"] == "start"]
    ends = [r for r in log if r["event"] == "end"]
    if not starts or not ends:
        return False
    cfg = starts[0]["config"]
    return cfg.get("time_budget_min") == minutes and cfg.get("seed") == seed


def fmt(x: float | None, nd: int = 4) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{nd}f}"


def table(header: list[str], rows: list[list[str]]) -> str:
    """A GitHub-markdown table (also readable as plain text)."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows, strict=True)]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(str(c).ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), sep, *(line(r) for r in rows)])


def breakdown(evals: dict[str, dict], key: str, order: list[str] | None = None) -> str:
    """IoU / MSE per bin of ``key`` (by_level, by_distance, by_dominant) for each evaluated model."""
    names = list(evals)
    bins: list[str] = []
    for ev in evals.values():
        for b in ev.get(key, {}):
            if b not in bins:
                bins.append(b)
    if order is not None:
        bins = [b for b in order if b in bins] + [b for b in bins if b not in order]
    elif all(b.lstrip("-").isdigit() for b in bins):
        bins.sort(key=int)
    first = evals[names[0]].get(key, {})
    header = [key.removeprefix("by_"), "samples", *[f"{n} IoU / MSE" for n in names]]
    rows = []
    for b in bins:
        cells = [b, str(first.get(b, {}).get("samples", "-"))]
        for n in names:
            m = evals[n].get(key, {}).get(b)
            cells.append("-" if m is None else f"{fmt(m['iou'], 3)} / {fmt(m['mse'], 3)}")
        rows.append(cells)
    return table(header, rows)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    recipe_path = args.recipe.resolve()
    recipe = yaml.safe_load(recipe_path.read_text())
    train_cfg = dict(recipe.get("train", {}))
    overrides = {"eval_every": args.eval_every, "val_max_samples": args.val_max_samples,
                 "num_threads": args.threads}  # fmt: skip
    overrides = {k: v for k, v in overrides.items() if v is not None}
    minutes = args.minutes if args.minutes is not None else float(train_cfg["time_budget_min"])
    seed = args.seed if args.seed is not None else int(train_cfg.get("seed", 0))
    out = args.out.resolve()
    data = {s: out / "data" / s for s in SPLITS}
    logs, evdir = out / "logs", out / "eval"
    evdir.mkdir(parents=True, exist_ok=True)
    stages = Stages()
    # Every run reads the same train config: the recipe's, with the overrides above (fields that
    # only decide how often to validate and how many threads to use, not what a step computes).
    config_path = out / "train_config.yaml"
    config_path.write_text(yaml.safe_dump({"train": {**train_cfg, **overrides}}, sort_keys=False))
    t_all = time.perf_counter()
    print(f"study: recipe {recipe_path}, {minutes:g} min per training run, seed {seed}, out {out}")

    # ---- 1. collect (resumable: a complete folder is re-checked and kept)
    for s in SPLITS:
        done = (data[s] / "manifest.json").exists() and not list(data[s].glob("*.tmp*"))
        cmd = collect_cmd(recipe, s, data[s], args.workers)
        if done and (data[s] / ".study_complete").exists():
            stages.skip(f"collect {s}")
            continue
        stages.run(f"collect {s}", cmd, logs / f"collect_{s}.log")
        (data[s] / ".study_complete").write_text(shlex.join(cmd) + "\n")

    # ---- 2. train, --parallel runs at a time
    todo = []
    for name, flags, _ in RUNS:
        run_dir = out / "runs" / name
        finished = run_finished(read_log(run_dir / "log.jsonl"), minutes, seed)
        if finished and (run_dir / "best.pt").exists() and (run_dir / "result.json").exists():
            stages.skip(f"train {name}")
            continue
        cmd = ["vopdata", "train", str(data["train"]), "--val", str(data["val"])]
        cmd += ["--out", str(run_dir), "--config", str(config_path)]
        cmd += ["--time-budget", f"{minutes:g}", "--seed", str(seed), *flags, "--json"]
        todo.append((name, cmd, logs / f"train_{name}.log"))
    for i in range(0, len(todo), args.parallel):
        group = todo[i : i + args.parallel]
        for (name, _, _), stdout in zip(group, stages.run_many(group), strict=True):
            last = stdout.strip().splitlines()[-1]
            (out / "runs" / name / "result.json").write_text(last + "\n")
    train_out = {n: json.loads((out / "runs" / n / "result.json").read_text()) for n, _, _ in RUNS}

    # ---- 3. evaluate on the held-out test set (baselines once, on the same samples)
    evals: dict[str, dict] = {}
    for name, _, _ in RUNS:
        evals[name] = evaluate_run(stages, out, name, data["test"], baselines=name == "full",
                                   reeval=args.reeval)  # fmt: skip
    for b in BASELINE_LABELS:
        evals[b] = evals["full"]["baselines"][b]
    total_s = time.perf_counter() - t_all

    # ---- 4. report
    logs_by_run = {name: read_log(out / "runs" / name / "log.jsonl") for name, _, _ in RUNS}
    md: list[str] = [f"# CPU recipe study ({time.strftime('%Y-%m-%d %H:%M')})", ""]
    md.append(
        f"Recipe `{os.path.relpath(recipe_path, REPO)}`; every run: seed {seed}, "
        f"{minutes:g} min training budget, same train/val data; test = held-out collection "
        f"`{os.path.relpath(data['test'], REPO)}` ({evals['full']['samples']} samples, "
        f"{evals['full']['dropped_unlabelled']} unlabelled dropped); checkpoints = best.pt "
        f"(best val IoU). Train-config overrides of the recipe: {overrides or 'none'}."
    )
    md.append("")

    head = ["model", "train samples", "samples seen", "steps", "val IoU (best)",
            "test IoU", "test MSE", "test FS", "test FU"]  # fmt: skip
    rows = []
    for name, _, label in RUNS:
        r, ev = train_out[name], evals[name]
        rows.append([label, str(r["train_samples"]), f"{r['samples_seen']:,}", str(r["step"]),
                     fmt(r["best"].get("iou")), fmt(ev["iou"]), fmt(ev["mse"]), fmt(ev["fs"]),
                     fmt(ev["fu"])])  # fmt: skip
    for b, label in BASELINE_LABELS.items():
        ev = evals[b]
        rows.append([label, "-", "-", "-", "-", fmt(ev["iou"]), fmt(ev["mse"]), fmt(ev["fs"]),
                     fmt(ev["fu"])])  # fmt: skip
    rows.append(["Paper (validation, 491M samples; other data)", "-", "491,000,000", "-",
                 "0.808", "-", "(0.172)", "-", "-"])  # fmt: skip
    md += ["## Test-set metrics", "", table(head, rows), ""]
    goal_iou, goal_mse = evals["full"]["iou"] >= 0.81, evals["full"]["mse"] <= 0.17
    md.append(
        f"Goal (IoU >= 0.81 and MSE <= 0.17, full model): IoU {'met' if goal_iou else 'NOT met'}, "
        f"MSE {'met' if goal_mse else 'NOT met'}. Full model minus baseline 2: IoU "
        f"{evals['full']['iou'] - evals['cluster']['iou']:+.4f}, MSE "
        f"{evals['full']['mse'] - evals['cluster']['mse']:+.4f}."
    )
    md.append("")

    # Learning curves: val IoU (and MSE) against samples seen, one column per run.
    curve: dict[int, dict[str, dict]] = {}
    for name, log in logs_by_run.items():
        for rec in log:
            if rec["event"] == "val":
                curve.setdefault(int(rec["samples_seen"]), {})[name] = rec
    head = ["samples seen", *[f"{n} val IoU / MSE" for n, _, _ in RUNS]]
    rows = []
    for seen in sorted(curve):
        cells = [f"{seen:,}"]
        for name, _, _ in RUNS:
            rec = curve[seen].get(name)
            cells.append("-" if rec is None else f"{fmt(rec['iou'])} / {fmt(rec['mse'])}")
        rows.append(cells)
    md += ["## Learning curve (val IoU / MSE against samples seen)", "", table(head, rows), ""]

    # Data size: full against 50%.
    full, half = train_out["full"], train_out["half"]
    rows = []
    for name, r in (("full", full), ("half", half)):
        ev = evals[name]
        epochs = r["samples_seen"] / max(1, r["train_samples"])
        rows.append([name, str(r["train_samples"]), f"{r['samples_seen']:,}", f"{epochs:.2f}",
                     fmt(r["best"].get("iou")), fmt(ev["iou"]), fmt(ev["mse"])])  # fmt: skip
    d_iou = evals["full"]["iou"] - evals["half"]["iou"]
    md += ["## Data size (full against 50% of the training shards)", "",
           table(["run", "train samples", "samples seen", "epochs", "best val IoU", "test IoU",
                  "test MSE"], rows), "",
           f"full - 50%: test IoU {d_iou:+.4f} ({'within' if abs(d_iou) <= 0.01 else 'NOT within'} "
           f"0.01), test MSE {evals['full']['mse'] - evals['half']['mse']:+.4f}.", ""]  # fmt: skip

    # Breakdowns: where the models and baselines differ.
    shown = {n: evals[n] for n in ("full", "t1", "ego", "cluster", "static")}
    md += ["## Test breakdown by curriculum level", "", breakdown(shown, "by_level"), ""]
    md += ["## Test breakdown by clearance to the nearest obstacle", "",
           breakdown(shown, "by_distance", ["<0.5m", "0.5-1m", "1-2m", "2-4m", ">=4m"]), ""]  # fmt: skip
    md += ["## Test breakdown by dominant (nearest) obstacle", "",
           breakdown(shown, "by_dominant", ["moving", "static"]), ""]  # fmt: skip

    write_report(out, md, stages, total_s)
    return 0


def write_report(out: Path, md: list[str], stages: Stages, total_s: float) -> None:
    """Append the wall times per stage to ``md``, print it and write ``OUT/study.md``."""
    rows = [[n, f"{dt:.0f}", how] for n, dt, how in stages.rows]
    rows.append(["total (this invocation)", f"{total_s:.0f}", ""])
    md += ["## Wall time per stage (s)", "", table(["stage", "wall s", ""], rows), ""]
    text = "\n".join(md)
    print("\n" + text)
    (out / "study.md").write_text(text + "\n")
    print(f"written {out / 'study.md'}")


if __name__ == "__main__":
    raise SystemExit(main())
