"""VOP-Net in every environment: the paper's per-environment table, through the ``vopdata`` CLI.

For each environment (the training arena and the paper's four unseen scenes, plus the real
pedestrian replays when their data is there) this

1. **collects** a held-out set with the basic driver (``vopdata collect sim``, labelled), and
   reads the driver's success and collision rates from its ``sim_stats.json``;
2. **evaluates** each model trained on the training arena (``--model NAME=PATH[,PATH...]``,
   one checkpoint per seed) with ``vopdata eval --json``, the first one with ``--baselines``:
   baseline 2 (cluster-track-VO) and baseline 3 (the static world) on the same samples;
3. **prints** one table: IoU, MSE, FS and FU per environment and model (mean over seeds, ±
   half the spread), the IoU where the nearest obstacle moves and where it stands still, the
   paper's online numbers beside the first model, and whether the first model meets issue 24's
   targets (IoU at least the better baseline's, MSE below both); then, with several models,
   the lever table: IoU / MSE of every model in every environment and the targets each meets.

``--extra NAME=DIR`` adds an environment whose labelled set exists already (no collection),
such as the CPU recipe's test set: ``--extra cpu_test=data/cpu/test``.

Not like for like with the paper: its online rows come from its own Stage-3 policy's
trajectories, here from the basic driver; its crowds are its own ORCA set-up; and its VOP-Net
saw 491M samples, this checkpoint far fewer. Collections and evaluations are reused when
their outputs exist (``--reeval`` recomputes evaluations).

    python bench/study_scenarios.py --model recommended=runs/rec_s0/best.pt,runs/rec_s1/best.pt \\
        --model vopnet=runs/paper_s0/best.pt --out runs/scenarios
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_online import PAPER_ONLINE  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SCENES = ("training", "forest", "office", "square", "slow")
REPLAYS = ("eth_replay", "zara_replay")


def _vopdata(*args: str) -> str:
    cmd = [sys.executable, "-m", "vopdata.cli", *args]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, check=False)
    if p.returncode != 0:
        sys.exit(f"`vopdata {' '.join(args)}` failed (exit {p.returncode}):\n{p.stderr[-2000:]}")
    return p.stdout


def collect(scene: str, out: Path, args) -> dict:
    """Collect (or reuse) the held-out set of ``scene``; returns the driver's episode rates."""
    if not (out / "manifest.json").is_file():  # an --extra folder always has one
        extra = (
            ["--initial-level", "uniform", "--warmup-steps", "250"] if scene == "training" else []
        )
        t0 = time.perf_counter()
        _vopdata("collect", "sim", "--scenario", scene, "--out", str(out), "--shards",
                 str(args.shards), "--envs", str(args.envs), "--steps", str(args.steps),
                 "--seed", str(args.seed), "--workers", str(args.workers), "--chain-shards", "2",
                 "--quiet", *extra)  # fmt: skip
        print(f"  collected {scene} in {time.perf_counter() - t0:.0f} s", flush=True)
    stats = json.loads((out / "sim_stats.json").read_text())
    n = max(sum(stats["episodes"]), 1)
    return {
        "episodes": sum(stats["episodes"]),
        "success": sum(stats["goal"]) / n,
        "collision": sum(stats["collision"]) / n,
        "samples": sum(stats["samples"]),
    }


def evaluate(ckpt: Path, data: Path, out: Path, args, baselines: bool) -> dict:
    if args.reeval or not out.is_file():
        flags = ["--baselines"] if baselines else []
        if args.max_samples:
            flags += ["--max-samples", str(args.max_samples)]
        out.write_text(_vopdata("eval", str(ckpt), str(data), "--json", *flags))
    return json.loads(out.read_text())


def _models(specs: list[str]) -> list[tuple[str, list[Path]]]:
    """``NAME=PATH[,PATH...]`` (one path per seed) -> [(name, paths)]."""
    out = []
    for spec in specs:
        name, _, paths = spec.partition("=")
        if not name or not paths:
            raise SystemExit(f"--model {spec!r}: NAME=PATH[,PATH...] (one checkpoint per seed)")
        out.append((name, [Path(p) for p in paths.split(",")]))
    return out


