"""The training-only decode (vopdata.io.trainread) against load_samples on collected shards:
the same columns, histories and train arrays for a chosen label set, obstacles never parsed,
and damaged shards refused, salvaged and counted exactly as on the full path."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
import torch

from vopdata.cli import main
from vopdata.errors import DamagedDataError
from vopdata.io import cdr, list_shards, load_samples, read_manifest
from vopdata.io import trainread as tr
from vopdata.models.inputs import make_train_arrays
from vopdata.schema import OBSTACLES
from vopdata.train.stream import read_shard

D360 = "d360_v4.5_h1.0_r0.35_exact"
D24 = "d24_v4.5_h1.0_r0.35_exact"


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """Two chained sim shards (6 envs x 30 steps), labelled with d = 360 and then d = 24."""
    out = tmp_path_factory.mktemp("trainread") / "ds"
    assert main(["collect", "sim", "--out", str(out), "--shards", "2", "--envs", "6",
                 "--steps", "30", "--seed", "3", "--chain-shards", "2", "--warmup-steps", "5",
                 "--quiet"]) == 0  # fmt: skip
    assert main(["label", str(out), "--directions", "24", "--quiet"]) == 0
    return out


def _equal(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


@pytest.mark.parametrize("label_set", [D360, D24])
def test_columns_and_train_arrays_equal_load_samples(collected, label_set, monkeypatch):
    monkeypatch.setenv("VOPDATA_CACHE", "off")
    for path in list_shards(collected):
        cols = tr.train_columns(
            path, label_set=label_set, history=5
        )  # FullDecodeNeeded would raise
        ref = load_samples([path], history=5, label_set=label_set)
        for k in ("time_ns", "env", "episode", "step", "scans", "history", "history_padded"):
            assert _equal(getattr(cols, k), getattr(ref, k)), k
        assert _equal(cols.robot, ref.robot[:, :3])
        assert list(cols.labels) == [label_set] and _equal(cols.labels[label_set],
                                                           ref.labels[label_set])  # fmt: skip
        assert cols.label_meta == ref.label_meta
        assert ref.step.max() > 5 and ref.history_padded.any() and not ref.history_padded.all()
        got, damage = read_shard(str(path), label_set=label_set, history=5, ego_motion=True)
        want = make_train_arrays(ref, label_set, ego_motion=True)
        assert damage == ()
        for k in ("scans", "history", "labels", "odom", "rows"):
            assert torch.equal(getattr(got, k), getattr(want, k)), k
        assert (got.dropped, got.meta) == (want.dropped, want.meta)
        # The ego-motion histories the trainer gathers are the same too.
        idx = torch.arange(len(want))
        for g, w in zip(got.gather(idx), want.gather(idx), strict=True):
            assert torch.equal(g, w)


def test_obstacles_and_other_label_sets_are_not_parsed(collected, monkeypatch):
    monkeypatch.setenv("VOPDATA_CACHE", "off")
    seen: list[str] = []
    layout = cdr.layout_of_message

    def spy(msgtype, data):
        seen.append(msgtype)
        assert msgtype != OBSTACLES, "an obstacle message was parsed"
        return layout(msgtype, data)

    monkeypatch.setattr(cdr, "layout_of_message", spy)
    monkeypatch.setattr(tr, "_LAYOUTS", {})  # no layout kept from the other tests' shards
    path = list_shards(collected)[0]
    cols = tr.train_columns(path, label_set=D24, history=1)
    assert sorted(set(seen)) == sorted({"sensor_msgs/msg/LaserScan", "vopdata_msgs/msg/RobotState",
                                        "vopdata_msgs/msg/EpisodeInfo",
                                        "vopdata_msgs/msg/SafeVelocityRegion"})  # fmt: skip
    assert cols.labels[D24].shape[1] == 24  # the d = 360 set's messages were routed past


def test_unlabelled_samples_without_label_messages(tmp_path, monkeypatch):
    # Synthetic shards where some samples have no label message at all: they join as NaN.
    from train.vopsynth import write_dataset

    monkeypatch.setenv("VOPDATA_CACHE", "off")
    folder = write_dataset(tmp_path / "ds", shards=2, episode_len=20, unlabelled_every=7)
    for path in list_shards(folder):
        cols = tr.train_columns(path, label_set=D24, history=5)
        ref = load_samples([path], history=5, label_set=D24)
        assert np.isnan(ref.labels[D24]).any(axis=(1, 2)).sum() > 0
        assert _equal(cols.labels[D24], ref.labels[D24]) and _equal(cols.history, ref.history)


def test_damaged_shards_behave_as_on_the_full_path(collected, tmp_path, monkeypatch):
    monkeypatch.setenv("VOPDATA_CACHE", "off")
    data = tmp_path / "data"
    shutil.copytree(collected, data, ignore=shutil.ignore_patterns(".vopdata*"))
    cut, flip = list_shards(data)
    os.truncate(cut, cut.stat().st_size * 2 // 3)  # no complete chunk with scans survives
    raw = bytearray(flip.read_bytes())
    raw[-40] ^= 0xFF  # in the summary: the chunks read fine, the sha256 is not the manifest's
    flip.write_bytes(bytes(raw))
    for path in (cut, flip):
        with pytest.raises(DamagedDataError) as exc:
            read_shard(str(path), label_set=D360, history=5, ego_motion=False)
        assert path.name in str(exc.value) and "--skip-damaged" in str(exc.value)
        assert "\n" not in str(exc.value)
        got, damage = read_shard(str(path), label_set=D360, history=5, ego_motion=False,
                                    skip_damaged=True)  # fmt: skip
        entry = {s["path"]: s for s in read_manifest(data)["shards"]}[path.name]
        assert len(damage) == 1 and damage[0].samples_expected == entry["samples"]
        if path == cut:  # nothing readable: skipped, and counted as lost
            with pytest.raises(DamagedDataError) as full:
                load_samples([path], history=5, label_set=D360, skip_damaged=True)
            assert got is None and damage == full.value.damage
            assert damage[0].samples_read == 0 and "truncated" in damage[0].reason
            continue
        ref = load_samples([path], history=5, label_set=D360, skip_damaged=True)
        assert damage == ref.damage
        want = make_train_arrays(ref, D360, ego_motion=False)
        assert torch.equal(got.scans, want.scans) and torch.equal(got.labels, want.labels)
        # Every sample read, the shard still reported.
        assert damage[0].reason.startswith("sha256 differs")
        assert damage[0].samples_read == entry["samples"] == len(want.scans)
