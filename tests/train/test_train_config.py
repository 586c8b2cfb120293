"""TrainConfig: resolution order, validation messages, JSON round trip."""

from __future__ import annotations

import json

import pytest

from vopdata.errors import ConfigError
from vopdata.train.config import TrainConfig, resolve_config


def test_file_then_flags_override_defaults(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("train:\n  batch_size: 64\n  lr: 0.01\n  model: {width: 0.5}\n")
    cfg = resolve_config(f, lr=0.002, seed=None)
    assert cfg.batch_size == 64  # from the file
    assert cfg.lr == 0.002  # the flag wins
    assert cfg.seed == TrainConfig().seed  # None flags are ignored
    assert cfg.model == {"width": 0.5}


def test_model_flags_merge_into_the_files_model_keys(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("train:\n  model: {width: 0.5}\n")
    cfg = resolve_config(f, model_kwargs={"temporal_gain": 100.0})
    assert cfg.model == {"width": 0.5, "temporal_gain": 100.0}
    assert resolve_config(f, model_kwargs={"temporal_gain": None}).model == {"width": 0.5}
    with pytest.raises(ConfigError, match="unknown vopnet arguments colour"):
        resolve_config(None, model_kwargs={"colour": 1})


def test_json_round_trip():
    cfg = TrainConfig(history=1, model={"width": 0.5}, time_budget_min=3.0)
    assert TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_unknown_key_is_named(tmp_path):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"batchsize": 3}))
    with pytest.raises(ConfigError, match="unknown key 'batchsize'"):
        resolve_config(f)


@pytest.mark.parametrize(
    ("field", "value"),
    [("fraction", 0.0), ("fraction", 1.5), ("batch_size", 0), ("amp", "fp8"), ("history", 0),
     ("val_fraction", 1.0), ("time_budget_min", -1.0), ("device", "tpu")],
)  # fmt: skip
def test_invalid_values_name_the_field(field, value):
    with pytest.raises(ConfigError, match=f"{field}="):
        TrainConfig(**{field: value})


def test_model_kwargs_may_not_override_data_fields():
    with pytest.raises(ConfigError, match="'beams'"):
        TrainConfig(model={"beams": 10})
