"""The sim env: scenario files, physics, LiDAR against an analytic caster, obstacle model."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest
from sim_helpers import analytic_depth, analytic_scan, sim_recipes, write_recipe

from vopdata.collectors.sim.arena import build_arena
from vopdata.collectors.sim.drivers import BasicDriver, CallableDriver, observation_size
from vopdata.collectors.sim.env import SimEnvs
from vopdata.collectors.sim.motion import speed_envelope
from vopdata.collectors.sim.obstacles import active_counts
from vopdata.collectors.sim.scenario import load_scenario
from vopdata.schema import OBS_VX, OBS_X, OBSTACLE_FIELDS, ROBOT_FIELDS, Termination


def _envs(sc, E=8, seed=0, driver=None):
    return SimEnvs(sc, E, seed, driver or BasicDriver(E, sc.dt))


def _quiet(sc, **lidar):
    return dataclasses.replace(
        sc, lidar=dataclasses.replace(sc.lidar, noise_sigma=0.0, dropout=0.0, **lidar)
    )


@pytest.mark.parametrize("path", sim_recipes(), ids=lambda p: p.stem)
def test_every_scenario_resets_and_steps_without_nan(path):
    sc = load_scenario(path)
    if sc.motion.model == "replay" and not Path(sc.motion.replay.data).is_file():
        pytest.skip(f"{sc.motion.replay.data}: the recorded tracks are absent (../shared)")
    sc = dataclasses.replace(
        sc, curriculum=dataclasses.replace(sc.curriculum, initial_level="uniform")
    )
    env = _envs(sc, E=6)
    env.start()
    B = sc.lidar.beams
    assert env.observation.vector.shape == (6, observation_size(B)) == (6, B + 5)
    assert env.observation.vector.dtype == np.float32
    M = sum(g.max_count for g in sc.obstacles) + len(sc.arena.walls)
    M += len(env.arena.layout.extra_slot)  # a mesh's further footprint pieces
    for _ in range(60):
        b = env.step()
        assert np.isfinite(env.observation.vector).all()
        assert b.ranges.shape == (6, B) and b.ranges.dtype == np.float32
        assert not np.isnan(b.ranges).any() and (b.ranges > 0).all()
        assert b.robot.shape == (6, ROBOT_FIELDS) and np.isfinite(b.robot).all()
        assert np.isfinite(b.command).all() and np.isfinite(b.goal).all()
        assert b.obstacles.shape == (6, M, OBSTACLE_FIELDS)
        present = ~np.isnan(b.obstacles[..., OBS_X])
        assert np.isfinite(b.obstacles[present][:, : OBS_VX + 2]).all()


def test_ranges_match_analytic_cast_within_1cm(tmp_path):
    # Noise off; rows, poses and ranges as logged. Level 9: every obstacle is in the arena.
    path = write_recipe(tmp_path, curriculum={"initial_level": 9})
    sc = _quiet(load_scenario(path))
    env = _envs(sc, E=4, seed=3)
    env.start()
    checked = hits = 0
    for t in range(30):
        b = env.step()
        if t % 5:
            continue
        for e in range(4):
            if b.collision[e]:
                continue
            want = analytic_scan(b.robot[e], b.obstacles[e], sc.lidar.beams, sc.lidar.range_max)
            got = b.ranges[e].astype(np.float64)
            np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
            fin = np.isfinite(want)
            assert np.abs(got[fin] - want[fin]).max() < 0.01
            checked += 1
            hits += int(fin.sum())
    assert checked >= 20 and hits > 1000


@pytest.mark.parametrize("pitch", [0.0, 15.0])
def test_depth_images_match_analytic_cast_within_1cm(tmp_path, pitch):
    # Level 9: every obstacle is out; the camera sees walls, obstacles and the floor.
    path = write_recipe(tmp_path, curriculum={"initial_level": 9},
                        depth={"enabled": True, "pitch_deg": pitch})  # fmt: skip
    sc = load_scenario(path)
    cam = sc.depth.camera
    env = _envs(sc, E=3, seed=5)
    env.start()
    slot_geom = env.arena.slot_geom
    S = len(slot_geom)
    checked = hits = 0
    for t in range(24):
        b = env.step()
        assert b.depth.shape == (3, cam.rows, cam.cols) and b.depth.dtype == np.float32
        assert not np.isnan(b.depth).any() and (b.depth > 0).all()
        if t % 6:
            continue
        for e in range(3):
            if b.collision[e]:
                continue
            # Heights from the env's compiled model: cylinders' and this episode's boxes'.
            model = env.batch.get_model(e)
            heights = np.r_[2.0 * model.geom_size[slot_geom, 1 + env.arena.layout.is_box],
                            np.zeros(b.obstacles.shape[1] - S)]  # fmt: skip
            want = analytic_depth(b.robot[e], b.obstacles[e], heights, sc.arena.wall_height, cam)
            got = b.depth[e].astype(np.float64)
            np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
            fin = np.isfinite(want)
            assert np.abs(got[fin] - want[fin]).max() < 0.01
            checked += 1
            hits += int(fin.sum())
    assert checked >= 9 and hits > 3000


def test_depth_is_off_by_default_and_adds_no_geom():
    sc = load_scenario("training")
    assert not sc.depth.enabled
    on = dataclasses.replace(sc, depth=dataclasses.replace(sc.depth, enabled=True))
    assert build_arena(on).model.ngeom == build_arena(sc).model.ngeom + 1  # the floor
    env = _envs(sc, E=2)
    env.start()
    assert env.step().depth is None


def test_multiray_and_batch_rays_agree():
    sc = _quiet(load_scenario("training"))
    sc = dataclasses.replace(sc, curriculum=dataclasses.replace(sc.curriculum, initial_level=9))
    env = _envs(sc, E=3, seed=1)
    env.start()
    for _ in range(5):
        env.step()
    r = env.robot_state()
    dist, gid = env.lidar.cast(env.batch, r[:, 0], r[:, 1], r[:, 2])
    datas = []
    for e in range(3):
        m = env.batch.get_model(e)
        d = env.batch.get_data(e)
        datas.append(d)
        mujoco.mj_forward(m, d)
    md, mg = env.lidar.cast_multiray(
        env.batch.get_model(0), datas[:1], r[:1, 0], r[:1, 1], r[:1, 2]
    )
    ok = (dist[:1] >= 0) & (dist[:1] <= sc.lidar.range_max)
    assert ok.sum() > 100
    np.testing.assert_allclose(md[ok], dist[:1][ok], atol=1e-9)
    np.testing.assert_array_equal(mg[ok], gid[:1][ok])


def test_robot_tracks_commands_with_bounded_acceleration():
    sc = load_scenario("training")
    sc = dataclasses.replace(sc, obstacles=())
    E = 2
    cmd = np.array([[4.5, 0.0, 0.0], [0.0, 2.0, 1.0]])
    env = _envs(sc, E=E, driver=CallableDriver(lambda v: cmd))
    env.start()
    speeds = []
    for _ in range(80):
        b = env.step()
        speeds.append(np.hypot(b.robot[:, 3], b.robot[:, 4]))
    speeds = np.array(speeds)  # (T, E)
    acc = np.diff(speeds, axis=0) / sc.dt
    assert acc.max() <= sc.robot.max_accel * 1.05
    assert speeds[0, 0] < 0.2  # no teleporting to 4.5 m/s
    assert speeds[-1, 0] == pytest.approx(4.5, abs=0.05)  # reached and tracked (2.4 m at 4 m/s^2)
    assert speeds[-1, 1] == pytest.approx(2.0, abs=0.05)
    assert b.robot[1, 5] == pytest.approx(1.0, abs=0.05)


def test_collision_flag_is_mujoco_contact_matching_geometry():
    sc = load_scenario("training")
    sc = dataclasses.replace(sc, curriculum=dataclasses.replace(sc.curriculum, initial_level=9))
    env = _envs(sc, E=16, seed=5)
    env.start()
    seen = 0
    for _ in range(400):
        b = env.step()
        for e in range(16):
            c = _clearance(b.robot[e], b.obstacles[e], sc.robot.radius)
            if abs(c) > 2e-3:
                assert b.collision[e] == (c < 0), (e, c)
        seen += int(b.collision.sum())
        assert (b.termination[b.collision] == Termination.COLLISION).all()
    assert seen > 0  # the basic driver does collide at level 9


def _clearance(robot, rows, radius):
    x, y = robot[0], robot[1]
    best = np.inf
    for r in rows:
        if np.isnan(r[2]):
            continue
        k = int(r[1])
        if k == 0:
            d = np.hypot(r[2] - x, r[3] - y) - r[5] / 2
        elif k == 1:
            c, s = np.cos(r[4]), np.sin(r[4])
            lx, ly = (x - r[2]) * c + (y - r[3]) * s, -(x - r[2]) * s + (y - r[3]) * c
            qx, qy = np.clip(lx, -r[5] / 2, r[5] / 2), np.clip(ly, -r[6] / 2, r[6] / 2)
            d = np.hypot(lx - qx, ly - qy)
        else:
            c, s = np.cos(r[4]), np.sin(r[4])
            t = np.clip((x - r[2]) * c + (y - r[3]) * s, -r[5] / 2, r[5] / 2)
            d = np.hypot(x - r[2] - t * c, y - r[3] - t * s)
        best = min(best, d)
    return best - radius


def test_obstacle_curriculum_counts_speeds_and_zone():
    sc = load_scenario("training")
    lv = np.arange(10)
    counts = active_counts(sc, lv)  # groups: 8 cylinders, 2 posts, 4 cuboids
    np.testing.assert_array_equal(
        counts[:, 0], [int(np.floor(8 * 0.1 * (1 + i) + 1e-9)) for i in lv]
    )
    np.testing.assert_array_equal(
        counts[:, 2], [int(np.floor(4 * 0.1 * (1 + i) + 1e-9)) for i in lv]
    )
    vmin, vmax = speed_envelope(sc, lv)
    np.testing.assert_allclose(vmax, np.maximum(0.5, 0.1 * (lv + 1) * 1.5))
    np.testing.assert_allclose(vmin, 0.5 * vmax)

    env = _envs(sc, E=20, seed=2)
    env.levels[:] = np.arange(20) % 10
    env.batch.reset()
    env._new_episodes(np.ones(20, bool))
    ob = env.obstacles
    np.testing.assert_array_equal(ob.active[:, :8].sum(1), counts[env.levels, 0])
    sp = np.hypot(ob.vel[..., 0], ob.vel[..., 1])
    lo, hi = speed_envelope(sc, env.levels)
    dyn = ob.active[:, :8]
    assert ((sp[:, :8] >= lo[:, None] - 1e-9) | ~dyn).all()
    assert ((sp[:, :8] <= hi[:, None] + 1e-9) | ~dyn).all()
    assert (sp[:, 8:] == 0).all()
    halted = 0
    rng = np.random.default_rng(0)
    for k in range(1, 1001):
        ob.step(sc.dt, np.full(20, k), env.levels, env.robot_state(), rng)
        halted += int(((ob.motion.halt > 0) & ob.active).sum())
        x0, x1, y0, y1 = sc.arena.obstacle_zone
        a = ob.active
        assert (ob.pos[..., 0][a] - ob.half[..., 0][a] >= x0 - 1e-9).all()
        assert (ob.pos[..., 0][a] + ob.half[..., 0][a] <= x1 + 1e-9).all()
        assert (ob.pos[..., 1][a] - ob.half[..., 1][a] >= y0 - 1e-9).all()
        assert (ob.pos[..., 1][a] + ob.half[..., 1][a] <= y1 + 1e-9).all()
        sp = np.hypot(ob.vel[..., 0], ob.vel[..., 1])
        assert (sp <= hi[:, None] + 1e-9).all()
    assert halted > 0  # p_change = 0.05 * level and 10 % of changes halt


def test_plug_in_mjcf_robot(tmp_path):
    (tmp_path / "bot.xml").write_text("""<mujoco><worldbody>
      <body name="torso" pos="0 0 0.3"><freejoint/>
        <geom type="box" size="0.3 0.15 0.08" mass="10"/>
        <body name="leg" pos="0.2 0.1 -0.05"><joint type="hinge" axis="0 1 0"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.2" size="0.03" mass="0.5"/></body>
      </body></worldbody></mujoco>""")
    path = write_recipe(tmp_path, robot={"mjcf": "bot.xml", "base_body": "torso", "radius": 0.34})
    sc = _quiet(load_scenario(path))
    arena = build_arena(sc)
    assert arena.model.body(arena.robot.base_body).name == "robot/torso"
    env = _envs(sc, E=2, driver=CallableDriver(lambda v: np.tile([1.0, 0.0, 0.0], (2, 1))))
    env.start()
    for _ in range(20):
        b = env.step()
    r = env.robot_state()
    _, gid = env.lidar.cast(env.batch, r[:, 0], r[:, 1], r[:, 2])
    robot_geoms = np.flatnonzero(arena.geom_row < 0)
    assert not np.isin(gid, robot_geoms).any()  # rays never see the robot's own bodies
    assert (b.robot[:, 3] > 0.5).all()
    with pytest.raises(Exception, match="robot.base_body: no body 'chassis'"):
        build_arena(
            load_scenario(
                write_recipe(tmp_path, "b2", robot={"mjcf": "bot.xml", "base_body": "chassis"})
            )
        )


def test_the_linear_model_is_the_default_and_records_as_before(tmp_path):
    sc = load_scenario("training")
    assert sc.motion.model == "linear"
    # Left out of the recorded config, so shards keep the bytes they had before the seam.
    assert "model" not in sc.to_dict()["motion"]
    other = load_scenario(write_recipe(tmp_path, motion={"model": "linear", "speed_max": 1.0}))
    assert other.motion.speed_max == 1.0


def test_a_registered_motion_model_moves_the_obstacles_and_resumes(monkeypatch, tmp_path):
    """The seam: a model registered by name gets the robot state and rng_world every step,
    and its state travels with the env's saved state."""
    from vopdata.collectors.sim import motion

    class Drift:
        """Dynamic obstacles step 1 cm towards the robot; counts its steps."""

        def __init__(self, scenario, layout, envs):
            self.steps = np.zeros(envs, np.int64)
            self.seen_robot = None

        def reset(self, field, idx, levels, rng):
            self.steps[idx] = 0
            return np.zeros((len(idx), field.layout.slots, 2))

        def step(self, field, dt, episode_step, levels, robot, rng):
            assert robot.shape == (field.pos.shape[0], ROBOT_FIELDS)
            self.seen_robot = robot.copy()
            to_robot = robot[:, None, :2] - field.pos  # (E, S, 2) world frame
            unit = to_robot / np.maximum(np.linalg.norm(to_robot, axis=-1, keepdims=True), 1e-9)
            dyn = (field.active & field.layout.dynamic[None, :])[..., None]
            field.vel = np.where(dyn, unit * (0.01 / dt), 0.0)
            field.pos = field.pos + field.vel * dt
            self.steps += 1
            rng.random()  # a draw from the world stream, as a crowd model would make

        def get_state(self):
            return {"steps": self.steps.copy()}

        def set_state(self, state):
            self.steps[...] = state["steps"]

    monkeypatch.setitem(motion.MOTION_MODELS, "drift", Drift)
    sc = load_scenario(write_recipe(tmp_path, motion={"model": "drift"}))
    assert sc.to_dict()["motion"]["model"] == "drift"
    sc = dataclasses.replace(sc, curriculum=dataclasses.replace(sc.curriculum, initial_level=9))
    env = _envs(sc, E=3, seed=4)
    env.start()
    pos0 = env.obstacles.pos.copy()
    robot0 = env.robot_state()
    env.step()
    np.testing.assert_array_equal(env.obstacles.motion.seen_robot, robot0)
    moved = np.linalg.norm(env.obstacles.pos - pos0, axis=-1)
    dyn = env.obstacles.active & env.obstacles.layout.dynamic[None, :]
    assert dyn.any() and np.allclose(moved[dyn], 0.01) and (moved[~dyn] == 0).all()
    saved = env.get_state()
    a = [env.step().obstacles for _ in range(3)]
    again = _envs(sc, E=3, seed=99)
    again.start()
    again.set_state(saved)
    assert again.obstacles.motion.steps.tolist() == [1, 1, 1]
    b = [again.step().obstacles for _ in range(3)]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_the_level_table_says_na_where_no_episode_ended():
    from vopdata.collectors.sim.env import LevelStats

    s = LevelStats(10)
    s.samples[3] = 48  # samples, but no episode ended yet
    last = s.table().splitlines()[-1]
    assert last.split()[:2] == ["all", "0"] and last.split()[2:] == ["n/a"] * 3
    s.episodes[3], s.goal[3] = 4, 1
    assert s.table().splitlines()[-1].split()[2:] == ["0.250", "0.000", "0.000"]
