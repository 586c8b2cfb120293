"""`vopdata label` (vopdata.labels.dataset) through the real CLI entry point."""

from __future__ import annotations

import json

import numpy as np
import pytest
from synthetic import write_synthetic

from vopdata.cli import main
from vopdata.io import load_samples
from vopdata.io.shard import ShardWriter
from vopdata.records import ScanGeometry


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_label_then_relabel_side_by_side_and_replace(capsys, synthetic_dataset):
    rc, out, _ = run_cli(capsys, "label", str(synthetic_dataset), "--no-progress",
                         "--directions", "24")  # fmt: skip
    assert rc == 0 and "2 shards labelled" in out
    rc, out, _ = run_cli(capsys, "label", str(synthetic_dataset), "--no-progress",
                         "--directions", "24")  # fmt: skip
    assert "0 shards labelled, 2 already labelled" in out  # resume: nothing redone
    rc, _, _ = run_cli(capsys, "label", str(synthetic_dataset), "--no-progress",
                       "--directions", "24", "--horizon", "2.0")  # fmt: skip
    a = load_samples(synthetic_dataset, cache=False)
    assert sorted(a.labels) == ["d24_v4.5_h1.0_r0.35_exact", "d24_v4.5_h2.0_r0.35_exact"]
    lab1, lab2 = a.labels["d24_v4.5_h1.0_r0.35_exact"], a.labels["d24_v4.5_h2.0_r0.35_exact"]
    assert lab1.shape == (72, 24, 2) and not np.isnan(lab1).any()
    assert not np.array_equal(lab1, lab2) and not np.isnan(lab2).any()
    rc, out, _ = run_cli(capsys, "validate", str(synthetic_dataset))
    assert rc == 0, out
    rc, _, _ = run_cli(capsys, "label", str(synthetic_dataset), "--no-progress",
                       "--directions", "24", "--replace")  # fmt: skip
    a = load_samples(synthetic_dataset, cache=False)
    assert list(a.labels) == ["d24_v4.5_h1.0_r0.35_exact"]
    m = json.loads((synthetic_dataset / "manifest.json").read_text())
    assert list(m["label_sets"]) == ["d24_v4.5_h1.0_r0.35_exact"]


def test_labels_match_scalar_api_on_stored_states(synthetic_dataset):
    from vopdata.labels import LabelConfig, labels_from_records
    from vopdata.labels.dataset import label_dataset

    cfg = LabelConfig(directions=36)
    label_dataset(synthetic_dataset, config=cfg, progress=False)
    a = load_samples(synthetic_dataset, cache=False)
    expect = labels_from_records(a.robot.astype(np.float64), a.obstacles.astype(np.float64), cfg)
    np.testing.assert_allclose(a.labels[cfg.config_id], expect, atol=1e-6)


def test_shard_without_obstacles_is_reported_unlabelled(capsys, tmp_path):
    from dataclasses import replace

    from synthetic import synthetic_batch

    rng = np.random.default_rng(0)
    with ShardWriter(tmp_path / "real.mcap", scenario="bag", geometry=ScanGeometry(beams=8)) as w:
        w.write_step(replace(synthetic_batch(rng, 0, 1, 8, 2, 5), obstacles=None))
    rc, out, _ = run_cli(capsys, "label", str(tmp_path / "real.mcap"), "--no-progress")
    assert rc == 0 and "1 unlabelled" in out and "real.mcap (1 samples without obstacle" in out


def test_label_workers_equal_serial(tmp_path):
    from vopdata.labels import LabelConfig
    from vopdata.labels.dataset import label_dataset

    cfg = LabelConfig(directions=36)
    a_dir = write_synthetic(tmp_path / "a", shards=2)
    b_dir = write_synthetic(tmp_path / "b", shards=2)
    label_dataset(a_dir, config=cfg, workers=1, progress=False)
    label_dataset(b_dir, config=cfg, workers=2, progress=False)
    la = load_samples(a_dir, cache=False).labels[cfg.config_id]
    lb = load_samples(b_dir, cache=False).labels[cfg.config_id]
    np.testing.assert_array_equal(la, lb)


def test_label_bad_config_is_one_line(capsys, synthetic_dataset):
    rc, _, err = run_cli(capsys, "label", str(synthetic_dataset), "--directions", "0")
    assert rc == 2 and "directions" in err and err.count("\n") == 1


