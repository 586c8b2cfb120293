"""The streaming loader: the samples of the in-memory path, each shard once per epoch, an order
that is a pure function of (seed, epoch, world size), a resume from the saved position, and
`vopdata train --stream` / the size threshold through the CLI."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch
from train.vopsynth import tiny_config, write_dataset

from vopdata.errors import ConfigError, DatasetError
from vopdata.io import load_samples
from vopdata.models import read_checkpoint
from vopdata.train import expand_paths, make_train_arrays, split_shards, train
from vopdata.train.log import read_log
from vopdata.train.stream import (
    ShardStream,
    StreamBatches,
    StreamConfig,
    resume_position,
    worker_shards,
)

LABEL_SET = "d24_v4.5_h1.0_r0.35_exact"


@pytest.fixture(scope="module")
def chained(tmp_path_factory):
    """6 shards in chains of 2 (episodes of 20 steps run across 30-step shards' ends)."""
    folder = tmp_path_factory.mktemp("chained") / "ds"
    return write_dataset(folder, shards=6, episode_len=20, unlabelled_every=7, chain_shards=2)


def _rows(scans, target) -> list[bytes]:
    """One digest per sample (its whole history and label), to compare multisets of samples."""
    s, t = np.asarray(scans), np.asarray(target)
    return [hashlib.sha1(s[i].tobytes() + t[i].tobytes()).digest() for i in range(len(s))]


def _stream(shards, **kw) -> ShardStream:
    args = dict(label_set=LABEL_SET, history=5, ego_motion=False, batch=1, seed=0,
                config=StreamConfig(shuffle_buffer=10, workers=0), epochs=1)  # fmt: skip
    args.update(kw)
    return ShardStream(shards, **args)


@pytest.mark.parametrize("piece", [4096, 7])  # whole shards at once, or 7-sample slices
def test_streamed_samples_are_exactly_the_in_memory_ones(chained, piece, monkeypatch):
    # Histories are built inside each shard as load_samples does, episodes crossing a shard
    # boundary of a chain included: one epoch streams the same multiset of samples.
    monkeypatch.setattr(ShardStream, "slice_samples", piece)
    shards = expand_paths([chained])
    data = make_train_arrays(load_samples(shards, history=5), LABEL_SET, ego_motion=False)
    want = sorted(_rows(*data.gather(torch.arange(len(data)))[:2]))
    got = [r for b in _stream(shards) for r in _rows(b["scans"], b["target"])]
    assert len(got) == len(want) == len(data) and sorted(got) == want
    # The shuffle buffer mixes shards: the streamed order is not the file order.
    assert got != _rows(*data.gather(torch.arange(len(data)))[:2])


def test_each_shard_is_read_once_per_epoch_by_one_slot(chained):
    shards = expand_paths([chained])
    cfg = StreamConfig(shuffle_buffer=0, workers=1)
    for epoch in range(3):
        parts = [worker_shards(6, seed=4, epoch=epoch, slot=s, slots=3).tolist() for s in range(3)]
        assert sorted(sum(parts, [])) == list(range(6)), parts
    # The same through the stream itself: 3 ranks of 1 slot each, 2 epochs, reads tagged.
    read = {}
    for rank in range(3):
        s = _stream(shards, rank=rank, world=3, config=cfg, batch=4, epochs=2, seed=4)
        for b in s:
            read.setdefault(int(b["epoch"]), []).extend(b["read"].tolist())
    assert sorted(read[0]) == sorted(read[1]) == list(range(6))
    assert read[0] != read[1]  # each epoch draws a new shard order


def test_order_is_a_pure_function_of_seed_epoch_and_world(chained):
    shards = expand_paths([chained])

    def order(**kw):
        return [r for b in _stream(shards, batch=8, epochs=2, **kw) for r in _rows(b["scans"], b["target"])]  # fmt: skip

    a = order()
    assert a == order()  # same seed: the same batches in the same order
    assert sorted(a) != a and a != order(seed=1)
    assert order(rank=0, world=2) != order(rank=1, world=2)


def _take(batches: StreamBatches, n: int) -> list[bytes]:
    return [b"".join(_rows(*batches.next()[:2])) for _ in range(n)]


@pytest.mark.parametrize("piece", [4096, 13])  # 13: the saved position is inside a shard
def test_a_resumed_stream_continues_from_its_saved_position(chained, piece, monkeypatch):
    # Two DataLoader worker processes; stop after 5 batches (worker 0 has given 3, worker 1 2).
    monkeypatch.setattr(ShardStream, "slice_samples", piece)
    shards = expand_paths([chained])
    cfg = StreamConfig(shuffle_buffer=40, workers=2)
    kw = dict(label_set=LABEL_SET, history=5, ego_motion=False, batch=8, seed=3, config=cfg)
    straight = StreamBatches(ShardStream(shards, **kw))
    want = _take(straight, 14)
    straight.close()
    first = StreamBatches(ShardStream(shards, **kw))
    assert _take(first, 5) == want[:5]
    saved = {"world": 1, "config": cfg.to_dict(), "ranks": [first.position()]}
    first.close()
    saved = json.loads(json.dumps(saved, default=lambda t: t.tolist()))  # as stored, roughly
    start, offset, note = resume_position(saved, rank=0, world=1, config=cfg)
    assert offset == 5 and note is None
    if piece == 13:
        assert any(int(st["row"]) > 0 for st in start.values())  # stopped inside a shard
    again = StreamBatches(ShardStream(shards, start=start, offset=offset, **kw))
    assert _take(again, 9) == want[5:]  # past the epoch's end (6 shards / 2 workers) too
    again.close()
    # Another world size cannot continue the same order: it says so and starts over.
    assert resume_position(saved, rank=0, world=2, config=cfg)[2]


def test_stream_training_resumes_bit_identically(chained, tmp_path):
    split = split_shards(expand_paths([chained]), val_fraction=0.34, seed=0)
    cfg = tiny_config(max_steps=8, ckpt_every=3, eval_every=4)
    sc = StreamConfig(shuffle_buffer=32, workers=2)
    train(cfg, split, tmp_path / "a", verbose=False, stream=sc)

    class Killed(Exception):
        pass

    def kill(step):
        if step == 5:
            raise Killed

    with pytest.raises(Killed):
        train(cfg, split, tmp_path / "b", verbose=False, stream=sc, on_step=kill)
    assert read_checkpoint(tmp_path / "b" / "last.pt")["stream"]["ranks"][0]["consumed"] == 3
    train(cfg, split, tmp_path / "b", verbose=False, stream=sc)
    a, b = (read_checkpoint(tmp_path / r / "last.pt")["model_state"] for r in "ab")
    assert all(torch.equal(a[k], b[k]) for k in a)
    # The loader is part of what a step computes: another one is refused, in one line.
    with pytest.raises(ConfigError, match="cannot resume: trained with the stream loader"):
        train(cfg, split, tmp_path / "a", verbose=False)


def test_streamed_metrics_match_the_in_memory_run(tmp_path):
    # The same data, seed and steps; the batch order differs (a shuffle buffer over shards
    # against one permutation of all samples), so the metrics agree within noise, not exactly.
    # The noise is measured: the spread of two in-memory runs that differ only in seed.
    ds = write_dataset(tmp_path / "ds", shards=8, steps=40, unlabelled_every=7, seed=5)
    split = split_shards(expand_paths([ds]), val_fraction=0.25, seed=0)
    cfg = tiny_config(max_steps=60, eval_every=60, ckpt_every=60, log_every=60, lr=3e-3)
    mem = train(cfg, split, tmp_path / "mem", verbose=False).metrics
    mem1 = train(cfg.replace(seed=1), split, tmp_path / "mem1", verbose=False).metrics
    sc = StreamConfig(shuffle_buffer=256, workers=0)
    st = train(cfg, split, tmp_path / "st", verbose=False, stream=sc).metrics
    assert mem["iou"] > 0.35  # it learned (the initial IoU is about 0.24)
    noise = abs(mem["iou"] - mem1["iou"])
    assert abs(st["iou"] - mem["iou"]) <= max(0.02, 3 * noise), (st, mem, mem1)
    assert abs(st["mse"] - mem["mse"]) <= max(0.05, 3 * abs(mem["mse"] - mem1["mse"]))
    assert st["samples"] == mem["samples"]  # validated on the same samples


def test_too_few_shards_for_the_workers_is_one_line(chained):
    with pytest.raises(ConfigError, match="--loader-workers: 6 training shards cannot feed"):
        _stream(expand_paths([chained]), world=2, config=StreamConfig(workers=4))
    with pytest.raises(
        ConfigError, match="stream config: shuffle_buffer=-1 \\(--shuffle-buffer\\) must be >= 0"
    ):
        StreamConfig(shuffle_buffer=-1)


def test_a_dataloader_with_another_worker_count_is_refused(chained):
    # Read in-process while configured for 2 workers, it would read only one slot's shards.
    items = list(_stream(expand_paths([chained]), config=StreamConfig(workers=2)))
    assert len(items) == 1 and items[0]["error"] == (
        "ConfigError\tstream: read by 0 DataLoader worker(s) but configured for 2; pass "
        "num_workers=config.workers (StreamBatches does)"
    )


def test_a_worker_without_a_full_batch_is_one_line(chained):
    stream = _stream(expand_paths([chained]), batch=10_000)
    batches = StreamBatches(stream)
    with pytest.raises(DatasetError, match="fewer than one batch \\(10000\\) of labelled samples"):
        batches.next()


def test_cli_says_which_loader_and_streams_above_the_threshold(chained, tmp_path, capsys):
    from vopdata.cli import main

    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"train": tiny_config(max_steps=2, eval_every=2).to_dict()}))
    base = [str(chained), "--config", str(cfg), "--loader-workers", "0"]
    assert main(["train", *base, "--out", str(tmp_path / "small")]) == 0
    assert "loader: in-memory (" in capsys.readouterr().out
    assert main(["train", *base, "--out", str(tmp_path / "big"), "--stream-above", "1e-5"]) == 0
    out = capsys.readouterr().out
    assert "loader: stream (0.000" in out and "> --stream-above 1e-05 GB)" in out
    start = read_log(tmp_path / "big" / "log.jsonl")[0]
    assert start["loader"] == "stream" and start["train_samples"] is None
    # The global batch is the config's even where one shard holds fewer samples (here 100).
    big = tiny_config(max_steps=2, eval_every=2, batch_size=128).to_dict()
    cfg.write_text(json.dumps({"train": big}))
    assert main(["train", *base, "--out", str(tmp_path / "b2"), "--stream"]) == 0
    assert read_log(tmp_path / "b2" / "log.jsonl")[0]["global_batch"] == 128
    assert main(["train", *base, "--out", str(tmp_path / "f"), "--stream-above", "0"]) == 2
    assert "--stream-above: must be > 0 GB" in capsys.readouterr().err


