"""The analytic LiDAR (collectors/sim/raycast.py) against MuJoCo's rays, on every sim scenario.

Noise off. Every beam that either back end returns within range_max must be returned by both,
within 1e-4 m; hit geom ids must be equal except at a tie (two geoms hit at distances within
the tolerance of each other, e.g. two walls meeting in a corner). Scenes with a mesh obstacle
fall back to MuJoCo per env, which is checked on a scenario where only some envs have one.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from sim_helpers import analytic_scan, sim_recipes, write_recipe

from vopdata.collectors.sim.drivers import BasicDriver
from vopdata.collectors.sim.env import SimEnvs
from vopdata.collectors.sim.lidar import Lidar
from vopdata.collectors.sim.scenario import load_scenario
from vopdata.errors import ConfigError
from vopdata.schema import OBS_KIND, OBS_VISIBLE, OBS_X, ObstacleKind

TOL = 1e-4  # m


def _quiet(sc, level="uniform"):
    return dataclasses.replace(
        sc,
        lidar=dataclasses.replace(sc.lidar, noise_sigma=0.0, dropout=0.0),
        curriculum=dataclasses.replace(sc.curriculum, initial_level=level),
    )


def _normal(d, rmax):
    """Raw distances as every consumer reads them: a return within range_max, else +inf."""
    return np.where((d >= 0) & (d <= rmax), d, np.inf)


def _compare(env, steps: int) -> tuple[int, int]:
    """Casts both back ends at each of ``steps`` instants; returns (returns, mesh-env casts)."""
    rmax = env.sc.lidar.range_max
    lid = env.lidar
    hits = 0
    for _ in range(steps):
        env.step()
        r = env.robot_state()
        x, y, yaw = r[:, 0], r[:, 1], r[:, 2]
        state = (env._models, env._qpos, env._mpos, env._mquat, x, y, yaw)
        d_mj, g_mj = lid.cast_each(*state)
        d_an, g_an = lid.cast_analytic(*state, env.obstacles.rows())
        a, b = _normal(d_mj, rmax), _normal(d_an, rmax)
        fa, fb = np.isfinite(a), np.isfinite(b)
        # A beam one back end returns and the other does not: only a hit at range_max.
        odd = fa != fb
        assert (np.abs(np.where(fa, a, b)[odd] - rmax) <= TOL).all()
        both = fa & fb
        assert np.abs(a[both] - b[both]).max(initial=0.0) <= TOL
        differ = both & (g_mj != g_an)
        # Another geom only at a tie; no tie is at a tolerance-sized distance gap, so the
        # differing ids are few.
        assert np.abs(a[differ] - b[differ]).max(initial=0.0) <= TOL
        assert differ.sum() <= max(2, both.sum() // 1000)
        hits += int(both.sum())
    return hits, lid.fallback_envs


@pytest.mark.parametrize("path", sim_recipes(), ids=lambda p: p.stem)
def test_analytic_lidar_agrees_with_mujoco_rays_on_every_scenario(path):
    sc = load_scenario(path)
    if sc.motion.model == "replay" and not Path(sc.motion.replay.data).is_file():
        pytest.skip(f"{sc.motion.replay.data}: the recorded tracks are absent (../shared)")
    E, steps = 6, 12
    env = SimEnvs(_quiet(sc), E, 7, BasicDriver(E, sc.dt))
    env.start()
    assert env.lidar.analytic  # every sim scenario's arena is walls and slots
    has_mesh = any(g.shape == "mesh" for g in sc.obstacles)
    before = env.lidar.fallback_envs
    hits, fallback = _compare(env, steps)
    # Something was compared: the replays' open plazas return 4-10 beams a scan (mix_hotel,
    # a quiet window of the hotel scene with 3 posts: 4.3), the rest 30+.
    assert hits > E * steps * 3
    if has_mesh:
        # Mesh envs went to MuJoCo's rays (office_mesh: all of them, so there this checks the
        # routing, not the caster; test_mesh_envs_fall_back... mixes both).
        assert fallback > before
    else:
        assert fallback == 0  # every env was cast analytically


@pytest.mark.parametrize("path", sim_recipes(), ids=lambda p: p.stem)
def test_logged_scans_are_within_1mm_of_an_independent_cast_of_the_logged_rows(path):
    # The logged-truth property on every scenario without meshes (sim_helpers' caster knows
    # circles, boxes and segments): ranges as written against the rows as written.
    sc = load_scenario(path)
    if any(g.shape == "mesh" for g in sc.obstacles):
        pytest.skip("mesh footprints: the independent caster has no POLYGON rows")
    if sc.motion.model == "replay" and not Path(sc.motion.replay.data).is_file():
        pytest.skip(f"{sc.motion.replay.data}: the recorded tracks are absent (../shared)")
    E = 3
    env = SimEnvs(_quiet(sc), E, 5, BasicDriver(E, sc.dt))
    env.start()
    checked = seen = 0
    for _ in range(8):
        b = env.step()
        for e in range(E):
            if b.collision[e]:
                continue
            want = analytic_scan(b.robot[e], b.obstacles[e], sc.lidar.beams, sc.lidar.range_max)
            got = b.ranges[e].astype(np.float64)
            np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
            fin = np.isfinite(want)
            assert np.abs(got[fin] - want[fin]).max(initial=0.0) < 1e-3
            checked += 1
            seen += int(fin.sum())
    # Returns were compared: the replays' open plazas give ~10 a scan, the other scenes 30+.
    assert checked >= 12 and seen > checked * 5


def test_mesh_envs_fall_back_per_env_and_the_rest_stay_analytic(tmp_path):
    # Chairs (a concave mesh) from level 4 on; levels drawn uniformly: some envs have one.
    chair = {"name": "chair", "shape": "mesh", "mesh": "chair", "dynamic": False,
             "max_count": 2, "count": "curriculum"}  # fmt: skip
    raw = write_recipe(tmp_path, name="chair_mix")
    import yaml

    doc = yaml.safe_load(raw.read_text())
    doc["obstacles"].append(chair)
    raw.write_text(yaml.safe_dump(doc, sort_keys=False))
    sc = _quiet(load_scenario(raw))
    E = 12
    env = SimEnvs(sc, E, 3, BasicDriver(E, sc.dt))
    env.start()
    rows = env.obstacles.rows()
    poly = rows[..., OBS_KIND] == ObstacleKind.POLYGON
    with_mesh = (poly & ~np.isnan(rows[..., OBS_X])).any(axis=1)
    assert 0 < with_mesh.sum() < E  # a mix: the fallback is per env
    before = env.lidar.fallback_envs
    r = env.robot_state()
    env.lidar.cast_analytic(env._models, env._qpos, env._mpos, env._mquat, r[:, 0], r[:, 1],
                            r[:, 2], rows)  # fmt: skip
    assert env.lidar.fallback_envs - before == with_mesh.sum()
    hits, _ = _compare(env, 10)
    assert hits > E * 10 * 30


def test_forced_mujoco_rays_give_the_same_samples(monkeypatch):
    # The pin of "bytes change only by rounding": the same seed through both back ends gives
    # the same samples, ranges within the tolerance and visible fractions equal.
    sc = _quiet(load_scenario("training"), level=9)
    E = 8
    runs = {}
    for backend in ("auto", "mujoco"):
        monkeypatch.setenv("VOPDATA_LIDAR", backend)
        env = SimEnvs(sc, E, 11, BasicDriver(E, sc.dt))
        assert env.lidar.analytic == (backend == "auto")
        env.start()
        runs[backend] = [env.step() for _ in range(25)]
    for a, b in zip(runs["auto"], runs["mujoco"], strict=True):
        np.testing.assert_array_equal(np.isinf(a.ranges), np.isinf(b.ranges))
        fin = np.isfinite(a.ranges)
        assert np.abs(a.ranges[fin].astype(float) - b.ranges[fin]).max() <= TOL
        np.testing.assert_array_equal(a.robot, b.robot)
        np.testing.assert_array_equal(a.command, b.command)
        va, vb = a.obstacles[..., OBS_VISIBLE], b.obstacles[..., OBS_VISIBLE]
        np.testing.assert_array_equal(np.isnan(va), np.isnan(vb))
        np.testing.assert_array_equal(va, vb)  # the same geoms hit: no tie on this seed


def test_a_bad_backend_is_one_line(monkeypatch):
    monkeypatch.setenv("VOPDATA_LIDAR", "fast")
    sc = load_scenario("training")
    with pytest.raises(ConfigError, match="VOPDATA_LIDAR='fast': must be one of auto, mujoco"):
        SimEnvs(sc, 2, 0, BasicDriver(2, sc.dt))
    monkeypatch.setenv("VOPDATA_LIDAR", "auto")
    arena = SimEnvs(sc, 1, 0, BasicDriver(1, sc.dt)).arena
    assert not Lidar(sc.lidar, arena, 1, backend="mujoco").analytic  # the argument wins


def test_an_arena_with_an_unknown_ray_visible_geom_goes_to_mujoco():
    from vopdata.collectors.sim.arena import RAY_GEOMGROUP, build_arena
    from vopdata.collectors.sim.raycast import supported_arena

    a = build_arena(load_scenario("training"))
    base = a.robot.base_body
    assert supported_arena(a.model, RAY_GEOMGROUP, base, a.wall_geom, a.slot_geom)
    # A geom the caster does not know about (here: a slot it was not told of) disqualifies it.
    assert not supported_arena(a.model, RAY_GEOMGROUP, base, a.wall_geom, a.slot_geom[:-1])
    assert not supported_arena(a.model, RAY_GEOMGROUP, base, a.wall_geom[:-1], a.slot_geom)


def test_collect_sim_with_either_backend_writes_the_same_valid_samples(tmp_path, monkeypatch):
    # Through the CLI: VOPDATA_LIDAR=auto (analytic) and =mujoco on the same recipe and seed give
    # valid shards whose samples agree: ranges within the tolerance, every other field equal.
    from vopdata.cli import main
    from vopdata.io import load_samples

    recipe = write_recipe(tmp_path, curriculum={"initial_level": "uniform"})
    got = {}
    for backend in ("auto", "mujoco"):
        monkeypatch.setenv("VOPDATA_LIDAR", backend)
        out = tmp_path / backend
        rc = main(["collect", "sim", "--scenario", str(recipe), "--shards", "1", "--envs", "4",
                   "--steps", "6", "--warmup-steps", "20", "--out", str(out), "--no-label",
                   "--quiet"])  # fmt: skip
        assert rc == 0
        assert main(["validate", str(out)]) == 0
        got[backend] = load_samples(out)
    a, b = got["auto"], got["mujoco"]
    assert a.scans.shape == b.scans.shape == (24, 360)
    np.testing.assert_array_equal(np.isinf(a.scans), np.isinf(b.scans))
    fin = np.isfinite(a.scans)
    assert fin.sum() > 24 * 50
    assert np.abs(a.scans[fin].astype(float) - b.scans[fin]).max() <= TOL
    for name in ("robot", "command", "goal", "collision", "termination", "obstacles"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
