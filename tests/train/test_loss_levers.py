"""Issue 24's loss levers: weighting moving-obstacle samples, and a penalty on the correction."""

from __future__ import annotations

import numpy as np
import pytest
from train.vopsynth import tiny_config

from vopdata.errors import ConfigError
from vopdata.evaluate.core import sample_context
from vopdata.io import load_samples
from vopdata.models.inputs import make_train_arrays
from vopdata.train import expand_paths, split_shards, train
from vopdata.train.config import StreamConfig
from vopdata.train.loop import moving_weights

LABEL = "d24_v4.5_h1.0_r0.35_exact"


def test_moving_samples_get_the_weight_and_the_rest_one(tiny_dataset) -> None:
    arr = load_samples([tiny_dataset], history=5)
    data = make_train_arrays(arr, LABEL, ego_motion=False)
    w = moving_weights(arr, data, 3.0).numpy()
    moving = sample_context(arr, data.rows.numpy(), data.meta.robot_radius)["dominant_moving"]
    assert 0 < moving.sum() < moving.size  # the synthetic scenes have both kinds
    assert np.array_equal(w, np.where(moving, 3.0, 1.0).astype(np.float32))


def test_weighted_and_penalised_runs_train_and_their_limits_are_named(tiny_dataset, tmp_path):
    split = split_shards(expand_paths([tiny_dataset]), val_fraction=0.34, seed=0)
    runs = {}
    for name, extra in {"plain": {}, "weighted": {"moving_weight": 4.0},
                        "penalised": {"prior_penalty": 0.5}}.items():  # fmt: skip
        cfg = tiny_config(max_steps=3, eval_every=3, ckpt_every=3, model_name="vopnet-static",
                          **extra)  # fmt: skip
        runs[name] = train(cfg, split, tmp_path / name, verbose=False)
    # Each lever changes what the steps compute, so the weights (and val metrics) differ.
    assert runs["weighted"].metrics["mse"] != runs["plain"].metrics["mse"]
    assert runs["penalised"].metrics["mse"] != runs["plain"].metrics["mse"]
    with pytest.raises(ConfigError, match="prior_penalty.*vopnet-static"):
        tiny_config(prior_penalty=0.5)  # the paper's model has no prior
    with pytest.raises(ConfigError, match="moving_weight"):
        tiny_config(moving_weight=0.0)
    cfg = tiny_config(max_steps=1, moving_weight=2.0)
    with pytest.raises(ConfigError, match="moving_weight=2: needs the in-memory loader"):
        train(
            cfg,
            split,
            tmp_path / "s",
            verbose=False,
            stream=StreamConfig(shuffle_buffer=64, workers=0),
        )
