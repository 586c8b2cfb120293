"""DDP: ``torchrun --nproc_per_node 2 train_vopnet.py`` on CPU (gloo) gives the same checkpoint."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import torch
from train.vopsynth import tiny_config

from vopdata.models import load_model_from_checkpoint
from vopdata.models import read_checkpoint as load_checkpoint
from vopdata.train.log import read_log

ROOT = Path(__file__).resolve().parents[2]


def _torchrun() -> list[str]:
    exe = shutil.which("torchrun")
    return [exe] if exe else [sys.executable, "-m", "torch.distributed.run"]


def test_torchrun_two_processes_on_cpu(tiny_dataset, tmp_path):
    cfg = tmp_path / "c.json"
    cfg.write_text(
        json.dumps(
            {"train": {**tiny_config(max_steps=4, eval_every=2).to_dict(), "num_threads": 1}}
        )
    )
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    cmd = [*_torchrun(), "--standalone", "--nproc_per_node", "2", str(ROOT / "train_vopnet.py"),
           str(tiny_dataset), "--out", str(out), "--config", str(cfg), "--quiet", "--json"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # The depthwise weights' gradients come in their own layout (vopdata.train.dist.dense_grads).
    assert "Grad strides do not match" not in proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])  # only rank 0 prints
    assert result["step"] == 4 and result["stopped"] == "max_steps"
    ckpt = load_checkpoint(out / "last.pt")
    assert ckpt["world_size"] == 2 and ckpt["step"] == 4 and ckpt["samples_seen"] == 4 * 16
    assert len(ckpt["rng_per_rank"]) == 2  # each rank's own RNG states, for the resume
    # The same format as a single-process run: the plain model's keys, loadable as usual.
    model, _ = load_model_from_checkpoint(out / "best.pt")
    assert not any(k.startswith("module.") for k in ckpt["model_state"])
    pred = model(torch.rand(2, 5, 36) * 10)
    assert pred.shape == (2, 24, 2) and torch.isfinite(pred).all()
    starts = [r for r in read_log(out / "log.jsonl") if r["event"] == "start"]
    assert len(starts) == 1 and starts[0]["world_size"] == 2  # rank 0 alone writes the log


def test_ddp_batch_halves_cover_the_global_batch():
    from vopdata.train.data import BatchPlan

    plans = [BatchPlan(100, 16, seed=0, rank=r, world=2) for r in range(2)]
    assert [p.rows(3).numel() for p in plans] == [8, 8]
    # Disjoint halves whose union is the single-process batch of the same step.
    halves = [set(p.rows(3).tolist()) for p in plans]
    assert not halves[0] & halves[1]
    assert halves[0] | halves[1] == set(BatchPlan(100, 16, seed=0).rows(3).tolist())


def test_resume_gives_each_rank_its_own_rng_state():
    from vopdata.train.loop import Distributed, restore_rng

    states = []
    for seed in (1, 2):
        torch.manual_seed(seed)
        states.append({"torch": torch.get_rng_state()})
    ckpt = {"rng": states[0], "rng_per_rank": states}
    restore_rng(ckpt, Distributed(rank=1, world=2))
    assert torch.equal(torch.get_rng_state(), states[1]["torch"])
    restore_rng(ckpt, Distributed(rank=0, world=2))
    assert torch.equal(torch.get_rng_state(), states[0]["torch"])
    # Another world size has no state per rank: rank 0's is used.
    restore_rng(ckpt, Distributed(rank=2, world=3))
    assert torch.equal(torch.get_rng_state(), states[0]["torch"])
