"""Ctrl-C and SIGTERM in ``vopdata train``: real processes are signalled at a random step, write
``last.pt`` at that step, exit with 128 + the signal, and resume to bit-identical weights.

The stop step is random (drawn per signal from a seeded generator, printed on failure), and it
is read from the run's own log: the signal is sent once the log shows that step, so it lands
somewhere inside the training loop.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from train.vopsynth import tiny_config

from vopdata.cli import main as vopdata_main
from vopdata.models import read_checkpoint
from vopdata.train.log import read_log

ROOT = Path(__file__).resolve().parents[2]
STEPS = 80


def _config(tmp_path: Path) -> Path:
    cfg = tmp_path / "c.json"
    body = tiny_config(max_steps=STEPS, eval_every=25, ckpt_every=1000, log_every=1).to_dict()
    cfg.write_text(json.dumps({"train": body}))
    return cfg


def _wait_for_step(log: Path, step: int, proc: subprocess.Popen, timeout: float = 120) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        assert proc.poll() is None, f"the run ended before step {step}: {proc.communicate()}"
        if log.is_file():
            for line in log.read_text().splitlines():
                if line.endswith("}") and '"event": "train"' in line:
                    if json.loads(line)["step"] >= step:
                        return
        time.sleep(0.005)
    raise AssertionError(f"no step {step} in {log} after {timeout} s")


def _states_equal(a: Path, b: Path) -> None:
    sa, sb = read_checkpoint(a)["model_state"], read_checkpoint(b)["model_state"]
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_writes_last_and_the_resume_is_bit_identical(tiny_dataset, tmp_path, sig, capsys):
    cfg = _config(tmp_path)
    at = random.Random(int(sig)).randint(3, 40)
    straight, stopped = tmp_path / "straight", tmp_path / "stopped"
    args = [str(tiny_dataset), "--config", str(cfg)]
    assert vopdata_main(["train", *args, "--out", str(straight), "--quiet"]) == 0

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "vopdata.cli", "train", *args, "--out", str(stopped)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    _wait_for_step(stopped / "log.jsonl", at, proc)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + int(sig), (at, out, err)
    assert "Traceback" not in err, err
    assert f"no checkpoint in {stopped}: starting at step 0" in out
    step = read_checkpoint(stopped / "last.pt")["step"]
    assert at <= step < STEPS, (at, step)
    assert f"{sig.name}: saved {stopped / 'last.pt'} at step {step}" in out
    assert not list(stopped.glob(".*tmp*"))  # the atomic write left no temp file

    capsys.readouterr()
    assert vopdata_main(["train", *args, "--out", str(stopped)]) == 0
    assert f"resuming at step {step} from {stopped / 'last.pt'}" in capsys.readouterr().out
    _states_equal(straight / "last.pt", stopped / "last.pt")
    events = [r["event"] for r in read_log(stopped / "log.jsonl")]
    assert events.count("start") == 1 and events.count("resume") == 1
    ends = [r for r in read_log(stopped / "log.jsonl") if r["event"] == "end"]
    assert [e["stopped"] for e in ends] == [sig.name, "max_steps"]


def _torchrun() -> list[str]:
    exe = shutil.which("torchrun")
    return [exe] if exe else [sys.executable, "-m", "torch.distributed.run"]


def test_sigterm_under_torchrun_stops_every_rank_and_rank0_saves(tiny_dataset, tmp_path):
    cfg = _config(tmp_path)
    at = random.Random(7).randint(3, 40)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}

    def launch(out: Path) -> subprocess.Popen:
        cmd = [*_torchrun(), "--standalone", "--nproc_per_node", "2",
               str(ROOT / "train_vopnet.py"), str(tiny_dataset), "--out", str(out),
               "--config", str(cfg)]  # fmt: skip
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env, cwd=tmp_path, start_new_session=True)  # fmt: skip

    straight = launch(tmp_path / "straight")
    out, err = straight.communicate(timeout=300)
    assert straight.returncode == 0, err[-3000:]

    stopped = tmp_path / "stopped"
    proc = launch(stopped)
    _wait_for_step(stopped / "log.jsonl", at, proc)
    proc.send_signal(signal.SIGTERM)  # to torchrun, which passes it on to both ranks
    out, err = proc.communicate(timeout=300)
    ckpt = read_checkpoint(stopped / "last.pt")
    step = ckpt["step"]
    assert at <= step < STEPS and ckpt["world_size"] == 2, (at, step, err[-3000:])
    assert out.count(f"SIGTERM: saved {stopped / 'last.pt'} at step {step}") == 1, out  # rank 0
    assert "Error" not in "".join(line for line in err.splitlines() if "vopdata" in line), err

    resumed = launch(stopped)
    out, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err[-3000:]
    assert f"resuming at step {step}" in out
    _states_equal(tmp_path / "straight" / "last.pt", stopped / "last.pt")
