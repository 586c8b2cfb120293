"""Exact symmetry augmentation: an augmented sample is the sample of the rotated / mirrored
scene (ray cast and labelled again), it is refused where no rotation is exact, and training
with it stays deterministic and resumes bit-identically."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from train.vopsynth import _new_obstacles, raycast, tiny_config, write_dataset

from vopdata.errors import ConfigError
from vopdata.labels import LabelConfig, labels_from_records
from vopdata.models import preprocess_scans
from vopdata.models import read_checkpoint as load_checkpoint
from vopdata.train import expand_paths, split_shards, train
from vopdata.train.augment import Augmentation, parse_augment

BEAMS, DIRS, T = 36, 24, 3  # gcd 12: rotations by multiples of 3 beams = 2 directions = 30 deg


def _scene(seed: int = 4):
    """T frames of one moving scene: robot (T, 6) and obstacles (T, M, F), world frame."""
    rng = np.random.default_rng(seed)
    obs0 = _new_obstacles(rng, 1, 4, True)[0].astype(np.float64)  # (M, F)
    obs0[:4, 2] = [1.5, -2.0, 0.5, 3.0]  # circles kept clear of the robot at the origin
    obs0[:4, 3] = [1.2, -0.8, -1.7, 0.4]
    robot = np.zeros((T, 6))
    robot[:, 0] = [-0.20, -0.12, -0.05]
    robot[:, 1] = [0.10, 0.05, 0.02]
    robot[:, 2] = [0.30, 0.25, 0.18]
    obs = np.stack([obs0] * T)  # (T, M, F)
    for t in range(T):
        obs[t, :, 2] += 0.1 * t * np.nan_to_num(obs0[:, 7])
        obs[t, :, 3] += 0.1 * t * np.nan_to_num(obs0[:, 8])
    return robot, obs


def _sample(robot, obs):
    """(scans (1, T, N), label (1, d, 2), odom (1, T, 3)) of a scene, as the data stores them."""
    scans = raycast(robot, obs, BEAMS, 10.0)  # (T, N)
    label = labels_from_records(robot[-1:], obs[-1:], LabelConfig(directions=DIRS))  # (1, d, 2)
    return (
        torch.from_numpy(scans)[None],
        torch.from_numpy(label),
        torch.from_numpy(robot[:, :3].astype(np.float32))[None],
    )


def _relative_poses(odom: torch.Tensor) -> torch.Tensor:
    """(1, T, 3) world poses -> (T, 3) poses in the current robot frame (what the warp reads)."""
    o = odom[0].double()
    c, s = math.cos(o[-1, 2]), math.sin(o[-1, 2])
    dx, dy = o[:, 0] - o[-1, 0], o[:, 1] - o[-1, 1]
    dyaw = torch.remainder(o[:, 2] - o[-1, 2] + math.pi, 2 * math.pi) - math.pi
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, dyaw], dim=-1)


def _assert_same_sample(a, b) -> None:
    (sa, la, oa), (sb, lb, ob) = a, b
    assert torch.equal(torch.isinf(sa), torch.isinf(sb))
    fin = torch.isfinite(sa)
    torch.testing.assert_close(sa[fin], sb[fin], atol=1e-4, rtol=0)
    torch.testing.assert_close(la, lb, atol=1e-4, rtol=0)
    torch.testing.assert_close(_relative_poses(oa), _relative_poses(ob), atol=1e-5, rtol=0)
    # What the ego-motion model sees, warped into the current frame, agrees as well.
    pa, pb = preprocess_scans(sa, 10.0, oa), preprocess_scans(sb, 10.0, ob)
    torch.testing.assert_close(pa, pb, atol=1e-4, rtol=0)


@pytest.mark.parametrize("turn", [1, 5, 11])
def test_rotated_sample_is_the_rotated_scene(turn) -> None:
    robot, obs = _scene()
    aug = Augmentation.for_layout(("rotate",), BEAMS, DIRS)
    scans, label, odom = _sample(robot, obs)
    assert label[0, :, 1].min() < 4.0 and label[0, :, 1].std() > 0.3  # obstacles limit it
    got = aug.apply(scans, label, odom, np.array([turn]), np.array([False]))
    # The scene turned by delta about the current robot position; robot headings unchanged.
    delta = turn * 2 * math.pi / math.gcd(BEAMS, DIRS)
    c, s = math.cos(delta), math.sin(delta)
    p = robot[-1, :2]
    r_obs, r_rob = obs.copy(), robot.copy()
    for arr in (r_obs[..., 2:4], r_rob[..., 0:2]):
        rel = arr - p
        arr[...] = (
            np.stack([c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]], -1) + p
        )
    vx, vy = obs[..., 7].copy(), obs[..., 8].copy()
    r_obs[..., 7], r_obs[..., 8] = c * vx - s * vy, s * vx + c * vy
    r_obs[..., 4] = obs[..., 4] + delta  # segment yaw
    expected = _sample(r_rob, r_obs)
    assert not torch.equal(got[1], label)  # the rotation changes the sample
    _assert_same_sample(got, expected)


@pytest.mark.parametrize("turn", [0, 4])
def test_mirrored_sample_is_the_mirrored_scene(turn) -> None:
    robot, obs = _scene()
    aug = Augmentation.for_layout(("rotate", "mirror"), BEAMS, DIRS)
    scans, label, odom = _sample(robot, obs)
    got = aug.apply(scans, label, odom, np.array([turn]), np.array([True]))
    # The world reflected in its x axis: y, yaw and vy change sign.
    m_obs, m_rob = obs.copy(), robot.copy()
    for col in (3, 4, 8):
        m_obs[..., col] = -obs[..., col]
    for col in (1, 2, 4, 5):
        m_rob[..., col] = -robot[..., col]
    # ... then turned as above (the rotation of the mirrored sample), by heading: yaw - delta.
    m_rob[:, 2] -= turn * 2 * math.pi / math.gcd(BEAMS, DIRS)
    expected = _sample(m_rob, m_obs)
    assert not torch.equal(got[0], scans)
    _assert_same_sample(got, expected)


def test_refusals_are_one_line() -> None:
    with pytest.raises(ConfigError, match=r"35 beams and 24 directions share no grid") as err:
        Augmentation.for_layout(("rotate",), 35, 24)
    assert "\n" not in str(err.value)
    assert Augmentation.for_layout(("mirror",), 35, 24).rotations == 1  # mirror is always exact
    assert Augmentation.for_layout((), 36, 24) is None
    assert (
        parse_augment("mirror, rotate")
        == ("rotate", "mirror")
        == parse_augment(["rotate", "mirror"])
    )
    with pytest.raises(ConfigError, match="unknown augmentation 'flip'"):
        parse_augment("rotate,flip")


def test_cli_refuses_rotate_on_coprime_grids(tmp_path, capsys) -> None:
    from vopdata.cli import main

    data = write_dataset(tmp_path / "ds", shards=2, envs=2, steps=10, beams=35, directions=24)
    argv = ["train", str(data), "--out", str(tmp_path / "run"), "--steps", "1", "--quiet"]
    assert main([*argv, "--augment", "rotate"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "share no grid step" in err[0]
    assert not (tmp_path / "run").exists()


def test_augmented_training_is_deterministic_and_resumes_exactly(tiny_dataset, tmp_path) -> None:
    split = split_shards(expand_paths([tiny_dataset]), val_fraction=0.34, seed=0)
    cfg = tiny_config(max_steps=6, ckpt_every=3, eval_every=3, augment=("rotate", "mirror"))
    train(cfg, split, tmp_path / "a", verbose=False)

    class Killed(Exception):
        pass

    def kill(step):
        if step == 4:
            raise Killed

    with pytest.raises(Killed):
        train(cfg, split, tmp_path / "b", on_step=kill, verbose=False)
    train(cfg, split, tmp_path / "b", verbose=False)
    plain = train(cfg.replace(augment=()), split, tmp_path / "c", verbose=False)
    a, b, c = (load_checkpoint(tmp_path / x / "last.pt") for x in "abc")
    assert a["train_config"]["augment"] == ["rotate", "mirror"] and plain.step == 6
    for k in a["model_state"]:
        assert torch.equal(a["model_state"][k], b["model_state"][k]), k
    assert any(not torch.equal(a["model_state"][k], c["model_state"][k]) for k in a["model_state"])
