"""examples/train_policy.py: PPO on the wrapped env, and its saved policy drives the collector."""

from __future__ import annotations

import importlib.util
import json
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
    res = ex.train(ex.parse(args))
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


@pytest.mark.parametrize(
    ("variant", "size", "drive"),
    [("basic", 365, []), ("reward", 365, []), ("input", 413, ["pred"]), ("gt", 365 + 720, ["gt"])],
)
def test_every_ablation_variant_trains_and_drives_the_collector(tmp_path, variant, size, drive):
    from vopdata.export import export_model
    from vopdata.models import vopnet
    from vopdata.policy.layout import LAYOUT_FILE

    torch.manual_seed(0)
    net = vopnet(beams=360, history=3, directions=24, arch=((1, 8, 1, 2),), hidden=16).eval()
    (pred,) = export_model(net, tmp_path / "vopnet.ts")
    out = tmp_path / f"{variant}.pt"
    ex = _example()
    res = ex.train(ex.parse(["--variant", variant, "--predictor", str(pred), "--scenario", "demo",
                             "--envs", "2", "--n-steps", "8", "--updates", "1", "--out", str(out)]))  # fmt: skip
    assert res["obs_size"] == size and res["env_steps"] == 16
    extra = {LAYOUT_FILE: ""}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.load(str(out), _extra_files=extra)
    region = {"basic": "none", "reward": "none", "input": "vopnet", "gt": "gt"}[variant]
    assert json.loads(extra[LAYOUT_FILE])["region"] == region
    flags = ["--predictor", {"pred": str(pred), "gt": "gt"}[drive[0]]] if drive else []
    rc = main(["collect", "sim", "--scenario", "demo", "--out", str(tmp_path / "run"),
               "--shards", "1", "--envs", "2", "--steps", "6", "--warmup-steps", "0",
               "--driver", str(out), *flags, "--no-label", "--quiet"])  # fmt: skip
    assert rc == 0
    assert np.isfinite(load_samples(tmp_path / "run", cache=False).command).all()


def test_the_only_reward_wrapper_keeps_the_observation_and_adds_r_vo():
    from vopdata.envs import NavVectorEnv, VOPNetWrapper

    seen = VOPNetWrapper(NavVectorEnv("demo", num_envs=2), ground_truth=True)
    blind = VOPNetWrapper(NavVectorEnv("demo", num_envs=2), ground_truth=True, observe=False)
    plain = NavVectorEnv("demo", num_envs=2)
    assert blind.single_observation_space == plain.single_observation_space
    o_seen, _ = seen.reset(seed=3)
    o_blind, _ = blind.reset(seed=3)
    o_plain, _ = plain.reset(seed=3)
    assert o_blind.shape == o_plain.shape and np.array_equal(o_blind, o_plain)
    assert np.array_equal(o_seen[:, : o_plain.shape[1]], o_plain)
    act = np.tile([[3.0, 0.0, 0.0]], (2, 1))  # fast enough to leave most regions
    _, r_seen, *_ = seen.step(act)
    _, r_blind, *_ = blind.step(act)
    _, r_plain, *_ = plain.step(act)
    assert np.array_equal(r_blind, r_seen)  # the same r_VO with and without the region seen
    assert (r_blind <= r_plain + 1e-12).all() and (r_blind < r_plain).any()