def test_label_on_local_ray_equals_serial(tmp_path):
    ray = pytest.importorskip("ray")

    from vopdata.labels import LabelConfig
    from vopdata.labels.dataset import label_dataset

    cfg = LabelConfig(directions=24)
    a_dir = write_synthetic(tmp_path / "a", shards=2)
    b_dir = write_synthetic(tmp_path / "b", shards=2)
    label_dataset(a_dir, config=cfg, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, ignore_reinit_error=True)
    try:
        label_dataset(b_dir, config=cfg, ray_address="local", progress=False)
    finally:
        ray.shutdown()
    np.testing.assert_array_equal(load_samples(a_dir, cache=False).labels[cfg.config_id],
                                  load_samples(b_dir, cache=False).labels[cfg.config_id])  # fmt: skip


def test_label_labels_the_rest_and_refuses_a_damaged_shard_in_one_line(
    capsys, tmp_path, monkeypatch
):
    from synthetic import synthetic_batch

    import vopdata.io.shard as shard_mod

    monkeypatch.setattr(shard_mod, "CHUNK_SIZE", 2048)
    rng = np.random.default_rng(0)
    ds = tmp_path / "ds"
    for name in ("a.mcap", "d.mcap"):
        with ShardWriter(ds / name, scenario="s", geometry=ScanGeometry(beams=64)) as w:
            for t in range(30):
                w.write_step(synthetic_batch(rng, t, 2, 64, 2, 50))
    data = (ds / "d.mcap").read_bytes()
    (ds / "d.mcap").write_bytes(data[: len(data) // 2])
    before = (ds / "d.mcap").read_bytes()
    rc, out, err = run_cli(capsys, "label", str(ds), "--no-progress")
    # The good shard is labelled and the count says so; the damaged one is refused in one line.
    assert rc == 2 and "1 shards labelled" in out and "1 damaged" in out
    (line,) = err.strip().splitlines()
    assert "1 damaged shard, not labelled:" in line and str(ds / "d.mcap") in line
    assert "vopdata validate" in line and "re-collect it" in line and "Traceback" not in err
    assert (ds / "d.mcap").read_bytes() == before
    assert len(load_samples(ds / "a.mcap", cache=False).labels) == 1


def test_a_bad_stored_obstacle_row_names_the_shard(capsys, tmp_path):
    """A row no kind can use is a data fault of that shard, not a config error."""
    from synthetic import synthetic_batch

    from vopdata.schema import OBS_KIND

    rng = np.random.default_rng(0)
    with ShardWriter(tmp_path / "bad.mcap", scenario="s", geometry=ScanGeometry(beams=36)) as w:
        for t in range(4):
            b = synthetic_batch(rng, t, 2, 36, 2, 50)
            b.obstacles[:, 0, OBS_KIND] = 7  # no such kind
            w.write_step(b)
    rc, _, err = run_cli(capsys, "label", str(tmp_path / "bad.mcap"), "--no-progress")
    assert rc == 2 and err.count("\n") == 1
    assert "bad.mcap: a stored obstacle row cannot be labelled" in err
    assert "unknown kind 7 (OBS_KIND; known: 0 circle, 1 box, 2 segment, 3 polygon)" in err
    assert "re-collect it" in err


def test_label_takes_quiet_like_every_verb_and_the_old_spelling(capsys, synthetic_dataset):
    for flag in ("--quiet", "--no-progress"):
        rc, _, err = run_cli(capsys, "label", str(synthetic_dataset), flag, "--directions", "12")
        assert rc == 0 and "label " not in err  # no progress bar on stderr


def test_ray_without_a_cluster_is_one_line_about_our_flag(capsys, synthetic_dataset, monkeypatch):
    """Ray's own message names its `--address` flag; ours names --ray. No network is touched:
    ray.init is replaced by one that fails as Ray does when nothing answers."""
    ray = pytest.importorskip("ray")

    def no_cluster(*args, **kwargs):
        raise ConnectionError("Could not find any running Ray instance. Please specify the one "
                              "to connect to by setting `--address` flag")  # fmt: skip

    monkeypatch.setattr(ray, "init", no_cluster)
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    rc, _, err = run_cli(capsys, "label", str(synthetic_dataset), "--ray", "auto", "--quiet")
    assert rc == 2 and err.count("\n") == 1
    assert "--ray auto: no running Ray cluster found there" in err
    assert "`--address` flag" not in err
