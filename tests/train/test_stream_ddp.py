"""The stream under ``torchrun``: 2 processes x 2 DataLoader workers on CPU with gloo read every
shard exactly once per epoch, and ``vopdata train --stream`` runs the same way."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

from train.test_train_ddp import _torchrun
from train.vopsynth import tiny_config, write_dataset

from vopdata.models import read_checkpoint

ROOT = Path(__file__).resolve().parents[2]

# Each rank streams two epochs through a real DataLoader with 2 worker processes and records
# which shards its batches say were read; rank 0 gathers the lists over gloo.
PROBE = """
import json, sys
import torch, torch.distributed as dist
from vopdata.train import expand_paths
from vopdata.train.stream import ShardStream, StreamConfig
dist.init_process_group("gloo")
rank, world = dist.get_rank(), dist.get_world_size()
shards = expand_paths([sys.argv[1]])
stream = ShardStream(shards, label_set="d24_v4.5_h1.0_r0.35_exact", history=5, ego_motion=False,
                     batch=4, seed=7, rank=rank, world=world, config=StreamConfig(256, 2), epochs=2)
reads = []
for b in torch.utils.data.DataLoader(stream, batch_size=None, num_workers=2):
    assert "error" not in b, b
    reads += [[rank, int(b["worker"]), int(b["epoch"]), s] for s in b["read"].tolist()]
everyone = [None] * world
dist.all_gather_object(everyone, reads)
if rank == 0:
    json.dump({"shards": shards, "reads": sum(everyone, [])}, open(sys.argv[2], "w"))
dist.destroy_process_group()
"""


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}


def test_two_processes_two_workers_read_every_shard_once_per_epoch(tmp_path):
    ds = write_dataset(tmp_path / "ds", shards=8, steps=12, envs=2, unlabelled_every=7)
    probe = tmp_path / "probe.py"
    probe.write_text(PROBE)
    out = tmp_path / "reads.json"
    cmd = [*_torchrun(), "--standalone", "--nproc_per_node", "2", str(probe), str(ds), str(out)]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=120, env=_env(), cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(out.read_text())
    assert len(got["shards"]) == 8
    for epoch in (0, 1):
        reads = [r for r in got["reads"] if r[2] == epoch]
        assert sorted(r[3] for r in reads) == list(range(8)), reads  # each shard exactly once
        slots = {(r[0], r[1]) for r in reads}
        assert slots == {(0, 0), (0, 1), (1, 0), (1, 1)}  # every rank x worker had its share


def test_torchrun_trains_with_the_stream(tmp_path):
    ds = write_dataset(tmp_path / "ds", shards=6, steps=20, unlabelled_every=7)
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"train": tiny_config(max_steps=4, eval_every=2).to_dict()}))
    run = tmp_path / "run"
    cmd = [*_torchrun(), "--standalone", "--nproc_per_node", "2", str(ROOT / "train_vopnet.py"),
           str(ds), "--out", str(run), "--config", str(cfg), "--stream", "--loader-workers", "2",
           "--shuffle-buffer", "64", "--json"]  # fmt: skip
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=120, env=_env(), cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("loader: stream (--stream)") == 1  # said once, by rank 0
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["step"] == 4 and result["samples_seen"] == 4 * 16
    ckpt = read_checkpoint(run / "last.pt")
    ranks = ckpt["stream"]["ranks"]
    assert ckpt["stream"]["world"] == 2 and [r["consumed"] for r in ranks] == [4, 4]
    assert all(sorted(r["workers"]) == [0, 1] for r in ranks)  # each worker's own position
