"""vopdata.policy: r_VO on hand-computed cases, histories equal to training's, the predictor."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from synthetic import write_synthetic  # noqa: E402

from vopdata.io import load_samples  # noqa: E402
from vopdata.policy import HistoryBuffer, load_predictor, vo_reward  # noqa: E402
from vopdata.policy.reward import EPS  # noqa: E402


def _region(rows) -> torch.Tensor:
    return torch.tensor([rows], dtype=torch.float64)  # (1, d, 2)


def _vel(speed, theta) -> torch.Tensor:
    return torch.tensor([[speed * math.cos(theta), speed * math.sin(theta)]], dtype=torch.float64)


# d = 4 directions at -pi, -pi/2, 0, pi/2 (the label convention).
REGION = [[0.0, 1.0], [0.5, 2.0], [1.0, 3.0], [0.0, 4.0]]


def test_inside_the_interval_is_zero():
    assert vo_reward(_region(REGION), _vel(2.0, 0.0), k=1).item() == 0.0


def test_on_a_direction_uses_that_directions_bounds():
    # Exactly on direction 2 (theta = 0): its weight 1/EPS swamps the others.
    r = vo_reward(_region(REGION), _vel(4.0, 0.0), k=2).item()
    w2, w3 = 1 / EPS, 1 / (math.pi / 2 + EPS)  # the two nearest: 0 and pi/2
    v_max = (w2 * 3.0 + w3 * 4.0) / (w2 + w3)
    assert r == pytest.approx(v_max - 4.0, abs=1e-12) and r == pytest.approx(-1.0, abs=1e-5)
    r = vo_reward(_region(REGION), _vel(0.5, 0.0), k=2).item()  # below v_lo = 1
    assert r == pytest.approx(-0.5, abs=1e-5)


def test_halfway_is_the_mean_of_its_two_neighbours():
    # theta = pi/4: directions 0 and pi/2 at equal distance, weights equal.
    # v_smin = (1 + 0) / 2 = 0.5, v_smax = (3 + 4) / 2 = 3.5.
    assert vo_reward(_region(REGION), _vel(4.0, math.pi / 4), k=2).item() == pytest.approx(-0.5)
    assert vo_reward(_region(REGION), _vel(0.2, math.pi / 4), k=2).item() == pytest.approx(-0.3)
    assert vo_reward(_region(REGION), _vel(2.0, math.pi / 4), k=2).item() == 0.0


def test_wrap_around_at_plus_minus_pi():
    # theta = 3pi/4 lies between pi/2 (direction 3) and pi = -pi (direction 0), pi/4 from each.
    # v_smax = (4 + 1) / 2 = 2.5; a speed of 3 is 0.5 too fast.
    assert vo_reward(_region(REGION), _vel(3.0, 3 * math.pi / 4), k=2).item() == pytest.approx(-0.5)
    # Just below +pi and just above -pi are the same direction.
    a = vo_reward(_region(REGION), _vel(3.0, math.pi - 1e-9), k=2).item()
    b = vo_reward(_region(REGION), _vel(3.0, -math.pi + 1e-9), k=2).item()
    # Both sit on direction 0 (v_hi = 1); only their far neighbours differ (pi/2 or -pi/2).
    assert a == pytest.approx(-2.0, abs=1e-5) and b == pytest.approx(-2.0, abs=1e-5)


def test_k_weights_by_inverse_distance():
    # theta = pi/6 with k = 3: directions 0 (pi/6 away), pi/2 (pi/3), -pi/2 (2pi/3).
    th = math.pi / 6
    w = np.array([1 / (th + EPS), 1 / (math.pi / 3 + EPS), 1 / (2 * math.pi / 3 + EPS)])
    v_max = (w * [3.0, 4.0, 2.0]).sum() / w.sum()
    got = vo_reward(_region(REGION), _vel(5.0, th), k=3).item()
    assert got == pytest.approx(v_max - 5.0, abs=1e-12)


def test_batched_and_bad_shapes():
    region = _region(REGION).repeat(3, 1, 1)
    vel = torch.cat([_vel(2.0, 0.0), _vel(4.0, math.pi / 4), _vel(0.2, math.pi / 4)])
    np.testing.assert_allclose(vo_reward(region, vel, k=2).numpy(), [0.0, -0.5, -0.3], atol=1e-9)
    with pytest.raises(ValueError, match="velocity must be"):
        vo_reward(region, vel[:2])
    with pytest.raises(ValueError, match="k must be in 1..4"):
        vo_reward(region, vel, k=5)


def test_history_buffer_gives_the_training_loaders_histories(tmp_path):
    """Fed a recorded episode frame by frame, the buffer holds exactly ``scans[history]``."""
    data = write_synthetic(tmp_path / "d", shards=1, envs=3, steps=30, beams=36, episode_len=12)
    a = load_samples(data, history=5, cache=False)
    want = a.scans[a.history]  # (n, T, N) what training sees
    envs = np.unique(a.env)
    buf = HistoryBuffer(len(envs), 5, 36, ego_motion=True)
    rows_of = [np.flatnonzero(a.env == e) for e in envs]  # time order within each env
    steps = min(len(r) for r in rows_of)
    checked = 0
    for t in range(steps):
        rows = np.array([r[t] for r in rows_of])
        scans = a.scans[rows]
        poses = a.robot[rows][:, :3]
        start = (a.step[rows] == 0) | (t == 0)
        if t == 0:
            buf.reset(np.ones(len(envs), bool), scans, poses)
        else:
            buf.step(scans, start, poses)
        np.testing.assert_array_equal(buf.scans, want[rows])
        np.testing.assert_array_equal(buf.poses, a.robot[a.history[rows]][..., :3])
        checked += int(start.sum())
    assert checked > len(envs)  # episodes restarted along the way


def test_load_predictor_runs_an_export_without_the_training_code(tmp_path):
    from vopdata.export import export_model
    from vopdata.models import vopnet

    torch.manual_seed(0)
    net = vopnet(beams=36, history=3, directions=24, arch=((1, 8, 1, 2),), hidden=16).eval()
    (ts,) = export_model(net, tmp_path / "net.ts")
    pred = load_predictor(ts)
    assert (pred.history, pred.beams, pred.directions, pred.source) == (3, 36, 24, "export")
    scans = np.random.default_rng(0).uniform(0.2, 9.0, (4, 3, 36)).astype(np.float32)
    out = pred.predict(scans)
    with torch.no_grad():
        ref = net(torch.from_numpy(scans)).numpy()
    assert out.shape == (4, 24, 2)
    np.testing.assert_allclose(out, ref, atol=1e-5)


@pytest.mark.parametrize("ego_motion", [False, True])
def test_the_predictor_is_callable_like_predict(tmp_path, capsys, ego_motion):
    """What ``load_predictor`` returns, for a checkpoint and for its export through the CLI, is
    callable: arrays or tensors (with grad too) in, ``.predict``'s output out."""
    from vopdata.cli import main
    from vopdata.models import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, vopnet

    torch.manual_seed(0)
    net = vopnet(beams=36, history=3, directions=24, arch=((1, 8, 1, 2),), hidden=16,
                 ego_motion=ego_motion).eval()  # fmt: skip
    ckpt = tmp_path / "best.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
                "model_config": net.config.to_dict(), "model_state": net.state_dict(),
                "train_config": {}, "label_config": None, "schema_version": "1.0.0",
                "metrics": {}, "step": 1}, ckpt)  # fmt: skip
    assert main(["export", str(ckpt), "--out", str(tmp_path / "net.ts")]) == 0
    capsys.readouterr()
    rng = np.random.default_rng(0)
    scans = rng.uniform(0.2, 9.0, (5, 3, 36)).astype(np.float32)
    odom = rng.normal(0.0, 0.1, (5, 3, 3)).astype(np.float32) if ego_motion else None
    with torch.no_grad():
        args = (torch.from_numpy(scans),) + ((torch.from_numpy(odom),) if ego_motion else ())
        ref = net(*args).numpy()  # (5, 24, 2)
    for path in (ckpt, tmp_path / "net.ts"):
        pred = load_predictor(path)
        assert callable(pred) and pred.ego_motion == ego_motion
        want = pred.predict(scans, odom)
        np.testing.assert_allclose(want, ref, atol=1e-5)
        np.testing.assert_array_equal(pred(scans, odom), want)  # arrays
        t_odom = None if odom is None else torch.from_numpy(odom)
        np.testing.assert_array_equal(pred(torch.from_numpy(scans), t_odom), want)  # tensors
        grad = torch.from_numpy(scans).requires_grad_()  # a policy's graph: no numpy() there
        out = pred(grad, t_odom)
        assert isinstance(out, np.ndarray) and out.dtype == np.float32
        np.testing.assert_array_equal(out, want)
