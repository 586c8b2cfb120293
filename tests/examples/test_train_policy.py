"""examples/train_policy.py: PPO on the wrapped env, and its saved policy drives the collector."""

from __future__ import annotations

import argparse
import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from vopdata.cli import main  # noqa: E402
from vopdata.io import load_samples  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "train_policy.py"


def _example():
    spec = importlib.util.spec_from_file_location("train_policy", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_few_updates_change_the_policy_and_it_drives_a_collection(tmp_path, capsys):
    from vopdata.export import export_model
    from vopdata.models import vopnet

    torch.manual_seed(0)
    net = vopnet(beams=360, history=3, directions=24, arch=((1, 8, 1, 2),), hidden=16).eval()
    (pred,) = export_model(net, tmp_path / "vopnet.ts")
    out = tmp_path / "policy.pt"
    ex = _example()
    args = ["--predictor", str(pred), "--scenario", "demo", "--envs", "4", "--n-steps", "16",
            "--updates", "2", "--out", str(out)]  # fmt: skip
    res = ex.train(argparse.Namespace(predictor=pred, scenario="demo", envs=4, n_steps=16,
                                      updates=2, vo_weight=1.0, seed=0, out=out))  # fmt: skip
    assert res["param_change"] > 0 and out.is_file()
    assert res["obs_size"] == 360 + 5 + 2 * 24
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        policy = torch.jit.load(str(out))
    cmd = policy(torch.zeros(2, res["obs_size"]))
    assert cmd.shape == (2, 3) and torch.isfinite(cmd).all()
    assert ex.main(args) == 0  # the command line runs too
    rc = main(["collect", "sim", "--scenario", "demo", "--out", str(tmp_path / "next"),
               "--shards", "1", "--envs", "2", "--steps", "10", "--warmup-steps", "0",
               "--driver", str(out), "--predictor", str(pred), "--no-label", "--quiet"])  # fmt: skip
    assert rc == 0
    a = load_samples(tmp_path / "next", cache=False)
    assert len(a) == 20 and np.isfinite(a.command).all()
    # The saved file records what it was trained on: without its --predictor, one line says so.
    rc = main(["collect", "sim", "--scenario", "demo", "--out", str(tmp_path / "bare"),
               "--shards", "1", "--envs", "2", "--steps", "10", "--warmup-steps", "0",
               "--driver", str(out), "--no-label", "--quiet"])  # fmt: skip
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and f"{out}: trained on 413-value observations" in line
    assert "this run gives 365 (no --predictor): pass --predictor MODEL" in line