def _summary(runs: list[dict]) -> dict:
    """Mean and spread (max - min over seeds) of IoU / MSE / FS / FU, and the moving split."""
    out: dict = {"samples": runs[0]["samples"], "seeds": len(runs)}
    for k in ("iou", "mse", "fs", "fu"):
        vals = [r[k] for r in runs]
        out[k], out[k + "_spread"] = sum(vals) / len(vals), max(vals) - min(vals)
    for part in ("moving", "static"):
        vals = [r["by_dominant"][part]["iou"] for r in runs if part in r.get("by_dominant", {})]
        out[part + "_iou"] = sum(vals) / len(vals) if vals else None
    return out


def _cell(m: dict, k: str) -> str:
    if m.get(k + "_spread") and m["seeds"] > 1:
        return f"{m[k]:.3f} ± {m[k + '_spread'] / 2:.3f}"
    return f"{m[k]:.3f}"


def _meets(m: dict, b2: dict, b3: dict) -> tuple[bool, bool]:
    """Issue 24's two targets: IoU at least the better baseline's, and MSE below both."""
    return m["iou"] >= max(b2["iou"], b3["iou"]), m["mse"] < min(b2["mse"], b3["mse"])


def _lever_table(rows: list, scenes: list[str], names: list[str]) -> list[str]:
    """IoU / MSE of every model in every environment, the better baseline's beneath, and the
    environments where each model meets the targets (IoU >= the better baseline's, MSE below
    both)."""
    got = {(sc, lb): m for sc, lb, m in rows}
    b2, b3 = "baseline 2: cluster-track-VO", "baseline 3: static world"
    out = ["", "lever table: IoU / MSE per environment (mean over seeds); **bold** where the "
           "targets are met", "",
           "| model | " + " | ".join(scenes) + " | targets met |",
           "| --- | " + " | ".join("---" for _ in scenes) + " | --- |"]  # fmt: skip
    for name in names:
        cells, met = [], 0
        for sc in scenes:
            m = got[(sc, name)]
            ok = all(_meets(m, got[(sc, b2)], got[(sc, b3)]))
            met += ok
            cell = f"{m['iou']:.3f} / {m['mse']:.3f}"
            cells.append(f"**{cell}**" if ok else cell)
        out.append(f"| {name} | " + " | ".join(cells) + f" | {met} of {len(scenes)} |")
    best = [max((got[(sc, b2)], got[(sc, b3)]), key=lambda m: m["iou"]) for sc in scenes]
    out.append("| better baseline (IoU) | " + " | ".join(
        f"{m['iou']:.3f} / {m['mse']:.3f}" for m in best) + " | |")  # fmt: skip
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", default=[], metavar="NAME=PATH[,PATH...]",
                    help="a model trained on the training arena, one checkpoint per seed "
                    "(repeatable; the first also gives the baselines)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=Path("runs/scenarios"))
    ap.add_argument("--scenes", nargs="*", default=None, help=f"default: {' '.join(SCENES)} "
                    "and the replays whose data is present")  # fmt: skip
    ap.add_argument("--shards", type=int, default=4)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=48)
    ap.add_argument("--seed", type=int, default=11, help="held out: not a training seed")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--max-samples", type=int, default=None)
    ap.add_argument("--reeval", action="store_true")
    ap.add_argument(
        "--extra",
        action="append",
        default=[],
        metavar="NAME=DIR",
        help="an environment whose labelled set exists (repeatable; not collected)",
    )
    args = ap.parse_args(argv)
    args.extra_dirs = {}
    for spec in args.extra:
        name, _, folder = spec.partition("=")
        if not name or not folder or not (Path(folder) / "manifest.json").is_file():
            raise SystemExit(f"--extra {spec!r}: NAME=DIR, DIR a labelled dataset folder")
        args.extra_dirs[name] = Path(folder)
    models = _models(args.model)
    if not models:
        raise SystemExit("--model NAME=PATH[,PATH...]: at least one model")
    scenes = list(args.scenes or SCENES)
    if args.scenes is None:
        from vopdata.collectors.sim.scenario import load_scenario

        for name in REPLAYS:
            if Path(load_scenario(name).motion.replay.data).is_file():
                scenes.append(name)
    scenes += [name for name in args.extra_dirs if name not in scenes]
    rows, drive = [], {}
    for scene in scenes:
        print(f"[{time.strftime('%H:%M:%S')}] {scene}", flush=True)
        data = args.extra_dirs.get(scene, args.out / "data" / scene)
        drive[scene] = collect(scene, data, args)
        ev = args.out / "eval"
        ev.mkdir(parents=True, exist_ok=True)
        base = None
        for i, (name, paths) in enumerate(models):
            runs = []
            for k, path in enumerate(paths):
                first = i == 0 and k == 0
                runs.append(evaluate(path, data, ev / f"{scene}_{name}_{k}.json", args, first))
                # The first evaluation with baselines gives them (a reused file may lack them).
                base = base or runs[-1].get("baselines")
            rows.append((scene, name, _summary(runs)))
        if base is None:
            raise SystemExit(f"{scene}: no evaluation with --baselines; pass --reeval")
        for b, label in (("cluster", "baseline 2: cluster-track-VO"),
                         ("static", "baseline 3: static world")):  # fmt: skip
            rows.append((scene, label, _summary([base[b]])))
    first = models[0][0]
    lines = [
        f"held-out sets of {args.shards} shards x {args.envs} envs x {args.steps} steps per "
        f"environment, seed {args.seed}, basic driver; models: "
        + "; ".join(f"{n} = {', '.join(map(str, p))}" for n, p in models),
        "mean over seeds, ± half the spread (max - min); 'moving' / 'static': IoU where the "
        "nearest obstacle moves / stands still",
        "",
        "| environment | model | samples | IoU | MSE | FS | FU | IoU moving | IoU static | "
        "paper online (IoU / MSE / FS / FU) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for scene, label, m in rows:
        paper = PAPER_ONLINE.get(scene) if label == first else None
        cells = " / ".join(f"{x:g}" for x in paper) if paper else ""
        mv = "n/a" if m["moving_iou"] is None else f"{m['moving_iou']:.3f}"
        st = "n/a" if m["static_iou"] is None else f"{m['static_iou']:.3f}"
        lines.append(f"| {scene} | {label} | {m['samples']} | {_cell(m, 'iou')} | "
                     f"{_cell(m, 'mse')} | {_cell(m, 'fs')} | {_cell(m, 'fu')} | {mv} | {st} | "
                     f"{cells} |")  # fmt: skip
    lines += ["", "targets for the first model (IoU >= the better baseline's, MSE below both):"]
    for scene in scenes:
        got = {label: m for sc, label, m in rows if sc == scene}
        m, b2, b3 = got[first], got["baseline 2: cluster-track-VO"], got["baseline 3: static world"]
        iou_ok, mse_ok = _meets(m, b2, b3)
        lines.append(f"  {scene:<12} IoU {'met' if iou_ok else 'MISSED'} ({m['iou']:.3f} vs "
                     f"{max(b2['iou'], b3['iou']):.3f}), MSE {'met' if mse_ok else 'MISSED'} "
                     f"({m['mse']:.3f} vs {min(b2['mse'], b3['mse']):.3f})")  # fmt: skip
    if len(models) > 1:
        lines += _lever_table(rows, scenes, [n for n, _ in models])
    lines += ["", "basic driver per environment (all episodes of the held-out collection):",
              f"{'environment':<12} {'episodes':>8} {'success':>8} {'collision':>9}"]  # fmt: skip
    for scene, d in drive.items():
        lines.append(f"{scene:<12} {d['episodes']:>8} {d['success']:>8.3f} {d['collision']:>9.3f}")
    lines += [
        "",
        "paper online: its VOP-Net on its own Stage-3 policy's states (the issue's numbers); here "
        "offline, on the basic driver's states: compare shapes, not digits.",
    ]
    text = "\n".join(lines)
    print(text)
    (args.out / "study.md").write_text(text + "\n")
    (args.out / "study.json").write_text(json.dumps(
        {"rows": [{"scene": sc, "model": lb, **m} for sc, lb, m in rows], "driver": drive},
        indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
