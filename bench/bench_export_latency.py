"""Batch-1, single-thread latency of VOP-Net: eager vs the TorchScript export (vs torch.export).

Prints wall-clock p50 and p99 over ``--runs`` calls for each variant, as the median over
``--repeats`` repeats (each repeat re-times every variant, interleaved, so drifts in machine
load hit all of them alike), plus the p50 and p99 of the thread's CPU time per call, which
leave out time spent descheduled (on a shared, loaded machine the wall figures measure the
neighbours, and more so for longer calls, which a time slice ends more often).
Eager is the baseline; with ``--model`` other than ``vopnet`` the paper's ``vopnet`` is exported
and timed in the same run too (its rows say ``vopnet``). Target (issue 24): the recommended
model's exports p99 <= 1.5 ms on this CPU.

The static-world prior of ``vopnet-static`` costs more where returns lie close (they pair with
more directions), so the input matters: ``--data DIR`` times real samples of a labelled
collection (each call the next of up to 1000 samples, odometry included); without it every
call gets one uniform-random scan, as before.

    python bench/bench_export_latency.py [--runs 1000] [--repeats 3] [--checkpoint RUN/best.pt]
    python bench/bench_export_latency.py --model vopnet-static --ego-motion [--data DIR]
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import torch

from vopdata.export import export_model
from vopdata.models import load_model_from_checkpoint, rebuild
from vopdata.models.runtime import load_exported


def _pct(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))] * 1e3


def _percentiles(fn, inputs: list[tuple[torch.Tensor, ...]], runs: int) -> tuple[float, ...]:
    """(wall p50, wall p99, thread-CPU p99, thread-CPU p50) in ms; call i gets ``inputs[i % len]``.

    The CPU-time p99 leaves out the time the thread sat descheduled, so on a loaded shared
    machine it shows what the model itself costs; the wall p99 is what a user sees.
    """
    wall, cpu = [], []
    cycle = itertools.cycle(inputs)
    with torch.inference_mode():
        for _ in range(50):  # warm-up: allocator, oneDNN primitive cache, TorchScript profiling
            fn(*next(cycle))
        for _ in range(runs):
            args = next(cycle)
            c0 = time.thread_time()
            t0 = time.perf_counter()
            fn(*args)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
    return _pct(wall, 0.5), _pct(wall, 0.99), _pct(cpu, 0.99), _pct(cpu, 0.5)


def _inputs(cfg, data: Path | None, count: int = 1000) -> list[tuple[torch.Tensor, ...]]:
    """Batch-1 inputs: ``count`` real samples spread over ``data``, or one random scan."""
    if data is None:
        scans = torch.rand(1, cfg.history, cfg.beams) * cfg.range_max  # (1, T, N)
        return [(scans, torch.zeros(1, cfg.history, 3)) if cfg.ego_motion else (scans,)]
    from vopdata.io import load_samples
    from vopdata.io.select import choose_label_set, expand_paths
    from vopdata.models.inputs import make_train_arrays

    arr = load_samples(expand_paths([str(data)], what="--data"), history=cfg.history)
    rows = make_train_arrays(arr, choose_label_set(arr, None, "--data"),
                             ego_motion=cfg.ego_motion)  # fmt: skip
    idx = torch.linspace(0, len(rows) - 1, min(count, len(rows))).round().long()
    out = []
    for i in idx:
        scans, _, odom = rows.gather(i.reshape(1))
        out.append((scans, odom) if cfg.ego_motion else (scans,))
    return out


def _variants(model, tmp: Path, tag: str) -> dict:
    paths = export_model(model, tmp / f"{tag}.ts", format="export")
    scripted, _ = load_exported(paths[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program, _ = load_exported(paths[1])
    return {f"{tag} eager": model, f"{tag} torchscript": scripted, f"{tag} .pt2": program}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--checkpoint", type=Path, default=None, help="default: --model, untrained")
    parser.add_argument("--model", default="vopnet", help="untrained model of vopdata.models")
    parser.add_argument("--ego-motion", action="store_true", help="untrained ego-motion model")
    parser.add_argument("--data", type=Path, default=None, help="time on real samples of DIR")
    args = parser.parse_args()

    torch.set_num_threads(1)
    if args.checkpoint is not None:
        model, _ = load_model_from_checkpoint(args.checkpoint)
    else:
        torch.manual_seed(0)
        model = rebuild(args.model, {"ego_motion": args.ego_motion}).eval()
    cfg = model.config
    name = type(model).__name__
    inputs = _inputs(cfg, args.data)
    with tempfile.TemporaryDirectory() as tmp:
        variants = _variants(model, Path(tmp), "model")
        if name != "VOPNet" or cfg.ego_motion:  # the paper's model, same run, same inputs
            torch.manual_seed(0)
            paper = rebuild("vopnet", {}).eval()
            paper_inputs = (
                [x[:1] for x in inputs]
                if cfg.history == paper.config.history
                else [(torch.rand(1, paper.config.history, paper.config.beams) * 10.0,)]
            )
            ref = _variants(paper, Path(tmp), "vopnet")
        else:
            ref, paper_inputs = {}, []
        results: dict[str, list[tuple[float, ...]]] = {k: [] for k in (*variants, *ref)}
        for _ in range(args.repeats):
            for key, fn in variants.items():
                results[key].append(_percentiles(fn, inputs, args.runs))
            for key, fn in ref.items():
                results[key].append(_percentiles(fn, paper_inputs, args.runs))

    print(
        f"{name} N={cfg.beams} T={cfg.history} d={cfg.directions} ego_motion={cfg.ego_motion}, "
        f"batch 1, torch.set_num_threads(1), torch {torch.__version__}, "
        f"{args.runs} runs x {args.repeats} repeats (median of repeats), inputs: "
        f"{f'{len(inputs)} samples of {args.data}' if args.data else 'one random scan'}"
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"1-min load average at the end: {load:.2f} on {os.cpu_count()} CPUs")
    print(f"{'variant':<22} {'p50 ms':>8} {'p99 ms':>8} {'p50 cpu':>8} {'p99 cpu':>8}   "
          "per-repeat p99")  # fmt: skip
    for key, rows in results.items():
        p50, p99, p99_cpu, p50_cpu = (statistics.median(r[i] for r in rows) for i in range(4))
        each = " ".join(f"{r[1]:.2f}" for r in rows)
        print(f"{key:<22} {p50:8.3f} {p99:8.3f} {p50_cpu:8.3f} {p99_cpu:8.3f}   {each}")


if __name__ == "__main__":
    main()
