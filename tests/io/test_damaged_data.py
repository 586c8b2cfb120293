"""Damaged shards are never used silently: train, eval and viz refuse them in one line naming each
one, ``--skip-damaged`` uses the readable part and says what it skipped, and ``info`` reports
what the readable part holds."""

from __future__ import annotations

import json
import os
import shutil

import pytest
from train.vopsynth import tiny_config, write_dataset

from vopdata.cli import main
from vopdata.io import read_manifest


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("dmg") / "ds", shards=3)


@pytest.fixture
def damaged(clean, tmp_path, monkeypatch):
    """shard-00000 cut short (no complete chunk survives) and shard-00002 with one byte of its
    summary section changed (every chunk intact, but its sha256 differs from the manifest)."""
    monkeypatch.setenv("VOPDATA_CACHE_DIR", str(tmp_path / "cache"))
    ds = tmp_path / "ds"
    shutil.copytree(clean, ds)
    cut = ds / "shard-00000.mcap"
    os.truncate(cut, cut.stat().st_size // 2)
    flip = ds / "shard-00002.mcap"
    data = bytearray(flip.read_bytes())
    data[-40] ^= 0xFF  # inside the summary offsets near the footer, after every chunk
    flip.write_bytes(bytes(data))
    return ds


def _samples(ds, name):
    return next(s["samples"] for s in read_manifest(ds)["shards"] if s["path"] == name)


def _one_refusal(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert "shard-00000.mcap" in line and "vopdata validate" in line and "--skip-damaged" in line
    return line


def test_train_eval_viz_refuse_damaged_shards(damaged, tmp_path, capsys):
    run = tmp_path / "run"
    rc, _, err = run_cli(capsys, "train", damaged, "--out", run, "--steps", "2", "--quiet")
    assert rc == 2
    _one_refusal(err)
    assert not run.exists()  # a refused run leaves no folder
    rc, _, err = run_cli(capsys, "eval", "baseline:static", damaged)
    assert rc == 2
    line = _one_refusal(err)
    assert "shard-00002.mcap (sha256 differs from manifest.json)" in line
    assert "3 damaged" not in line and "2 damaged shards" in line
    pytest.importorskip("rerun")
    rc, _, err = run_cli(capsys, "viz", damaged, "--out", tmp_path / "v.rrd")
    assert rc == 2 and "vopdata validate" in err and "shard-00000.mcap" in err
    assert not (tmp_path / "v.rrd").exists()


def test_skip_damaged_uses_the_readable_part_and_counts_what_it_skipped(damaged, tmp_path, capsys):
    lost = _samples(damaged, "shard-00000.mcap")  # the cut shard: all of it
    rc, out, err = run_cli(capsys, "eval", "baseline:static", damaged, "--json", "--skip-damaged")
    assert rc == 0, err
    assert f"--skip-damaged: skipped {lost} samples of 2 damaged shards" in err
    result = json.loads(out)
    by_path = {os.path.basename(d["path"]): d for d in result["damaged"]}
    assert by_path["shard-00000.mcap"]["samples_read"] == 0
    assert by_path["shard-00000.mcap"]["samples_lost"] == lost
    assert by_path["shard-00002.mcap"]["samples_lost"] == 0  # intact chunks, modified bytes
    labelled = result["samples"] + result["dropped_unlabelled"]
    assert labelled == _samples(damaged, "shard-00001.mcap") + _samples(damaged, "shard-00002.mcap")

    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"train": tiny_config(max_steps=2).to_dict()}))
    rc, out, err = run_cli(capsys, "train", damaged / "shard-00000.mcap",
                           damaged / "shard-00002.mcap", "--out", tmp_path / "run", "--config",
                           cfg, "--val", damaged / "shard-00001.mcap", "--skip-damaged")  # fmt: skip
    assert rc == 0, err
    assert f"--skip-damaged: skipped {lost} samples" in out

    pytest.importorskip("rerun")
    rc, out, err = run_cli(capsys, "viz", damaged, "--out", tmp_path / "v.rrd", "--skip-damaged")
    assert rc == 0, err
    assert "shard-00001.mcap" in out  # the first readable shard


def test_info_reports_the_readable_part_and_label_coverage(damaged, capsys):
    rc, out, err = run_cli(capsys, "info", damaged, "--json")
    assert rc == 0, err
    info = json.loads(out)
    readable = _samples(damaged, "shard-00001.mcap") + _samples(damaged, "shard-00002.mcap")
    assert info["samples"] == readable
    assert any("shard-00000.mcap" in d and "nothing readable" in d for d in info["damaged"])
    (label_set,) = info["label_sets"]
    assert info["label_coverage"][label_set]["shards"] == 2
    rc, out, _ = run_cli(capsys, "info", damaged)
    assert f"{label_set} (2 of 3 shards, " in out