def test_a_damaged_shard_met_mid_stream_is_one_line_or_skipped_and_counted(tmp_path, capsys,
                                                                            monkeypatch):  # fmt: skip
    # Issue 28: through a DataLoader worker process, a damaged training shard stops the run
    # in one line naming it; with --skip-damaged its readable part is used (or it is skipped),
    # each damaged shard is said once, with the samples lost, and the run completes.
    import os
    import shutil

    from vopdata.cli import main
    from vopdata.io import read_manifest

    monkeypatch.setenv("VOPDATA_CACHE_DIR", str(tmp_path / "cache"))
    clean = write_dataset(tmp_path / "clean", shards=5, envs=2, steps=30)
    data, val = tmp_path / "data", tmp_path / "val"
    shutil.copytree(clean, data)
    val.mkdir()
    (data / "shard-00004.mcap").rename(val / "shard-00004.mcap")
    # The run reads DATA's first shard before it starts; these two it meets only in the stream.
    cut, flip = data / "shard-00002.mcap", data / "shard-00003.mcap"
    lost = next(s["samples"] for s in read_manifest(data)["shards"] if s["path"] == cut.name)
    os.truncate(cut, cut.stat().st_size // 2)  # no complete chunk is left
    raw = bytearray(flip.read_bytes())
    raw[-40] ^= 0xFF  # its chunks intact, its sha256 no longer the manifest's
    flip.write_bytes(bytes(raw))
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"train": tiny_config(max_steps=12, batch_size=8).to_dict()}))
    base = ["train", str(data), "--val", str(val), "--config", str(cfg), "--stream",
            "--loader-workers", "1", "--shuffle-buffer", "8"]  # fmt: skip

    assert main([*base, "--out", str(tmp_path / "refused")]) == 2
    out = capsys.readouterr()
    assert "Traceback" not in out.err + out.out
    assert out.err.count("\n") == 1 and "damaged shard" in out.err and "--skip-damaged" in out.err
    assert cut.name in out.err or flip.name in out.err  # whichever the worker met first

    assert main([*base, "--out", str(tmp_path / "run"), "--skip-damaged", "--json"]) == 0
    out = capsys.readouterr()
    assert "Traceback" not in out.err + out.out
    said = [line for line in out.out.splitlines() if "met by the stream" in line]
    assert 1 <= len(said) <= 2 and all(line.startswith("--skip-damaged: skipped") for line in said)
    assert sum(line.count(cut.name) for line in said) == 1
    assert sum(line.count(flip.name) for line in said) == 1
    assert sum(int(line.split("skipped ")[1].split(" samples")[0]) for line in said) == lost
    assert json.loads(out.out.strip().splitlines()[-1])["step"] == 12
