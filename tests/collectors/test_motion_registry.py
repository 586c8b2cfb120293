"""Motion-model parameters are registered with the model: a toy model with one parameter is
registered in the test (``monkeypatch`` restores ``MOTION_MODELS``), a recipe sets it, and the
recipe loader, the recorded config, the env and ``vopdata collect sim`` take it without an edit
to ``collectors/sim/scenario.py``."""

from __future__ import annotations

import dataclasses
import inspect
import json
import pickle
from dataclasses import dataclass

import numpy as np
import pytest
from sim_helpers import write_recipe

pytest.importorskip("mujoco")

from vopdata.collectors.sim import motion, scenario  # noqa: E402
from vopdata.collectors.sim.scenario import MotionConfig, load_scenario  # noqa: E402
from vopdata.errors import ScenarioError  # noqa: E402


@dataclass(frozen=True)
class PushParams:
    speed: float = 0.2  # m/s along world +x


class Push:
    """Dynamic obstacles move along world +x at ``motion.push.speed``."""

    params_type = PushParams

    @staticmethod
    def read_params(s) -> PushParams:
        return PushParams(speed=s.num("speed", lo=0.0))

    def __init__(self, scenario, layout, envs):
        self.speed = scenario.motion.params.speed
        self.layout = layout

    def _vel(self, n):
        v = np.zeros((n, self.layout.slots, 2))
        v[..., 0] = self.speed
        return v

    def reset(self, field, idx, levels, rng):
        return self._vel(len(idx))

    def step(self, field, dt, episode_step, levels, robot, rng):
        field.vel[...] = self._vel(field.vel.shape[0])
        field.advance(dt)

    def get_state(self):
        return {}

    def set_state(self, state):
        pass


@pytest.fixture
def push(monkeypatch):
    monkeypatch.setitem(motion.MOTION_MODELS, "push", Push)


def _level9(sc):
    return dataclasses.replace(sc, curriculum=dataclasses.replace(sc.curriculum, initial_level=9))


def test_a_registered_model_reads_its_own_section(push, tmp_path):
    sc = load_scenario(write_recipe(tmp_path, motion={"model": "push", "push": {"speed": 0.7}}))
    assert sc.motion.params == PushParams(0.7) and sc.motion.push == PushParams(0.7)
    assert sc.motion.orca is None  # another registered model's name: not in use
    rec = sc.to_dict()["motion"]
    assert rec["model"] == "push" and rec["push"] == {"speed": 0.7} and "params" not in rec
    # Left out, the section gets the model's defaults; other models record no section.
    assert load_scenario(write_recipe(tmp_path, motion={"model": "push"})).motion.push.speed == 0.2
    assert "push" not in load_scenario("training").to_dict()["motion"]


@pytest.mark.parametrize(
    "section, message",
    [
        ({"model": "push", "push": {"speed": -1}}, r"motion\.push\.speed: must be a number >= 0\.0, got -1"),
        ({"model": "push", "push": {"sped": 1}}, r"motion\.push\.sped: unknown field \(allowed: speed\)"),
        ({"model": "push", "push": [1]}, r"motion\.push: must be a mapping, got list"),
        ({"model": "linear", "push": {"speed": 1}}, r"motion\.push: goes with motion\.model: push, not linear"),
        ({"model": "orca", "push": {}}, r"motion\.push: goes with motion\.model: push, not orca"),
    ],
)  # fmt: skip
def test_its_bad_parameters_are_one_line_errors(push, tmp_path, section, message):
    with pytest.raises(ScenarioError, match=message) as err:
        load_scenario(write_recipe(tmp_path, motion=section))
    assert "\n" not in str(err.value) and "tiny.yaml" in str(err.value)


def test_the_env_runs_it_with_its_parameter(push, tmp_path):
    from vopdata.collectors.sim.drivers import BasicDriver
    from vopdata.collectors.sim.env import SimEnvs

    sc = _level9(load_scenario(write_recipe(tmp_path, motion={"model": "push", "push": {"speed": 0.7}})))  # fmt: skip
    env = SimEnvs(sc, 2, 0, BasicDriver(2, sc.dt))
    env.start()
    ob = env.obstacles
    dyn = ob.active & ob.layout.dynamic[None, :]
    assert dyn.any()
    env.step()
    np.testing.assert_array_equal(ob.vel[dyn][:, 1], 0.0)  # along x (+x, or -x once reflected)
    np.testing.assert_allclose(np.abs(ob.vel[dyn][:, 0]), 0.7)


def test_collect_sim_records_it(push, tmp_path, capsys):
    from vopdata.cli import main

    recipe = write_recipe(tmp_path, motion={"model": "push", "push": {"speed": 0.5}})
    out = tmp_path / "data"
    rc = main(["collect", "sim", "--scenario", str(recipe), "--shards", "1", "--envs", "2",
               "--steps", "5", "--warmup-steps", "0", "--out", str(out), "--no-label", "--quiet"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    cfg = json.loads((out / "manifest.json").read_text())["generator"]["config"]["scenario"]
    assert cfg["motion"]["model"] == "push" and cfg["motion"]["push"] == {"speed": 0.5}


def test_the_loader_names_no_model_and_the_config_keeps_its_interface():
    """scenario.py knows no model by name; MotionConfig takes and gives a model's parameters
    under its name too (``dataclasses.replace(m, replay=...)`` is how ``--replay-data`` works)."""
    source = inspect.getsource(scenario).lower()
    for name in motion.MOTION_MODELS:
        if name != "linear":  # the default's name is the default value of motion.model
            assert name not in source, name
    sc = load_scenario("square")
    m = dataclasses.replace(sc.motion, orca=dataclasses.replace(sc.motion.orca, r_react=0.1))
    assert m.params.r_react == 0.1 and m.orca is m.params and sc.motion.orca.r_react == 0.6
    assert pickle.loads(pickle.dumps(sc)) == sc
    assert MotionConfig(speed_max=1.0).params is None
    with pytest.raises(TypeError, match="unknown field 'speed'"):
        MotionConfig(speed=1.0)
    with pytest.raises(AttributeError):
        sc.motion.nosuch  # noqa: B018
