"""``vopdata eval``: metrics and breakdowns of a real checkpoint and of the baselines."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from train.vopsynth import TINY_MODEL, write_dataset

from vopdata.errors import CheckpointError, DatasetError
from vopdata.evaluate import evaluate, sample_context
from vopdata.io import load_samples
from vopdata.kinds import clearance
from vopdata.labels.metrics import region_metrics
from vopdata.models import load_model_from_checkpoint
from vopdata.schema import OBSTACLE_FIELDS, ObstacleKind
from vopdata.train import TrainConfig, expand_paths, split_shards, train


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A 2-shard labelled dataset and a checkpoint trained 2 steps on it."""
    root = tmp_path_factory.mktemp("eval")
    ds = write_dataset(root / "ds", shards=2, envs=4, steps=20, episode_len=10, unlabelled_every=9)
    torch.set_num_threads(1)
    cfg = TrainConfig(
        model=TINY_MODEL, batch_size=16, max_steps=2, warmup_steps=1, device="cpu", num_threads=1
    )
    train(cfg, split_shards(expand_paths([ds]), seed=0), root / "run", verbose=False)
    return ds, root / "run" / "best.pt"


def test_clearance_hand_computed():
    ob = np.full((1, 4, OBSTACLE_FIELDS), np.nan)
    ob[0, 0, :7] = [0, ObstacleKind.CIRCLE, 3.0, 0.0, 0.0, 1.0, 1.0]  # r 0.5 at 3 m -> 2.5
    ob[0, 1, :7] = [
        1,
        ObstacleKind.BOX,
        0.0,
        2.0,
        np.pi / 2,
        2.0,
        1.0,
    ]  # rotated: y-extent 1 -> 1.0
    ob[0, 2, :7] = [
        2,
        ObstacleKind.SEGMENT,
        -4.0,
        3.0,
        0.0,
        2.0,
        0.0,
    ]  # ends (-5,3),(-3,3) -> |(-3,3)|
    got = clearance(np.zeros((1, 2)), ob)
    np.testing.assert_allclose(got[0, :3], [2.5, 1.0, np.sqrt(18.0)], atol=1e-9)
    assert np.isnan(got[0, 3])


def test_eval_matches_a_manual_forward_pass_and_breaks_down(trained):
    ds, ckpt = trained
    res = evaluate(ckpt, [ds])
    model, meta = load_model_from_checkpoint(ckpt)
    arr = load_samples(expand_paths([ds]), history=5)
    lid = meta["label_config"]["config_id"]
    labels = arr.labels[lid]
    rows = np.flatnonzero(~np.isnan(labels).any(axis=(1, 2)))
    assert res["dropped_unlabelled"] == len(arr) - rows.size > 0
    # The obvious slow path: one sample at a time.
    with torch.no_grad():
        pred = np.concatenate(
            [model(torch.from_numpy(arr.scans[arr.history[r]][None])).numpy() for r in rows]
        )
    ref = region_metrics(pred, labels[rows])
    for k in ("iou", "mse", "fs", "fu"):
        assert res[k] == pytest.approx(ref[k], rel=1e-5, abs=1e-6)
    assert res["samples"] == rows.size
    for key in ("by_scenario", "by_level", "by_distance", "by_dominant"):
        assert sum(g["samples"] for g in res[key].values()) == rows.size, key
    assert list(res["by_scenario"]) == ["synth"] and res["by_scenario"]["synth"][
        "iou"
    ] == pytest.approx(res["iou"])
    assert set(res["by_level"]) <= {"0", "1", "2"}
    assert set(res["by_dominant"]) <= {"moving", "static"} and "moving" in res["by_dominant"]
    lv = res["by_level"]["1"]
    sel = rows[arr.curriculum_level[rows] == 1]
    sub = np.isin(rows, sel)
    assert lv["iou"] == pytest.approx(region_metrics(pred[sub], labels[sel])["iou"], rel=1e-5)
    ctx = sample_context(arr, rows, meta["label_config"]["robot_radius"])
    assert np.all(np.isfinite(ctx["clearance"]))


