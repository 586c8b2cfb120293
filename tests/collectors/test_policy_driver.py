"""A trained policy that reads VOP-Net's prediction drives the collector (the paper's loop)."""

from __future__ import annotations

import hashlib
import warnings

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from vopdata.cli import main  # noqa: E402
from vopdata.collectors.sim.drivers import Observation, PolicyDriver  # noqa: E402
from vopdata.collectors.sim.env import SimEnvs  # noqa: E402
from vopdata.collectors.sim.scenario import load_scenario  # noqa: E402
from vopdata.io import list_shards, load_samples  # noqa: E402

BEAMS, T, D = 360, 3, 24


class _Policy(torch.nn.Module):
    """Drives at 0.2 x the mean predicted v_hi ahead, turning towards the goal."""

    def __init__(self) -> None:
        super().__init__()
        self.d = D

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        d = self.d
        n = x.shape[1] - 2 * d
        region = x[:, n:].reshape(x.shape[0], d, 2)  # row-major (v_lo, v_hi) per direction
        ahead = region[:, d // 2 - 1 : d // 2 + 2, 1].mean(dim=1)  # directions near 0 rad
        goal = x[:, n - 5 : n - 3]
        wz = torch.atan2(goal[:, 1], goal[:, 0])
        return torch.stack([0.2 * ahead, torch.zeros_like(ahead), wz], dim=1)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from vopdata.export import export_model
    from vopdata.models import vopnet

    root = tmp_path_factory.mktemp("policy")
    torch.manual_seed(0)
    net = vopnet(beams=BEAMS, history=T, directions=D, arch=((1, 8, 1, 2),), hidden=16).eval()
    (pred,) = export_model(net, root / "vopnet.ts")
    with warnings.catch_warnings():  # torch deprecates TorchScript; the driver format is ours
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(_Policy()).save(str(root / "policy.pt"))
    return root / "policy.pt", pred


def test_the_driver_feeds_the_policy_the_wrapped_observation(files):
    from vopdata.policy import load_predictor

    policy, pred = files
    drv = PolicyDriver(policy, pred, envs=2)
    rng = np.random.default_rng(0)
    vec = rng.uniform(0.5, 9.0, (2, BEAMS + 5)).astype(np.float32)
    drv.reset(np.ones(2, bool), rng)
    cmd = drv.act(Observation(vec, 10.0), rng)
    p = load_predictor(pred)
    region = p.predict(np.repeat(vec[:, None, :BEAMS], T, axis=1))  # first frame, repeated
    want = _Policy()(torch.from_numpy(np.concatenate([vec, region.reshape(2, -1)], 1)))
    np.testing.assert_allclose(cmd, want.double().numpy(), atol=1e-6)


def test_policy_collection_is_deterministic_and_resumes(files, tmp_path):
    policy, pred = files
    args = ["collect", "sim", "--scenario", "demo", "--shards", "1", "--envs", "3", "--steps",
            "20", "--warmup-steps", "5", "--driver", str(policy), "--predictor", str(pred),
            "--no-label", "--quiet"]  # fmt: skip
    digests = []
    for out in ("a", "b"):
        assert main([*args, "--out", str(tmp_path / out)]) == 0
        digests.append([hashlib.sha256(f.read_bytes()).hexdigest()
                        for f in list_shards(tmp_path / out)])  # fmt: skip
    assert digests[0] == digests[1]
    a = load_samples(tmp_path / "a", cache=False)
    assert np.isfinite(a.command).all() and (np.abs(a.command[:, 0]) > 0).any()
    # The driver's history is part of the env state: a resumed env commands the same.
    sc = load_scenario("demo")
    env = SimEnvs(sc, 2, 3, PolicyDriver(policy, pred, envs=2))
    env.start()
    for _ in range(7):
        env.step()
    saved = env.get_state()
    x = [env.step().command for _ in range(5)]
    other = SimEnvs(sc, 2, 9, PolicyDriver(policy, pred, envs=2))
    other.start()
    other.set_state(saved)
    y = [other.step().command for _ in range(5)]
    np.testing.assert_array_equal(np.stack(x), np.stack(y))


def test_predictor_flag_errors_are_one_line(files, tmp_path, capsys):
    policy, pred = files
    rc = main(["collect", "sim", "--scenario", "demo", "--out", str(tmp_path / "x"),
               "--predictor", str(pred)])  # fmt: skip
    assert rc == 2 and "--predictor: goes with --driver POLICY.pt" in capsys.readouterr().err


def _save(module, path, layout=None):
    """A TorchScript policy file, with the observation layout recorded when one is given."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        extra = layout.extra_files() if layout is not None else {}
        torch.jit.script(module).save(str(path), _extra_files=extra)
    return path


def test_a_policy_checks_its_recorded_layout_before_the_first_step(files, tmp_path, capsys):
    from vopdata.policy.layout import ObservationLayout

    _, pred = files
    trained = ObservationLayout(BEAMS, D, "vopnet")  # the wrapped observation: 365 + 48 values
    torch.manual_seed(0)
    linear = _save(torch.nn.Linear(trained.size, 3), tmp_path / "linear.pt", trained)
    run = ["collect", "sim", "--scenario", "demo", "--shards", "1", "--envs", "2", "--steps",
           "5", "--warmup-steps", "0", "--no-label", "--quiet"]  # fmt: skip
    # Without --predictor: refused in one line that says what to pass.
    rc = main([*run, "--out", str(tmp_path / "a"), "--driver", str(linear)])
    err = capsys.readouterr().err
    (line,) = err.strip().splitlines()
    assert rc == 2 and "Traceback" not in err
    assert line.endswith(
        f"{linear}: trained on 413-value observations (base 365: 360 beams + 5, then a 48-value "
        "region of 24 directions from a VOP-Net predictor); this run gives 365 (no --predictor): "
        "pass --predictor MODEL (a VOP-Net of 24 directions)"
    ), line
    assert not list((tmp_path / "a").glob("*.mcap"))  # refused before any shard was written
    # A policy trained on the sim's vector alone, given a --predictor: told to drop it.
    bare = _save(torch.nn.Linear(BEAMS + 5, 3), tmp_path / "bare.pt", ObservationLayout(BEAMS))
    rc = main([*run, "--out", str(tmp_path / "b"), "--driver", str(bare), "--predictor", str(pred)])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "this run gives 413" in line and line.endswith(": drop --predictor")
    # The matching layout drives, and the recorded file is read by plain torch.jit.load.
    rc = main(
        [*run, "--out", str(tmp_path / "c"), "--driver", str(linear), "--predictor", str(pred)]
    )
    assert rc == 0 and len(load_samples(tmp_path / "c", cache=False)) == 10
    extra = {"vopdata_observation_layout.json": ""}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.load(str(linear), _extra_files=extra)
    assert ObservationLayout.from_extra_files(extra, str(linear)) == trained


def test_an_unrecorded_policy_fed_the_wrong_size_fails_in_one_line(files, tmp_path, capsys):
    _, pred = files
    old = _save(torch.nn.Linear(BEAMS + 5 + 2 * D, 3), tmp_path / "old.pt")  # no layout record
    rc = main(["collect", "sim", "--scenario", "demo", "--shards", "1", "--envs", "2", "--steps",
               "5", "--warmup-steps", "0", "--no-label", "--quiet", "--out", str(tmp_path / "x"),
               "--driver", str(old)])  # fmt: skip
    err = capsys.readouterr().err
    (line,) = err.strip().splitlines()
    assert rc == 2 and "Traceback" not in err
    assert (
        f"{old}: the policy cannot take this run's 365-value observations (no --predictor" in line
    )
    assert "413" in line  # torch's own words give the size it wants
    assert "records no observation layout: pass the --predictor it was trained with" in line
