"""The predictor-guided ``vo`` driver: the nearest-safe-velocity rule, its region sources, and
``collect sim --driver vo --predictor RUN/best.pt`` with an ego-motion model (same bytes twice,
same bytes after a kill and a resume)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from sim_helpers import kill_at_first_checkpoint, shard_digests, write_recipe

torch = pytest.importorskip("torch")

from vopdata.cli import main  # noqa: E402
from vopdata.collectors.sim.drivers import (  # noqa: E402
    VODriver,
    VODriverParams,
    erode_region,
    make_driver,
    nearest_safe_velocity,
)
from vopdata.collectors.sim.env import SimEnvs  # noqa: E402
from vopdata.collectors.sim.scenario import load_scenario  # noqa: E402
from vopdata.errors import ScenarioError  # noqa: E402
from vopdata.io import load_samples  # noqa: E402
from vopdata.labels import LabelConfig, labels_from_records  # noqa: E402
from vopdata.schema import ROBOT_X, ROBOT_Y, ROBOT_YAW  # noqa: E402

D = 8  # directions of the hand-built regions: 45 degrees apart, j = 4 points along +x


def _full(speed: float = 4.5) -> np.ndarray:
    r = np.zeros((1, D, 2))
    r[..., 1] = speed
    return r


def test_rule_free_region_gives_the_preferred_velocity():
    pref = np.array([[1.5, 0.0]])
    np.testing.assert_allclose(nearest_safe_velocity(_full(), pref), pref, atol=1e-12)


def test_rule_picks_the_nearest_point_of_the_nearest_segment():
    r = _full()
    r[0, 4] = (0.0, 0.5)  # straight ahead only up to 0.5 m/s
    pref = np.array([[2.0, 0.0]])
    # Candidates: 0.5 ahead (distance 1.5); along +-45 deg the projection 2 cos45 = 1.414 at
    # distance 2 sin45 = 1.414 < 1.5: the 45-degree points win, the first index on the tie (j=3).
    got = nearest_safe_velocity(r, pref)
    c = 2.0 * np.cos(np.pi / 4)
    np.testing.assert_allclose(got, [[c * np.cos(-np.pi / 4), c * np.sin(-np.pi / 4)]], atol=1e-12)
    # A lower bound above the preferred speed: the segment's nearest point is its lower end.
    r = np.zeros((1, D, 2))
    r[0, 4] = (3.0, 4.0)  # only ahead, between 3 and 4 m/s
    np.testing.assert_allclose(nearest_safe_velocity(r, pref), [[3.0, 0.0]], atol=1e-12)


def test_rule_empty_region_stops():
    r = np.zeros((2, D, 2))  # every interval (0, 0): empty
    r[1, 2] = (1.0, 0.5)  # v_hi < v_lo: empty too
    np.testing.assert_array_equal(nearest_safe_velocity(r, np.ones((2, 2))), np.zeros((2, 2)))


def test_erosion_keeps_what_every_neighbour_allows():
    r = _full()
    r[0, 4, 1] = 0.5
    r[0, 0, 0] = 1.0
    e = erode_region(r, 1)
    np.testing.assert_allclose(e[0, :, 1], [4.5, 4.5, 4.5, 0.5, 0.5, 0.5, 4.5, 4.5])
    np.testing.assert_allclose(e[0, :, 0], [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # wraps
    np.testing.assert_array_equal(erode_region(r, 0), r)


def test_gt_source_is_the_exact_label_and_the_command_follows_the_rule():
    sc = load_scenario("square")
    drv = make_driver("vo", None, {"predictor": "gt", "margin_deg": 0.0}, envs=3, dt=sc.dt,
                      radius=sc.robot.radius)  # fmt: skip
    env = SimEnvs(sc, 3, 5, drv)
    env.start()
    for _ in range(4):
        b = env.step()
    want = labels_from_records(b.robot, b.obstacles, LabelConfig(robot_radius=sc.robot.radius))
    np.testing.assert_array_equal(drv.region, want)
    goal = env.observation.goal.astype(np.float64)
    cmd = drv.act(env.observation, env.rng_driver)
    gd = np.hypot(*goal.T)
    pref = goal * (np.minimum(2.0, 1.5 * gd) / gd)[:, None]
    np.testing.assert_allclose(cmd[:, :2], nearest_safe_velocity(drv.region, pref))


@pytest.fixture(scope="module")
def ego_run(tmp_path_factory):
    """An ego-motion VOP-Net trained 2 steps (RUN/best.pt) on 360-beam synthetic data."""
    from train.vopsynth import TINY_MODEL, write_dataset

    from vopdata.train import TrainConfig, expand_paths, split_shards, train

    root = tmp_path_factory.mktemp("vo")
    ds = write_dataset(root / "ds", shards=2, envs=2, steps=12, beams=360, episode_len=6)
    torch.set_num_threads(1)
    cfg = TrainConfig(model=TINY_MODEL, history=3, ego_motion=True, batch_size=8, max_steps=2,
                      warmup_steps=1, device="cpu", num_threads=1)  # fmt: skip
    train(cfg, split_shards(expand_paths([ds]), seed=0), root / "run", verbose=False)
    return root / "run" / "best.pt"


def test_model_source_feeds_odometry_as_training_does(ego_run):
    from vopdata.policy import HistoryBuffer, load_predictor

    sc = load_scenario("square")
    drv = VODriver(VODriverParams(str(ego_run)), 2, sc.dt, sc.robot.radius)
    assert drv.source.predictor.ego_motion
    env = SimEnvs(sc, 2, 1, drv)
    env.start()
    p = load_predictor(ego_run)
    hist = HistoryBuffer(2, p.history, p.beams, ego_motion=True)
    first = True
    for _ in range(5):
        o = env.observation
        poses = o.robot[:, [ROBOT_X, ROBOT_Y, ROBOT_YAW]]  # world frame, m and rad
        hist.step(o.scans, np.full(2, first), poses)
        first = False
        env.step()
        np.testing.assert_allclose(drv.region, p.predict(hist.scans, hist.poses), atol=1e-6)
    assert np.ptp(hist.poses[:, :, 0]) > 0  # the poses of the history do move


def test_collect_vo_with_an_ego_motion_checkpoint_is_deterministic_and_resumes(ego_run, tmp_path):
    args = ["collect", "sim", "--scenario", "square", "--shards", "3", "--envs", "3", "--steps",
            "16", "--chain-shards", "3", "--warmup-steps", "2", "--seed", "4", "--driver", "vo",
            "--predictor", str(ego_run), "--no-label", "--quiet"]  # fmt: skip
    for out in ("a", "b"):
        assert main([*args, "--out", str(tmp_path / out)]) == 0
    assert shard_digests(tmp_path / "a") == shard_digests(tmp_path / "b")
    a = load_samples(tmp_path / "a", cache=False)
    assert np.isfinite(a.command).all() and (np.hypot(a.command[:, 0], a.command[:, 1]) > 0.1).any()
    # kill -9 once the chain's first checkpoint exists, then rerun the same command.
    out = tmp_path / "killed"
    stderr = kill_at_first_checkpoint(
        [sys.executable, "-m", "vopdata.cli", *args, "--out", str(out)], out
    )
    assert (out / ".sim_state" / "chain-00000.pkl").is_file(), stderr
    assert "shard-00002.mcap" not in {p.name for p in out.glob("*.mcap")}  # interrupted
    assert main([*args, "--out", str(out)]) == 0
    assert shard_digests(out) == shard_digests(tmp_path / "a")


def test_recipe_driver_vo_and_one_line_errors(tmp_path, capsys):
    p = write_recipe(tmp_path, driver={"kind": "vo", "params": {"predictor": "baseline:cluster",
                                                                "speed": 1.5}})  # fmt: skip
    sc = load_scenario(p)
    assert sc.driver.kind == "vo" and sc.driver.params["speed"] == 1.5
    bad = write_recipe(tmp_path, name="bad", driver={"kind": "vo", "params": {"predictor": "gt",
                                                                             "speeed": 1}})  # fmt: skip
    with pytest.raises(ScenarioError, match="driver.params.speeed"):
        load_scenario(bad)
    rc = main(["collect", "sim", "--scenario", "demo", "--out", str(tmp_path / "x"), "--driver",
               "vo", "--quiet"])  # fmt: skip
    assert rc == 2 and "--driver vo: needs --predictor" in capsys.readouterr().err
    rc = main(["collect", "sim", "--scenario", "demo", "--out", str(tmp_path / "x"), "--driver",
               "vo", "--predictor", "baseline:nope", "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "baseline:nope" in err and len(err.strip().splitlines()) == 1