def test_cli_json_with_baselines_on_the_same_samples(trained, capsys):
    from vopdata.cli import main
    from vopdata.evaluate.baselines import static_world_labels

    ds, ckpt = trained
    assert main(["eval", str(ckpt), str(ds), "--json", "--baselines"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    res = json.loads(out[0])
    assert {
        "iou",
        "mse",
        "fs",
        "fu",
        "by_scenario",
        "by_level",
        "by_distance",
        "by_dominant",
    } <= set(res)
    assert set(res["baselines"]) == {"static", "cluster"}
    assert all(b["samples"] == res["samples"] for b in res["baselines"].values())
    # A baseline on its own gives the same numbers as under --baselines.
    assert main(["eval", "baseline:static", str(ds), "--json"]) == 0
    alone = json.loads(capsys.readouterr().out)
    assert alone["iou"] == pytest.approx(res["baselines"]["static"]["iou"])
    arr = load_samples(expand_paths([ds]), history=5)
    lid = alone["label_set"]
    rows = np.flatnonzero(~np.isnan(arr.labels[lid]).any(axis=(1, 2)))
    ref = region_metrics(static_world_labels(arr, rows, arr.label_meta[lid]), arr.labels[lid][rows])
    assert alone["mse"] == pytest.approx(ref["mse"])
    # The text report has a row per group.
    assert main(["eval", str(ckpt), str(ds)]) == 0
    text = capsys.readouterr().out
    assert "overall" in text and "scenario synth" in text and "dominant moving" in text


def test_eval_refuses_data_without_the_checkpoint_label_set(trained, tmp_path, capsys):
    from vopdata.cli import main

    _, ckpt = trained
    other = write_dataset(tmp_path / "other", shards=1, envs=2, steps=4, directions=12)
    with pytest.raises(DatasetError, match="no label set 'd24_v4.5_h1.0_r0.35_exact'"):
        evaluate(ckpt, [other])
    assert main(["eval", str(ckpt), str(other)]) == 2
    assert "no label set" in capsys.readouterr().err


def test_eval_refuses_data_of_another_beam_count(trained, tmp_path, capsys):
    from vopdata.cli import main

    _, ckpt = trained
    other = write_dataset(tmp_path / "beams", shards=1, envs=2, steps=4, beams=12, directions=24)
    with pytest.raises(CheckpointError, match="-beam scans, DATA has 12 beams"):
        evaluate(ckpt, [other])
    assert main(["eval", str(ckpt), str(other)]) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_eval_accepts_exports_with_the_checkpoints_numbers(trained, tmp_path, capsys):
    """TorchScript and .pt2 carry the label config, so `vopdata eval` takes them as they are."""
    from vopdata.cli import main
    from vopdata.export import export_checkpoint

    ds, ckpt = trained
    ts, pt2 = export_checkpoint(ckpt, tmp_path / "net.ts", format="export")
    ref = evaluate(ckpt, [ds], device="cpu")
    for path in (ts, pt2):
        res = evaluate(path, [ds], device="cpu")
        assert res["label_set"] == ref["label_set"] and res["samples"] == ref["samples"]
        assert res["checkpoint_step"] == ref["checkpoint_step"]
        for key in ("iou", "mse", "fs", "fu"):  # folded BatchNorm: float rounding only
            assert abs(res[key] - ref[key]) < 1e-4, (path.name, key, res[key], ref[key])
    assert main(["eval", str(ts), str(ds), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["model"] == str(ts)


def test_eval_refuses_a_torch_file_that_is_no_vopdata_model(trained, tmp_path, capsys):
    from vopdata.cli import main

    ds, _ = trained
    torch.save({"model_state": {}}, tmp_path / "other.pt")
    assert main(["eval", str(tmp_path / "other.pt"), str(ds)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "other.pt: not a vopdata VOP-Net checkpoint" in err


def test_eval_splits_by_scenario_across_datasets_given_together(trained, tmp_path):
    ds, ckpt = trained
    other = write_dataset(tmp_path / "other", shards=1, envs=4, steps=20, episode_len=10,
                          scenario="square", seed=5)  # fmt: skip
    both = evaluate(ckpt, [ds, other], device="cpu")
    alone = {p: evaluate(ckpt, [p], device="cpu") for p in (ds, other)}
    names = {p: next(iter(alone[p]["by_scenario"])) for p in (ds, other)}
    assert names[other] == "square" and names[ds] != "square"
    assert set(both["by_scenario"]) == {names[ds], "square"}
    for p in (ds, other):
        got, want = both["by_scenario"][names[p]], alone[p]
        assert got["samples"] == want["samples"]
        assert abs(got["iou"] - want["iou"]) < 1e-6 and abs(got["mse"] - want["mse"]) < 1e-6


def test_the_baselines_flag_takes_no_value_and_baseline_picks_one(trained, capsys):
    """`--baselines CKPT DATA` used to swallow the positionals; now it is a plain flag."""
    from vopdata.cli import main

    ds, ckpt = trained
    assert main(["eval", "--baselines", str(ckpt), str(ds), "--json", "--max-samples", "40"]) == 0
    assert set(json.loads(capsys.readouterr().out)["baselines"]) == {"static", "cluster"}
    argv = ["eval", str(ckpt), str(ds), "--baseline", "static", "--json", "--max-samples", "40"]
    assert main(argv) == 0
    assert set(json.loads(capsys.readouterr().out)["baselines"]) == {"static"}


def test_predictions_file_holds_what_the_metrics_were_computed_on(trained, tmp_path, capsys):
    from vopdata.cli import main

    ds, ckpt = trained
    out = tmp_path / "sub" / "preds.npz"
    assert main(["eval", str(ckpt), str(ds), "--json", "--baseline", "static",
                 "--predictions", str(out)]) == 0  # fmt: skip
    res = json.loads(capsys.readouterr().out)
    with np.load(out) as z:
        assert set(z.files) == {"rows", "labels", "model", "static"}
        assert z["model"].shape == z["labels"].shape == (res["samples"], 24, 2)
        assert region_metrics(z["model"], z["labels"])["iou"] == pytest.approx(res["iou"])
        st = region_metrics(z["static"], z["labels"])["mse"]
        assert st == pytest.approx(res["baselines"]["static"]["mse"])
        arr = load_samples(expand_paths([ds]), history=5)
        assert np.array_equal(arr.labels[res["label_set"]][z["rows"]], z["labels"])
    assert not [p for p in out.parent.iterdir() if p != out]  # no temp file left beside it
    # A path that cannot be written is refused in one line before any work.
    (tmp_path / "afile").write_text("x")
    rc = main(["eval", str(ckpt), str(ds), "--predictions", str(tmp_path / "afile" / "p.npz")])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and "--predictions" in line
