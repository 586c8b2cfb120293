"""vopnet-static: the in-network prior equals baseline 3, an untrained model scores like it,
it exports with the prior inside, and `vopdata train --model` builds and records it."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from train.vopsynth import TINY_MODEL, tiny_config, write_dataset
from warncapture import captured

from vopdata.errors import ConfigError
from vopdata.evaluate.baselines import static_world_labels, static_world_regions
from vopdata.labels.metrics import region_metrics
from vopdata.models import (
    MODELS,
    StaticPriorVOPNet,
    VOPNet,
    load_model_from_checkpoint,
    read_checkpoint,
    vopnet,
    vopnet_static,
)
from vopdata.models.runtime import load_predictor, predict
from vopdata.records import LabelMeta


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("static") / "ds", shards=2)


def _meta(d: int = 24) -> LabelMeta:
    return LabelMeta(config_id="t", directions=d, v_max=4.5, horizon=2.0, robot_radius=0.3)


def test_prior_equals_baseline_3_on_random_scans() -> None:
    rng = np.random.default_rng(3)
    scans = rng.uniform(-0.5, 12.0, (40, 2, 90)).astype(np.float32)  # (B, T, N)
    scans[rng.random(scans.shape) < 0.1] = np.inf
    scans[rng.random(scans.shape) < 0.05] = np.nan
    scans[10:, -1] = np.where(scans[10:, -1] <= 0.3, 7.0, scans[10:, -1])  # some free of overlap
    for d in (90, 64):  # same grid as the beams, and another one
        meta = _meta(d)
        model = vopnet_static(beams=90, history=2, directions=d, robot_radius=0.3, horizon=2.0)
        prior = model.prior(torch.from_numpy(scans)).numpy()  # (B, d)
        expected = static_world_regions(scans[:, -1], meta)  # (B, d, 2)
        np.testing.assert_allclose(prior, expected[..., 1], atol=1e-6, rtol=0)
        assert (expected[:10, :, 1] == 0).all(axis=1).any()  # the overlap case is exercised
        assert prior[10:].max() > 1.0 and (prior[10:] < 4.5).any()  # and real limits


@pytest.mark.parametrize(("beams", "directions", "window"),
                         [(360, 360, 20), (90, 64, 6), (40, 360, 3), (360, 72, 20)])  # fmt: skip
def test_windowed_prior_gives_the_dense_references_bits(beams, directions, window) -> None:
    from vopdata.models.static_prior import _trig_tables, static_prior, static_prior_dense

    rng = np.random.default_rng(beams + directions)
    # Far returns and misses, some near ones (the pairs the window leaves to the all-direction
    # path) in the first 24 samples, and a return within r_A (the sample reads 0) in 4 more.
    scans = rng.uniform(1.5, 11.0, (48, beams))
    near = rng.random(scans.shape) < 0.3
    near[24:] = False
    scans[near] = rng.uniform(0.31, 1.5, near.sum())
    scans[rng.random(scans.shape) < 0.1] = np.inf
    scans[rng.random(scans.shape) < 0.05] = np.nan
    scans[24:28, 0] = 0.25
    scan = torch.from_numpy(scans.astype(np.float32))  # (B, N)
    tables = _trig_tables(beams, directions)
    args = (10.0, 4.5, 2.0, 0.3)
    fast = static_prior(scan, *tables, *args, window=window)  # (B, d)
    dense = static_prior_dense(scan, *tables, *args)
    assert torch.equal(fast, dense)
    assert (dense[24:28] == 0).all() and (dense[28:] > 1.0).any()  # overlap, open space
    assert ((dense[:24] > 0) & (dense[:24] < 1.0)).any()  # near returns limit directions


def test_scripted_variant_runs_the_windowed_prior_exactly() -> None:
    from vopdata.models.static_prior import _trig_tables, static_prior_dense

    model = vopnet_static(beams=360, history=2, directions=360).eval()
    x = torch.from_numpy(
        np.random.default_rng(1).uniform(0.35, 3.0, (6, 2, 360)).astype(np.float32)
    )
    scripted = torch.jit.script(model)
    assert torch.equal(scripted(x), model(x))
    ref = static_prior_dense(x[:, -1], *_trig_tables(360, 360), 10.0, 4.5, 2.0, 0.3)
    assert torch.equal(model.prior(x), ref)


def test_untrained_variant_scores_like_baseline_3(dataset) -> None:
    from vopdata.io import load_samples
    from vopdata.train.data import choose_label_set, make_train_arrays

    arr = load_samples([str(p) for p in sorted(Path(dataset).rglob("*.mcap"))], history=5)
    label_set = choose_label_set(arr, None, "DATA")
    data = make_train_arrays(arr, label_set, ego_motion=False)
    meta = data.meta
    torch.manual_seed(0)
    model = vopnet_static(
        beams=int(data.scans.shape[1]),
        history=5,
        directions=meta.directions,
        v_max=meta.v_max,
        range_max=float(arr.geometry.range_max),
        robot_radius=meta.robot_radius,
        horizon=meta.horizon,
        **TINY_MODEL,
    ).eval()
    pred = predict(model, data).numpy()  # (S, d, 2)
    base = static_world_labels(arr, data.rows.numpy(), meta)  # (S, d, 2)
    np.testing.assert_allclose(pred[..., 1], base[..., 1], atol=1e-6, rtol=0)
    target = data.labels.numpy()
    got, want = region_metrics(pred, target), region_metrics(base, target)
    assert got["iou"] == pytest.approx(want["iou"], abs=2e-3)
    assert got["mse"] == pytest.approx(want["mse"], abs=2e-3)
    # ... and the paper's model, untrained, does not: the prior is what makes the difference.
    plain = vopnet(
        beams=int(data.scans.shape[1]), history=5, directions=meta.directions, **TINY_MODEL
    ).eval()
    assert region_metrics(predict(plain, data).numpy(), target)["iou"] < want["iou"] - 0.05


def test_output_bounds_and_gradients_reach_the_backbone() -> None:
    torch.manual_seed(1)
    model = vopnet_static(beams=36, history=3, directions=24, **TINY_MODEL)
    x = torch.rand(8, 3, 36) * 10
    target = torch.rand(8, 24, 2).sort(-1).values * 4.5
    for _ in range(2):  # the zeroed last layer learns first, then the backbone gets gradients
        model.zero_grad()
        torch.nn.functional.mse_loss(model(x), target).backward()
        with torch.no_grad():
            for p in model.parameters():
                if p.grad is not None:
                    p -= 0.1 * p.grad
    assert model.features[0][1].weight.grad.abs().sum() > 0
    y = model(x)
    assert ((0 <= y[..., 0]) & (y[..., 0] <= y[..., 1]) & (y[..., 1] <= 4.5)).all()


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match="robot_radius"):
        vopnet_static(robot_radius=-1.0)
    with pytest.raises(ConfigError, match="correction"):
        vopnet_static(correction=float("nan"))
    with pytest.raises(ConfigError, match="model_name"):
        tiny_config(model_name="resnet")


def test_train_export_and_load_predictor(dataset, tmp_path, capsys) -> None:
    from vopdata.cli import main

    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"train": tiny_config(max_steps=3).to_dict()}))
    run = tmp_path / "run"
    argv = ["train", str(dataset), "--config", str(cfg), "--out", str(run), "--quiet"]
    assert main([*argv, "--model", "vopnet-static"]) == 0
    ckpt = read_checkpoint(run / "last.pt")
    assert ckpt["model_name"] == "vopnet-static"
    assert ckpt["model_config"]["robot_radius"] == pytest.approx(
        ckpt["label_config"]["robot_radius"]
    )
    model, _ = load_model_from_checkpoint(run / "last.pt")
    assert type(model) is StaticPriorVOPNet
    # Resuming with another model is refused by name.
    assert main([*argv, "--model", "vopnet"]) == 2
    assert "model_name" in capsys.readouterr().err

    with captured() as (caught, records):
        out = str(tmp_path / "m.ts")
        code = main(["export", str(run / "last.pt"), "--out", out, "--format", "export"])
    assert code == 0
    assert not [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)]
    assert not records
    x = torch.rand(5, 5, 36) * 12
    x[0, -1, :3] = float("inf")
    with torch.no_grad():
        eager = model(x)
    for name in ("m.ts", "m.pt2", "last.pt"):
        path = run / name if name.endswith(".pt") else tmp_path / name
        pred = load_predictor(path)
        assert (pred.history, pred.beams, pred.directions) == (5, 36, 24)
        out = torch.from_numpy(pred.predict(x.numpy()))
        torch.testing.assert_close(out, eager, atol=1e-5, rtol=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit.load is "deprecated"
        plain = torch.jit.load(str(tmp_path / "m.ts"))  # plain torch runs the prior
    torch.testing.assert_close(plain(x), eager, atol=1e-5, rtol=0)
    # fp16 weights: the prior's float64 tables stay float64, so v_hi keeps the prior's value.
    assert main(["export", str(run / "last.pt"), "--out", str(tmp_path / "h.ts"), "--half"]) == 0
    half = torch.from_numpy(load_predictor(tmp_path / "h.ts").predict(x.numpy()))
    torch.testing.assert_close(half, eager, atol=2e-2, rtol=0)


def test_help_lists_every_model(capsys) -> None:
    from vopdata.cli import main

    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name in MODELS:
        assert name in text
    assert "vopnet" in text and "TrainConfig.model_name: vopnet" in text


def test_checkpoint_without_model_name_is_vopnet(tmp_path) -> None:
    from vopdata.models import CHECKPOINT_FORMAT, CHECKPOINT_VERSION

    model = vopnet(beams=36, history=2, directions=24, **TINY_MODEL).eval()
    ckpt = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "model_config": model.config.to_dict(),
        "model_state": model.state_dict(),
        "train_config": {},
        "label_config": {},
        "schema_version": "1.0.0",
        "metrics": {},
        "step": 1,
    }
    torch.save(ckpt, tmp_path / "old.pt")
    loaded, _ = load_model_from_checkpoint(tmp_path / "old.pt")
    assert type(loaded) is VOPNet
    ckpt["model_name"] = "nope"
    torch.save(ckpt, tmp_path / "bad.pt")
    with pytest.raises(Exception, match="unknown model 'nope'"):
        load_model_from_checkpoint(tmp_path / "bad.pt")
