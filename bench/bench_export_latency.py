"""Batch-1, single-thread latency of VOP-Net: eager vs the TorchScript export (vs torch.export).

Prints wall-clock p50 and p99 over ``--runs`` calls for each variant, as the median over
``--repeats`` repeats (each repeat re-times every variant, interleaved, so drifts in machine
load hit all of them alike), plus the p99 of the thread's CPU time per call, which leaves out
time spent descheduled (on a shared, loaded machine the wall p99 measures the neighbours).
Eager is the baseline. Target (issue 5): exported p99 <= 2 ms on this CPU.

    python bench/bench_export_latency.py [--runs 1000] [--repeats 3] [--checkpoint RUN/best.pt]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import torch

from vopdata.export import export_model
from vopdata.models import load_model_from_checkpoint, vopnet
from vopdata.models.runtime import load_exported


def _pct(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))] * 1e3


def _percentiles(fn, args, runs: int) -> tuple[float, float, float]:
    """(wall p50, wall p99, thread-CPU-time p99) in ms.

    The CPU-time p99 leaves out the time the thread sat descheduled, so on a loaded shared
    machine it shows what the model itself costs; the wall p99 is what a user sees.
    """
    wall, cpu = [], []
    with torch.inference_mode():
        for _ in range(50):  # warm-up: allocator, oneDNN primitive cache, TorchScript profiling
            fn(*args)
        for _ in range(runs):
            c0 = time.thread_time()
            t0 = time.perf_counter()
            fn(*args)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
    return _pct(wall, 0.5), _pct(wall, 0.99), _pct(cpu, 0.99)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--checkpoint", type=Path, default=None, help="default: vopnet()")
    parser.add_argument("--ego-motion", action="store_true", help="untrained ego-motion model")
    args = parser.parse_args()

    torch.set_num_threads(1)
    if args.checkpoint is not None:
        model, _ = load_model_from_checkpoint(args.checkpoint)
    else:
        torch.manual_seed(0)
        model = vopnet(ego_motion=args.ego_motion).eval()
    cfg = model.config
    scans = torch.rand(1, cfg.history, cfg.beams) * cfg.range_max  # (1, T, N)
    inputs = (scans, torch.zeros(1, cfg.history, 3)) if cfg.ego_motion else (scans,)

    with tempfile.TemporaryDirectory() as tmp:
        paths = export_model(model, Path(tmp) / "vopnet.ts", format="export")
        scripted, _ = load_exported(paths[0])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            program, _ = load_exported(paths[1])
        variants = {"eager (baseline)": model, "torchscript export": scripted}
        variants["torch.export .pt2"] = program
        results: dict[str, list[tuple[float, float, float]]] = {k: [] for k in variants}
        for _ in range(args.repeats):
            for name, fn in variants.items():
                results[name].append(_percentiles(fn, inputs, args.runs))

    print(
        f"VOP-Net N={cfg.beams} T={cfg.history} d={cfg.directions} ego_motion={cfg.ego_motion}, "
        f"batch 1, torch.set_num_threads(1), torch {torch.__version__}, "
        f"{args.runs} runs x {args.repeats} repeats (median of repeats)"
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"1-min load average at the end: {load:.2f} on {os.cpu_count()} CPUs")
    print(f"{'variant':<22} {'p50 ms':>8} {'p99 ms':>8} {'p99 cpu':>8}   per-repeat p99")
    for name, rows in results.items():
        p50 = statistics.median(r[0] for r in rows)
        p99 = statistics.median(r[1] for r in rows)
        p99_cpu = statistics.median(r[2] for r in rows)
        each = " ".join(f"{r[1]:.2f}" for r in rows)
        print(f"{name:<22} {p50:8.3f} {p99:8.3f} {p99_cpu:8.3f}   {each}")


if __name__ == "__main__":
    main()
