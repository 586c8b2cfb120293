"""Why a model trained on the arena transfers badly: issue 24's item 1, per environment.

For one checkpoint and the held-out sets of ``bench/study_scenarios.py`` (one labelled folder per
environment, ``OUT/data/ENV``)::

    python bench/analyse_transfer.py runs/rec_s0/best.pt runs/scenarios/data --json out.json

it evaluates the model and both baselines on the same samples (``vopdata eval``'s code, with
``keep_predictions``) and breaks the per-sample IoU of each down by

* **clearance** to the nearest obstacle's surface (m, minus the robot radius);
* **the nearest obstacle's speed** (m/s; below 0.05 it is static, as ``vopdata eval`` counts);
* **crowd density**: moving obstacles whose surface is within 3 m of the robot's centre;

and, for the static-prior variant, **how far the correction moves the prior**: the mean
``|v_hi(model) - v_hi(baseline 3)|`` over directions (m/s), where the nearest obstacle stands
still and where it moves, with the IoU the correction gains or loses there. Last, **what the
history can show**: the nearest moving obstacle's displacement over the model's history span
(``(T - 1)`` sample periods) against the arc between two beams at its distance, i.e. whether
its motion moves it by as much as one beam across the scan.

No timing here: it is an analysis, run once on a finished study.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

SPEED_BINS = (0.05, 0.7, 1.4)  # m/s: static, slow walk, walk, fast
CLEAR_BINS = (0.5, 1.0, 2.0, 4.0)  # m
DENSITY_NEAR = 3.0  # m: a moving obstacle this close to the robot counts towards the density


def _bin(x: np.ndarray, edges, names) -> np.ndarray:
    idx = np.searchsorted(np.asarray(edges), np.nan_to_num(x, nan=np.inf), side="right")
    return np.where(np.isnan(x), "none", np.asarray(names, dtype=object)[idx])


def context(arr, rows: np.ndarray, radius: float, history: int) -> dict[str, np.ndarray]:
    """``vopdata eval``'s per-sample facts plus the history shift and the beam arc."""
    from vopdata.evaluate import sample_context

    ctx = sample_context(arr, rows, radius, crowd_radius=DENSITY_NEAR)
    period_s = (arr.sample_period_ns or 20_000_000) * 1e-9
    return ctx | {
        "moving": ctx["dominant_moving"],
        "static": ctx["has_obstacles"] & ~ctx["dominant_moving"],
        "shift_m": ctx["speed"] * (history - 1) * period_s,  # over the history span
        # The spacing of two beams at the nearest surface (clearance + r_A from the LiDAR).
        "arc_m": (ctx["clearance"] + radius) * 2 * np.pi / arr.scans.shape[1],
    }


