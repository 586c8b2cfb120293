"""``bench/analyse_transfer.py`` (issue 24's analysis): its breakdowns cover every scored
sample once, agree with ``vopdata eval`` on the same samples, and its per-sample facts are the
obstacle rows' own."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from train.vopsynth import TINY_MODEL, write_dataset

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import analyse_transfer as at  # noqa: E402

from vopdata.evaluate import evaluate  # noqa: E402
from vopdata.io import load_samples  # noqa: E402
from vopdata.schema import OBS_VX, OBS_VY  # noqa: E402
from vopdata.train import TrainConfig, expand_paths, split_shards, train  # noqa: E402


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("transfer")
    ds = write_dataset(root / "ds", shards=2, envs=4, steps=20, episode_len=10)
    torch.set_num_threads(1)
    cfg = TrainConfig(model=TINY_MODEL, batch_size=16, max_steps=2, warmup_steps=1,
                      device="cpu", num_threads=1)  # fmt: skip
    train(cfg, split_shards(expand_paths([ds]), seed=0), root / "run", verbose=False)
    return ds, root / "run" / "best.pt"


def test_breakdowns_cover_every_sample_and_agree_with_eval(study):
    ds, ckpt = study
    res = at.analyse(str(ckpt), ds, None)
    ev = evaluate(ckpt, [ds], baselines=("static", "cluster"), device="cpu")
    assert res["samples"] == ev["samples"] > 0
    assert res["overall"]["model"] == pytest.approx(ev["iou"])
    assert res["overall"]["cluster"] == pytest.approx(ev["baselines"]["cluster"]["iou"])
    for part in ("clearance", "speed", "density"):
        assert sum(v["n"] for v in res[part].values()) == res["samples"]
    # The synthetic scenes hold moving circles, a static post and two walls.
    assert res["speed"]["static"]["n"] > 0 and res["history"]["moving_samples"] > 0
    c = res["correction"]
    assert c["static"]["n"] + c["moving"]["n"] <= res["samples"]


def test_the_history_shift_is_the_nearest_obstacles_speed_times_the_span(study):
    ds, ckpt = study
    ev = evaluate(ckpt, [ds], keep_predictions=True, device="cpu")
    rows = ev["predictions"]["rows"]
    arr = load_samples([ds], history=5)
    ctx = at.context(arr, rows, ev["label_config"]["robot_radius"], history=5)
    i = int(np.flatnonzero(ctx["moving"])[0])
    ob = arr.obstacles[rows[i]]
    speeds = np.hypot(ob[:, OBS_VX], ob[:, OBS_VY])
    assert ctx["speed"][i] in speeds
    period = arr.sample_period_ns * 1e-9
    assert ctx["shift_m"][i] == pytest.approx(ctx["speed"][i] * 4 * period)
    # The crowd: moving obstacles within 3 m (each synthetic row is its own object).
    from vopdata.kinds import clearance

    rob = arr.robot[rows[i]][None, :2]
    near = clearance(rob, ob[None])[0] < at.DENSITY_NEAR
    assert ctx["crowd"][i] == int((near & (speeds > 0.05)).sum())
