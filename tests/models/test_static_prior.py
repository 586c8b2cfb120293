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
@pytest.mark.parametrize("capacity", [0, 32, 1000])  # close returns per sample the fixed path takes
def test_windowed_prior_gives_the_dense_references_bits(
    beams, directions, window, capacity
) -> None:
    """Each path of the windowed prior (listed close pairs when a sample has more than
    ``capacity`` close returns, else the fixed-size path) gives the dense reference's bits."""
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
    fast = static_prior(scan, *tables, *args, window=window, near=capacity)  # (B, d)
    dense = static_prior_dense(scan, *tables, *args)
    assert torch.equal(fast, dense)
    # Batch of one, as deployed: the fixed path for samples with few close returns.
    one = torch.cat([static_prior(scan[i : i + 1], *tables, *args, window=window, near=capacity)
                     for i in range(0, 48, 5)])  # fmt: skip
    assert torch.equal(one, dense[0:48:5])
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


def _golden_inputs(beams: int, batch: int = 4, history: int = 3):
    """(B, T, N) scans and (B, T, 3) odometry from formulas: returns 1.5-5.5 m, a few close
    ones in sample 1 (the fixed path), all close in sample 2 (more than PRIOR_NEAR)."""
    j = torch.arange(beams, dtype=torch.float32)
    scans = torch.stack([torch.stack([3.5 + 2.0 * torch.sin(0.07 * j * (t + 1) + b)
                                      for t in range(history)]) for b in range(batch)])  # fmt: skip
    scans[1, -1, 10:30] = 0.5 + 0.01 * j[10:30]
    scans[2, -1, :] = 0.6 + 0.25 * torch.cos(0.05 * j)
    scans[0, -1, 3] = float("inf")
    scans[3, 0, 7] = float("nan")
    t = torch.arange(history, dtype=torch.float32)
    odom = torch.stack([torch.stack([0.05 * t * (b + 1), -0.02 * t, 0.01 * t * b], -1)
                        for b in range(batch)])  # fmt: skip
    return scans, odom


# Outputs of the deterministic ego-motion vopnet-static (90 beams, 180 directions: the windowed
# prior) on _golden_inputs(90), computed before the prior's static-shape tables (commit 469c3b1).
GOLDEN_STATIC = {
    (0, 0): (1.441020, 2.695104),
    (0, 90): (0.474922, 1.063745),
    (0, 151): (0.764472, 1.603596),
    (1, 0): (1.953549, 3.653159),
    (1, 90): (0.134080, 0.300410),
    (1, 151): (0.474430, 0.995246),
    (2, 0): (0.705011, 1.318210),
    (2, 151): (0.194294, 0.407618),
    (3, 37): (0.569666, 1.209264),
    (3, 90): (0.433147, 0.970284),
}
GOLDEN_PRIOR_MEAN = (1.5205616, 1.0205278, 0.1004598, 1.5081651)  # m/s per sample, same model


def _golden_static() -> StaticPriorVOPNet:
    from export.test_export import _deterministic

    return _deterministic(vopnet_static(beams=90, history=3, directions=180, ego_motion=True,
                                        **TINY_MODEL))  # fmt: skip


def test_outputs_equal_those_before_the_static_shape_prior() -> None:
    """The eager model's outputs (batch and batch of one) and its prior are those of the code
    before the change, to float tolerance, on every path of the prior."""
    model = _golden_static()
    x, odom = _golden_inputs(90)
    with torch.no_grad():
        batch = model(x, odom)
        one = torch.cat([model(x[i : i + 1], odom[i : i + 1]) for i in range(4)])
        prior = model.prior(x)
    for (b, k), expected in GOLDEN_STATIC.items():
        assert batch[b, k].tolist() == pytest.approx(expected, abs=1e-5)
        assert one[b, k].tolist() == pytest.approx(expected, abs=1e-5)
    assert prior.mean(dim=1).tolist() == pytest.approx(GOLDEN_PRIOR_MEAN, abs=1e-6)
    assert batch[..., 1].std() > 0.5  # not a constant


def test_exports_hold_both_branches_of_the_prior(tmp_path) -> None:
    """TorchScript and ``.pt2`` give the eager outputs with few close returns (the fixed-size
    branch) and with more than PRIOR_NEAR (the other branch), at batch sizes 1 and 4, and
    exporting stays warning-clean."""
    from vopdata.export import export_model
    from vopdata.models.runtime import load_exported

    model = _golden_static()
    x, odom = _golden_inputs(90)
    with captured() as (caught, records):
        paths = export_model(model, tmp_path / "s.ts", format="export")
    assert not [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)]
    assert not records
    with torch.no_grad():
        eager = model(x, odom)
    for path in paths:
        net, _ = load_exported(path)
        torch.testing.assert_close(net(x, odom), eager, atol=1e-5, rtol=0)
        for i in range(4):  # sample 2 has 90 close returns, the others at most 20
            got = net(x[i : i + 1], odom[i : i + 1])
            torch.testing.assert_close(got, eager[i : i + 1], atol=1e-5, rtol=0)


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
    assert "recommended: --model vopnet-static --ego-motion" in text


def test_model_names_and_summaries_are_one_table() -> None:
    """`train --help` reads the torch-free vopdata.model_names; the registry is built from it."""
    from vopdata.model_names import DEFAULT_MODEL, MODEL_SUMMARIES, RECOMMENDED_MODEL
    from vopdata.models import DEFAULT_MODEL as REGISTRY_DEFAULT
    from vopdata.train import TrainConfig

    assert list(MODELS) == list(MODEL_SUMMARIES)
    assert {n: s.summary for n, s in MODELS.items()} == MODEL_SUMMARIES
    assert DEFAULT_MODEL == REGISTRY_DEFAULT == TrainConfig().model_name == "vopnet"
    assert RECOMMENDED_MODEL in MODELS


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
