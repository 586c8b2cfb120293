"""Navigation outcomes and the online window of ``vopdata eval``, on hand-built episodes.

Four envs over 16 steps, written as two shards of one chain (episodes run across them):

* env 0: episode 0 reaches its goal at step 10 (x from -5 to 5, goal (5, 0)), speeds 0.1 k;
  episode 1 is still running at the end (cut);
* env 1: episode 0 collides at step 6; episode 1 runs on (cut);
* env 2: episode 0 times out at step 12; episode 1 runs on (cut);
* env 3: episode 0 started before the first sample (step 5 first: cut) and reaches its goal;
  episode 1 reaches a goal along +y, (0, 9), at step 9 moving 0.5 m in x per metre in y
  (progress is the projection onto start -> goal), at 0.3 m/s.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from vopdata.cli import main
from vopdata.evaluate.baselines import static_world_regions
from vopdata.evaluate.navigation import episode_table, navigation_outcomes, online_mask
from vopdata.io import GeneratorInfo, ShardWriter, load_samples, shard_name, write_manifest
from vopdata.labels import LabelConfig, labels_from_records
from vopdata.labels.metrics import region_metrics
from vopdata.records import ScanGeometry, StepBatch
from vopdata.schema import OBSTACLE_FIELDS, ObstacleKind

E, STEPS, DT_NS, BEAMS = 4, 16, 20_000_000, 36
GOAL, COLLISION, TIMEOUT = 1, 2, 3
# (env, episode id, first step, last time index, code at the end or 0 for still running)
PLAN = {
    0: [(0, 0, 10, GOAL), (1, 0, 15, 0)],
    1: [(0, 0, 6, COLLISION), (1, 0, 15, 0)],
    2: [(0, 0, 12, TIMEOUT), (1, 0, 15, 0)],
    3: [(0, 5, 5, GOAL), (1, 0, 15, GOAL)],
}
WANT_ONLINE = 9 + 8  # env 0: steps 1..9 of 10; env 3 episode 1: steps 1..8 of 9


def _state(env: int, ep: int, step: int) -> tuple[np.ndarray, np.ndarray]:
    """(robot row (6,), goal (2,)) of a sample."""
    robot = np.zeros(6, np.float32)
    if env == 3 and ep == 1:
        robot[:2] = [0.5 * step, step]
        robot[3:5] = [0.0, 0.3] if step else [0.0, 0.0]
        return robot, np.array([0.0, 9.0], np.float32)
    robot[0] = -5.0 + step
    robot[3] = 0.1 * step
    return robot, np.array([5.0, 0.0], np.float32)


def _write(folder):
    cfg = LabelConfig(directions=24)
    geometry = ScanGeometry(beams=BEAMS, range_max=10.0)
    gen = GeneratorInfo(collector="sim", config={"chain_shards": 2}, seed=0)
    obs = np.full((E, 1, OBSTACLE_FIELDS), np.nan, np.float32)
    obs[:, 0, :11] = [0, ObstacleKind.CIRCLE, 0.0, -3.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1, 1]
    # Time index t -> per env (episode id, step, code).
    table = np.zeros((STEPS, E, 3), np.int64)
    for env, eps in PLAN.items():
        t = 0
        for ep, first, last_t, code in eps:
            for k, tt in enumerate(range(t, last_t + 1)):
                table[tt, env] = (ep, first + k, code if tt == last_t else 0)
            t = last_t + 1
    for s, ts in enumerate((range(0, 8), range(8, STEPS))):
        with ShardWriter(folder / shard_name(s), scenario="hand", geometry=geometry,
                         generator=gen) as w:  # fmt: skip
            for t in ts:
                rows = [_state(e, int(table[t, e, 0]), int(table[t, e, 1])) for e in range(E)]
                robot = np.stack([r for r, _ in rows])
                goal = np.stack([g for _, g in rows])
                ang = -np.pi + np.arange(BEAMS) * 2 * np.pi / BEAMS
                ranges = np.tile(np.where(np.abs(ang + np.pi / 2) < 0.3, 3.0, np.inf), (E, 1))
                w.write_step(StepBatch(
                    time_ns=(t + 1) * DT_NS, env_ids=np.arange(E),
                    episode_ids=table[t, :, 0] * E + np.arange(E), steps=table[t, :, 1],
                    ranges=ranges.astype(np.float32), robot=robot,
                    command=np.zeros((E, 3), np.float32), goal=goal, obstacles=obs.copy(),
                    collision=table[t, :, 2] == COLLISION, termination=table[t, :, 2],
                    curriculum_level=np.zeros(E, np.int64)))  # fmt: skip
                lab = labels_from_records(robot.astype(np.float64), obs.astype(np.float64), cfg)
                w.write_labels(np.arange(E), np.full(E, (t + 1) * DT_NS), cfg.to_meta(), lab)
    write_manifest(folder, generator=gen)
    return folder


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("nav") / "ds")


def test_outcomes_of_hand_built_episodes(ds):
    from vopdata.io.select import shard_groups

    arr = load_samples(ds, cache=False)
    t = episode_table(arr, shard_groups(list(arr.shard_paths)))
    nav = navigation_outcomes(t)["hand"]
    assert nav["episodes"] == 4 and nav["cut"] == 4  # every episode 1 runs on; env 3's first
    assert (nav["success"], nav["collision"], nav["timeout"]) == (50.0, 25.0, 25.0)
    # Successes: env 0 (speeds 0.1 k, k = 0..10: mean 0.5, peak 1.0), env 3 (0, then 0.3).
    assert nav["v_mean"] == pytest.approx((0.5 + 0.3 * 9 / 10) / 2, abs=1e-6)
    assert nav["v_peak"] == pytest.approx((1.0 + 0.3) / 2, abs=1e-6)
    # Without the chain's grouping the shard boundary cuts every episode that crosses it.
    alone = navigation_outcomes(episode_table(arr))["hand"]
    assert alone["episodes"] == 1 and alone["collision"] == 100.0  # env 1's, inside shard 0
    assert alone["cut"] == 11  # 5 pieces in shard 0, 6 in shard 1


def test_online_window_keeps_5_to_95_percent_of_successful_episodes(ds):
    from vopdata.io.select import shard_groups

    arr = load_samples(ds, cache=False)
    t = episode_table(arr, shard_groups(list(arr.shard_paths)))
    m = online_mask(arr, t)
    assert int(m.sum()) == WANT_ONLINE
    ep = t.of_sample[m]
    assert set(t.outcome[np.unique(ep)].tolist()) == {GOAL}
    # env 0: x = -5 + k for k = 1..9; env 3: y = k for k = 1..8 (progress k / 9 along +y).
    e0 = m & (arr.env == 0)
    np.testing.assert_array_equal(np.sort(arr.step[e0]), np.arange(1, 10))
    e3 = m & (arr.env == 3)
    np.testing.assert_array_equal(np.sort(arr.step[e3]), np.arange(1, 9))


def test_eval_cli_prints_navigation_and_scores_the_online_states(ds, capsys):
    assert main(["eval", "baseline:static", str(ds), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    nav = res["navigation"]["hand"]
    assert (nav["episodes"], nav["cut"], nav["success"]) == (4, 4, 50.0)
    assert res["samples"] == E * STEPS and "online" not in res
    assert main(["eval", "baseline:static", str(ds), "--json", "--online"]) == 0
    on = json.loads(capsys.readouterr().out)
    assert on["samples"] == on["online"]["samples"] == WANT_ONLINE
    # The metrics are those of exactly the window's states.
    from vopdata.io.select import shard_groups

    arr = load_samples(ds, cache=False)
    m = online_mask(arr, episode_table(arr, shard_groups(list(arr.shard_paths))))
    meta = next(iter(arr.label_meta.values()))
    lab = next(iter(arr.labels.values()))[m]
    pred = static_world_regions(arr.scans[m], meta, arr.geometry)
    assert on["iou"] == pytest.approx(region_metrics(pred, lab)["iou"], abs=1e-6)
    assert main(["eval", "baseline:static", str(ds)]) == 0
    text = capsys.readouterr().out
    assert "scenario hand" in text and "success%" in text and "50.00" in text


def test_online_without_a_successful_episode_is_one_line(tmp_path, capsys):
    global PLAN
    saved = PLAN
    PLAN = {e: [(0, 3, 15, 0)] for e in range(E)}  # every episode cut
    try:
        ds = _write(tmp_path / "cut")
    finally:
        PLAN = saved
    assert main(["eval", "baseline:static", str(ds), "--online"]) == 2
    err = capsys.readouterr().err
    assert "--online" in err and len(err.strip().splitlines()) == 1
    assert main(["eval", "baseline:static", str(ds)]) == 0
    assert "navigation: no whole episode (4 cut)" in capsys.readouterr().out