def _per_sample(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from vopdata.labels.metrics import per_sample_metrics

    m = per_sample_metrics(pred, gt)
    return m["iou"], m["mse"]  # (n,) each


def analyse(ckpt: str, data: Path, max_samples: int | None) -> dict:
    """The breakdowns of one environment's held-out set."""
    from vopdata.evaluate import evaluate
    from vopdata.io import load_samples
    from vopdata.models.runtime import load_predictor

    ev = evaluate(ckpt, [data], baselines=("static", "cluster"), keep_predictions=True,
                  device="cpu", max_samples=max_samples)  # fmt: skip
    p = ev.pop("predictions")
    rows, gt = p["rows"], p["labels"]
    history = load_predictor(ckpt, map_location="cpu").history
    arr = load_samples([data], history=history, label_set=ev["label_set"])
    radius = ev["label_config"]["robot_radius"]
    ctx = context(arr, rows, radius, history)
    per = {k: _per_sample(p[k], gt) for k in ("model", "static", "cluster")}
    keys = {
        "clearance": _bin(
            ctx["clearance"], CLEAR_BINS, ["<0.5m", "0.5-1m", "1-2m", "2-4m", ">=4m"]
        ),
        "speed": _bin(ctx["speed"], SPEED_BINS, ["static", "0.05-0.7", "0.7-1.4", ">=1.4"]),
        "density": np.asarray(["0", "1", "2-3", ">=4"], dtype=object)[
            np.searchsorted([1, 2, 4], ctx["crowd"], side="right")
        ],
    }
    out: dict = {"samples": len(rows), "overall": {k: float(v[0].mean()) for k, v in per.items()}}
    for name, key in keys.items():
        out[name] = {}
        for k in sorted(set(key.tolist()), key=str):
            m = key == k
            out[name][k] = {"n": int(m.sum()), **{w: float(v[0][m].mean()) for w, v in per.items()}}
    # The static-prior variant's correction: where does it move the prior, and does it pay?
    dv = np.abs(p["model"][..., 1].astype(np.float64) - p["static"][..., 1]).mean(axis=1)
    out["correction"] = {}
    for part in ("static", "moving"):
        m = ctx[part]
        gain = per["model"][0][m] - per["static"][0][m]
        out["correction"][part] = {
            "n": int(m.sum()),
            "mean_abs_dv_hi": float(dv[m].mean()) if m.any() else None,
            "iou_gain_over_prior": float(gain.mean()) if m.any() else None,
        }
    m = ctx["moving"]
    shift, arc = ctx["shift_m"][m], ctx["arc_m"][m]
    out["history"] = {
        "moving_samples": int(m.sum()),
        "median_shift_cm": float(np.median(shift) * 100) if m.any() else None,
        "median_beam_arc_cm": float(np.median(arc) * 100) if m.any() else None,
        "share_below_one_beam": float((shift < arc).mean()) if m.any() else None,
    }
    return out


def _table(res: dict[str, dict], part: str) -> list[str]:
    lines = [f"| environment | {part} | samples | model IoU | baseline 3 IoU | baseline 2 IoU |",
             "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for env, r in res.items():
        for k, v in r[part].items():
            lines.append(f"| {env} | {k} | {v['n']} | {v['model']:.3f} | {v['static']:.3f} | "
                         f"{v['cluster']:.3f} |")  # fmt: skip
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", help="the model (a checkpoint or an export)")
    ap.add_argument("data", type=Path, help="a folder of one labelled folder per environment")
    ap.add_argument("--envs", nargs="*", default=None, help="default: every folder in DATA")
    ap.add_argument("--max-samples", type=int, default=None)
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)
    envs = args.envs or sorted(p.name for p in args.data.iterdir() if p.is_dir())
    res = {env: analyse(args.ckpt, args.data / env, args.max_samples) for env in envs}
    lines = [f"{args.ckpt} on {args.data}", "", "| environment | samples | model IoU | "
             "baseline 3 IoU | baseline 2 IoU |", "| --- | --- | --- | --- | --- |"]  # fmt: skip
    for env, r in res.items():
        o = r["overall"]
        lines.append(f"| {env} | {r['samples']} | {o['model']:.3f} | {o['static']:.3f} | "
                     f"{o['cluster']:.3f} |")  # fmt: skip
    for part in ("clearance", "speed", "density"):
        lines += ["", *_table(res, part)]
    lines += ["", "| environment | nearest obstacle | samples | mean abs dv_hi (m/s) | "
              "IoU gain over the prior |", "| --- | --- | --- | --- | --- |"]  # fmt: skip
    for env, r in res.items():
        for part, c in r["correction"].items():
            if c["n"]:
                lines.append(f"| {env} | {part} | {c['n']} | {c['mean_abs_dv_hi']:.3f} | "
                             f"{c['iou_gain_over_prior']:+.3f} |")  # fmt: skip
    lines += ["", "| environment | moving samples | median shift over the history (cm) | "
              "median beam arc (cm) | share moving less than one beam |",
              "| --- | --- | --- | --- | --- |"]  # fmt: skip
    for env, r in res.items():
        h = r["history"]
        if h["moving_samples"]:
            lines.append(f"| {env} | {h['moving_samples']} | {h['median_shift_cm']:.1f} | "
                         f"{h['median_beam_arc_cm']:.1f} | {h['share_below_one_beam']:.2f} |")  # fmt: skip
    print("\n".join(lines))
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
