"""The LiDAR's per-env mj_multiRay back end (cast_each) returns Batch.ray's hits exactly."""

import dataclasses

import numpy as np
import pytest

from vopdata.collectors.sim.drivers import BasicDriver
from vopdata.collectors.sim.env import SimEnvs
from vopdata.collectors.sim.scenario import load_scenario


@pytest.mark.parametrize("name", ["training", "office_mesh"])
def test_cast_each_matches_batch_ray(name):
    sc = load_scenario(name)
    sc = dataclasses.replace(sc, curriculum=dataclasses.replace(sc.curriculum, initial_level=9))
    E = 4
    env = SimEnvs(sc, E, 1, BasicDriver(E, sc.dt))
    env.start()
    rmax = sc.lidar.range_max
    hits = 0
    for _ in range(6):
        env.step()
        r = env.robot_state()
        x, y, yaw = r[:, 0], r[:, 1], r[:, 2]
        d1, g1 = env.lidar.cast(env.batch, x, y, yaw)
        d2, g2 = env.lidar.cast_each(env._models, env._qpos, env._mpos, env._mquat, x, y, yaw)
        ok1 = (d1 >= 0) & (d1 <= rmax)
        ok2 = (d2 >= 0) & (d2 <= rmax)
        np.testing.assert_array_equal(ok1, ok2)  # the same beams return within range
        np.testing.assert_array_equal(d1[ok1], d2[ok1])  # bit for bit
        np.testing.assert_array_equal(g1[ok1], g2[ok1])
        hits += int(ok1.sum())
    assert hits > 6 * E * 50  # obstacles and walls in view, not an empty scene
