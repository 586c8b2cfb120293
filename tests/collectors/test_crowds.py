"""Crowd scenarios: placements, random radii, ORCA pedestrians and replayed real tracks."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from sim_helpers import DATASETS, analytic_scan

from vopdata.cli import main
from vopdata.collectors.sim.collect import CollectConfig, collect
from vopdata.collectors.sim.drivers import BasicDriver
from vopdata.collectors.sim.env import SimEnvs
from vopdata.collectors.sim.scenario import load_scenario, scenario_from_dict
from vopdata.errors import ConfigError, ScenarioError
from vopdata.io import load_samples
from vopdata.schema import OBS_VX, OBS_VY, OBS_X, OBS_Y

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ethucy"


def _quiet(sc):
    lid = dataclasses.replace(sc.lidar, noise_sigma=0.0, dropout=0.0)
    return dataclasses.replace(sc, lidar=lid)


def _envs(sc, E=4, seed=0):
    env = SimEnvs(sc, E, seed, BasicDriver(E, sc.dt))
    env.start()
    return env


def _yaml(name: str) -> dict:
    import yaml

    return yaml.safe_load((DATASETS / f"{name}.yaml").read_text())


def test_grid_trees_of_random_radius_are_where_and_what_the_lidar_sees():
    sc = _quiet(load_scenario("forest"))
    env = _envs(sc, E=4, seed=1)
    ob, lay = env.obstacles, env.obstacles.layout
    trees = np.flatnonzero(~lay.dynamic)
    g = sc.obstacles[1]
    rows, cols = g.grid
    x0, x1, y0, y1 = sc.arena.obstacle_zone
    k = np.arange(len(trees))
    cx = x0 + (k % cols + 0.5) * (x1 - x0) / cols
    cy = y0 + (k // cols + 0.5) * (y1 - y0) / rows
    assert (np.abs(ob.pos[:, trees, 0] - cx) <= g.jitter + 1e-9).all()
    assert (np.abs(ob.pos[:, trees, 1] - cy) <= g.jitter + 1e-9).all()
    radii = 0.5 * ob.dims[:, trees, 0]
    assert set(np.round(radii, 6).ravel()) <= set(g.radii) and len(np.unique(radii)) > 2
    # The MuJoCo model of each env carries this episode's radii: scans match the logged rows.
    for _ in range(3):
        b = env.step()
        for e in range(4):
            want = analytic_scan(b.robot[e], b.obstacles[e], sc.lidar.beams, sc.lidar.range_max)
            got = b.ranges[e].astype(np.float64)
            np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
            fin = np.isfinite(want)
            assert fin.sum() > 10 and np.abs(got[fin] - want[fin]).max() < 0.01


def test_fixed_furniture_is_at_its_poses_and_in_the_scans():
    sc = _quiet(load_scenario("office"))
    env = _envs(sc, E=2, seed=2)
    ob = env.obstacles
    poses = np.array([p for g in sc.obstacles[1:] for p in g.poses])  # desks, then shelves
    static = np.flatnonzero(~ob.layout.dynamic)
    for e in range(2):
        np.testing.assert_array_equal(ob.pos[e, static], poses[:, :2])
        np.testing.assert_array_equal(ob.yaw[e, static], poses[:, 2])
    b = env.step()
    for e in range(2):
        want = analytic_scan(b.robot[e], b.obstacles[e], sc.lidar.beams, sc.lidar.range_max)
        fin = np.isfinite(want)
        assert np.abs(b.ranges[e].astype(np.float64)[fin] - want[fin]).max() < 0.01


def test_orca_crowd_keeps_apart_walks_to_goals_and_reacts_as_drawn():
    sc = load_scenario("square")
    env = _envs(sc, E=3, seed=4)
    ob, motion = env.obstacles, env.obstacles.motion
    dyn = ob.layout.dynamic
    r = sc.motion.orca.r_react
    assert (motion.reactive[:, dyn].sum(axis=1) == int(np.floor(r * dyn.sum() + 0.5))).all()
    assert not motion.reactive[:, ~dyn].any()
    goals0 = motion.goal.copy()
    start = ob.pos[:, dyn].copy()
    closest = np.inf
    for _ in range(250):
        env.step()
        p = ob.pos[:, dyn]  # (E, P, 2)
        assert np.isfinite(p).all()
        speed = np.linalg.norm(ob.vel[:, dyn], axis=-1)
        assert speed.max() <= sc.motion.orca.max_speed + 1e-9
        d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
        d[:, np.arange(d.shape[1]), np.arange(d.shape[1])] = np.inf
        closest = min(closest, float((d - 0.6).min()))  # 0.6 m: two 0.3 m disks touch
    assert closest > -0.05, closest  # ORCA keeps disks apart, to within a few cm of overlap
    assert np.linalg.norm(ob.pos[:, dyn] - start, axis=-1).mean() > 2.0  # they walked
    assert (motion.goal != goals0).any()  # some arrived and drew new goals


def test_bad_crowd_fields_are_one_line_errors(tmp_path):
    base = _yaml("square")
    cases = [
        ({"orca": {"r_react": 1.5}}, r"motion\.orca\.r_react: must be a number <= 1"),
        ({"orca": {"pref_speed": [2.0, 1.0]}}, r"motion\.orca\.pref_speed: must be \[lo, hi\]"),
        ({"orca": {"tau": 2}}, r"motion\.orca\.tau: unknown field \(allowed: goal_radius"),
        ({"model": "linear"}, r"motion\.orca: goes with motion\.model: orca, not linear"),
    ]
    for change, match in cases:
        raw = {**base, "motion": {**base["motion"], **change}}
        with pytest.raises(ScenarioError, match=match):
            scenario_from_dict(raw, source="square.yaml")
    raw = dict(base)
    raw["obstacles"] = [{**base["obstacles"][0], "placement": "grid"}]
    with pytest.raises(ScenarioError, match=r"obstacles\[0\]\.grid: must be \[rows, cols\]"):
        scenario_from_dict(raw, source="square.yaml")
    raw["obstacles"] = [{**base["obstacles"][0], "placement": "fixed", "poses": [[0, 0, 0]]}]
    with pytest.raises(ScenarioError, match=r"poses: must be a list of 20 \[x, y, yaw\]"):
        scenario_from_dict(raw, source="square.yaml")


# -- replayed pedestrians ----------------------------------------------------------------------


def _track_file(tmp_path: Path) -> Path:
    """Two walkers at 2.5 Hz: one crossing x at 1 m/s for 12 s, one appearing 2 s in and leaving
    at 11.6 s. The scene's bounding-box centre, (1, -0.6), goes to the arena's centre."""
    lines = []
    for k in range(31):
        lines.append(f"{10 * k}\t1\t{-5.0 + 0.4 * k:.3f}\t0.500")
        if 5 <= k < 30:
            lines.append(f"{10 * k}\t2\t1.000\t{-3.0 + 0.2 * (k - 5):.3f}")
    p = tmp_path / "walkers.txt"
    p.write_text("\n".join(lines) + "\n")
    return p


def _replay_recipe(tmp_path: Path, data: Path) -> Path:
    import yaml

    raw = _yaml("zara_replay")
    raw["name"] = "tiny_replay"
    raw["motion"]["replay"].update({"data": str(data), "step_s": 0.4, "start_s": 0.0})
    raw["collect"] = {"envs": 2, "steps": 10, "shards": 1, "chain_shards": 1, "warmup_steps": 0}
    p = tmp_path / "tiny_replay.yaml"
    p.write_text(yaml.safe_dump(raw, sort_keys=False))
    return p


def test_replayed_walkers_follow_the_file_and_enter_mid_episode(tmp_path):
    from vopdata.crowd.tracks import read_tracks

    data = _track_file(tmp_path)
    sc = load_scenario(_replay_recipe(tmp_path, data))
    env = _envs(sc, E=2, seed=0)
    ob, motion = env.obstacles, env.obstacles.motion
    tracks = read_tracks(data, step_s=0.4)
    rep = motion._window(0.0)
    centre, offset = np.asarray(rep.center), np.asarray(rep.offset)
    checked = 0
    seen = {}  # episode clock -> whether walker 2 is in the scene
    for _ in range(700):
        b = env.step()
        c = int(env.ep_step[0])  # env 0's obstacles are at c * dt into its episode's window
        t = c * sc.dt
        if abs(t / 0.4 - round(t / 0.4)) < 1e-9:  # a file timestamp
            j = int(round(t / 0.4))
            for slot in np.flatnonzero(motion.slot_track[0] >= 0):
                col = int(motion.slot_track[0, slot])
                p = int(rep.track_index[col])
                frame = tracks.frame[tracks.offsets[p] : tracks.offsets[p + 1]]
                at = np.flatnonzero(frame == 10 * j)
                if at.size and ob.present[0, slot]:
                    want = tracks.xy[tracks.offsets[p] + at[0]] - centre + offset
                    assert np.abs(ob.pos[0, slot] - want).max() < 0.01
                    checked += 1
        second = motion.slot_track[0] == int(np.flatnonzero(rep.ped_id == 2)[0])
        seen[c] = bool((ob.present[0] & second).any())
        rows = b.obstacles[0]
        logged = rows[~np.isnan(rows[:, OBS_X])]  # a logged row holds a full state
        assert not np.isnan(logged[:, [OBS_X, OBS_Y, OBS_VX, OBS_VY]]).any()
    assert checked >= 10
    # Walker 2 is absent at first, appears 2 s in (clock 100), and is gone after 11.6 s (580).
    assert not any(v for c, v in seen.items() if c < 95)
    assert all(v for c, v in seen.items() if 105 <= c <= 575)
    assert not any(v for c, v in seen.items() if c > 585)
    assert any(c > 200 for c in seen)  # the episode lasted long enough to see all this


def test_collect_replay_with_replay_data_flag(tmp_path, capsys):
    data = _track_file(tmp_path)
    recipe = _replay_recipe(tmp_path, tmp_path / "elsewhere.txt")  # the recipe's file is missing
    with pytest.raises(ConfigError, match=r"motion\.replay\.data: .*elsewhere\.txt: no such"):
        collect(CollectConfig(scenario=str(recipe), out=str(tmp_path / "x"), progress=False))
    rc = main(["collect", "sim", "--scenario", str(recipe), "--out", str(tmp_path / "d"),
               "--replay-data", str(data), "--quiet"])  # fmt: skip
    assert rc == 0
    a = load_samples(tmp_path / "d", cache=False)
    # 360-degree sim scans: no NaN (unseen) beam, every return within range_max.
    assert len(a) == 20 and not np.isnan(a.scans).any()
    assert (a.scans[np.isfinite(a.scans)] <= a.geometry.range_max).all()
    assert a.labels  # labelled
    rc = main(["collect", "sim", "--scenario", "square", "--out", str(tmp_path / "e"),
               "--replay-data", str(data)])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "--replay-data: scenario 'square' uses motion.model orca" in err


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/data/ethucy is absent")
@pytest.mark.parametrize("name", ["eth_replay", "zara_replay"])
def test_shipped_replay_recipes_step(name):
    sc = load_scenario(name)
    env = _envs(sc, E=2, seed=3)
    shown = 0
    for _ in range(100):
        b = env.step()
        assert not np.isnan(b.ranges).any()
        assert (b.ranges[np.isfinite(b.ranges)] <= sc.lidar.range_max).all()
        shown += int(env.obstacles.present.sum())
    assert shown > 0


def test_replay_and_orca_states_resume_exactly(tmp_path):
    """The models' own state (goals, reactive flags, windows, slot mappings) travels with the
    env's saved state, so a resumed env continues with the same obstacles."""
    for sc in (load_scenario(_replay_recipe(tmp_path, _track_file(tmp_path))),
               load_scenario("slow")):  # fmt: skip
        env = _envs(sc, E=3, seed=5)
        for _ in range(40):
            env.step()
        saved = env.get_state()
        a = [env.step().obstacles for _ in range(30)]
        other = _envs(sc, E=3, seed=123)
        other.set_state(saved)
        b = [other.step().obstacles for _ in range(30)]
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y, err_msg=sc.name)
