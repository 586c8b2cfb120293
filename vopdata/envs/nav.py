"""Gymnasium environments over the arena sim: one env (:class:`NavEnv`) or E lockstep envs.

Timing and terminal observations
--------------------------------
The sim (:class:`~vopdata.collectors.sim.env.SimEnvs`) logs an instant's termination only when
it steps *from* that instant, and respawns the env in the same call. Gymnasium needs the flag
with the observation of the instant that ends the episode. Termination never depends on the
command taken at an instant (contacts of its configuration, its goal distance, its step index),
so these envs ask the sim for it as soon as an instant is observed
(:meth:`SimEnvs.pending_termination`). One ``step(action)`` therefore is:

1. the sim steps from ``t_k`` with ``action`` (the sample of ``t_k``, known not terminal);
2. ``t_{k+1}`` is observed; its termination is read: COLLISION or GOAL -> ``terminated``,
   TIMEOUT -> ``truncated``; the returned observation is that of ``t_{k+1}``, the true
   terminal observation when the episode ends;
3. an ended episode is closed at ``t_{k+1}`` without advancing time
   (:meth:`SimEnvs.end_episodes`): at the next ``reset()`` for :class:`NavEnv`, at once for
   :class:`NavVectorEnv` (same-step autoreset).

An episode thus has ``episode_steps`` instants and ``episode_steps - 1`` actions, as logged data.

Reward (per step, from ``t_k`` to ``t_{k+1}``)::

    r = progress_weight * (g_k - g_{k+1})          # g: goal distance, m
        - collision_penalty * [t_{k+1} is COLLISION]
        + goal_bonus * [t_{k+1} is GOAL]
        - time_penalty                              # agility: every step costs

"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from vopdata.collectors.sim.arena import build_arena
from vopdata.collectors.sim.drivers import Driver, Observation
from vopdata.collectors.sim.env import SimEnvs
from vopdata.collectors.sim.scenario import Scenario, load_scenario
from vopdata.errors import ConfigError, VopdataError
from vopdata.schema import ROBOT_X, ROBOT_Y, ROBOT_YAW, Termination

__all__ = ["ActionDriver", "Instant", "NavEnv", "NavVectorEnv", "RewardWeights"]

_NONE = int(Termination.NONE)
_GOAL, _COLLISION, _TIMEOUT = (
    int(Termination.GOAL),
    int(Termination.COLLISION),
    int(Termination.TIMEOUT),
)
_MAX_RESPAWNS = 100  # spawns in contact end at once; more in a row means a broken scenario


class ActionDriver(Driver):
    """A driver whose command is whatever the RL agent set last.

    Attributes:
        action: (E, 3) robot-frame vx, vy (m/s) and wz (rad/s), as given (the sim clips it).
    """

    def __init__(self, envs: int) -> None:
        self.action = np.zeros((int(envs), 3))

    def act(self, obs: Observation, rng: np.random.Generator) -> np.ndarray:
        return self.action.copy()

    def get_state(self) -> dict[str, Any]:
        return {"action": self.action.copy()}

    def set_state(self, state: dict[str, Any]) -> None:
        self.action[...] = state["action"]


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward formula in the module docstring."""

    progress_weight: float = 1.0  # per metre of goal distance gained
    collision_penalty: float = 10.0
    goal_bonus: float = 10.0
    time_penalty: float = 0.01  # per step


@dataclass(frozen=True)
class Instant:
    """One observed instant of E envs, as the sim logs it (rows are copies).

    Attributes:
        vector: (E, N + 5) float32 observation (``Observation.vector``).
        ranges: (E, N) float32 logged ranges, m, +inf = no return.
        robot: (E, ROBOT_FIELDS) world-frame x, y, yaw, vx, vy, wz.
        obstacles: (E, M, OBSTACLE_FIELDS) world-frame obstacle rows.
        footprints: (E, M, K, 2) vertices of the POLYGON rows (mesh pieces), or None.
    """

    vector: np.ndarray
    ranges: np.ndarray
    robot: np.ndarray
    obstacles: np.ndarray
    footprints: np.ndarray | None = None

    @property
    def poses(self) -> np.ndarray:
        """(E, 3) world-frame x, y (m), yaw (rad)."""
        return self.robot[:, [ROBOT_X, ROBOT_Y, ROBOT_YAW]]


def _scenario(scenario: str | Path | Scenario) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def _spaces(sc: Scenario) -> tuple[spaces.Box, spaces.Box]:
    B, rmax = sc.lidar.beams, float(sc.lidar.range_max)
    low = np.full(B + 5, -np.inf, np.float32)
    high = np.full(B + 5, np.inf, np.float32)
    low[:B], high[:B] = 0.0, rmax  # ranges, m (misses as range_max)
    obs = spaces.Box(low, high, dtype=np.float32)
    v, w = float(sc.robot.max_speed), float(sc.robot.max_yaw_rate)
    act = spaces.Box(np.array([-v, -v, -w], np.float32), np.array([v, v, w], np.float32))
    return obs, act


class _NavCore:
    """What both envs share: the sim, its action driver, rewards and instants."""

    def _init_core(
        self, scenario: str | Path | Scenario, envs: int, weights: RewardWeights | None
    ) -> None:
        self.scenario = _scenario(scenario)
        if int(envs) < 1:
            raise ConfigError(f"envs must be >= 1, got {envs}")
        self.weights = weights or RewardWeights()
        self._arena = build_arena(self.scenario)  # reused by every reseeded sim
        self._driver = ActionDriver(envs)
        self._E = int(envs)
        self.sim: SimEnvs | None = None
        self.last_command = np.zeros((self._E, 3))  # (E, 3) clipped command of the last step
        self.step_instant: Instant | None = None  # t_{k+1} before any respawn
        self.reset_mask = np.zeros(self._E, bool)  # envs that began an episode in the last call

    def _new_sim(self, seed: int) -> None:
        self.sim = SimEnvs(self.scenario, self._E, np.random.SeedSequence(seed), self._driver,
                           arena=self._arena)  # fmt: skip
        self._driver.action[...] = 0.0
        self.sim.start()
        self._settle(np.ones(self._E, bool))

    @property
    def _live(self) -> SimEnvs:
        """The sim; the first reset builds it."""
        assert self.sim is not None, "reset() first"
        return self.sim

    def _settle(self, mask: np.ndarray) -> None:
        """Re-spawn the envs of ``mask`` whose first instant is already terminal (in contact)."""
        for _ in range(_MAX_RESPAWNS):
            codes = self._live.pending_termination()
            bad = mask & (codes != _NONE)
            if not bad.any():
                return
            self._live.end_episodes(bad, codes)
        raise VopdataError(f"{_MAX_RESPAWNS} spawns in a row ended at once; check the scenario")

    def instant(self) -> Instant:
        """The sim's current instant (copies)."""
        s = self._live
        return Instant(s.observation.vector.copy(), s.current_ranges.copy(),
                       s.current_robot.copy(), s.current_obstacles.copy(),
                       s.current_footprints)  # fmt: skip

    def _sim_step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step the sim; returns (codes (E,), rewards (E,) float64, goal distance (E,))."""
        a = np.asarray(actions, dtype=np.float64).reshape(self._E, 3)
        self._driver.action[...] = a
        g0 = self._live.goal_distance()
        out = self._live.step()
        if (out.termination != _NONE).any():  # cannot happen: ended instants are closed at once
            raise VopdataError("the sim stepped from a terminal instant")
        self.last_command = out.command
        codes = self._live.pending_termination()
        g1 = self._live.goal_distance()
        w = self.weights
        r = w.progress_weight * (g0 - g1) - w.time_penalty
        r = r - w.collision_penalty * (codes == _COLLISION) + w.goal_bonus * (codes == _GOAL)
        self.step_instant = self.instant()
        return codes, r, g1

    def _stepped(self) -> Instant:
        """The instant the last step reached (before any respawn)."""
        assert self.step_instant is not None  # set by every reset and step
        return self.step_instant


class NavEnv(_NavCore, gymnasium.Env):
    """One arena env of a scenario as a Gymnasium env.

    Observation: ``Observation.vector`` (N + 5,) float32: ranges (m, misses as range_max), goal
    in the robot frame (m), robot velocity vx, vy (m/s, robot frame), wz (rad/s).
    Action: (3,) robot-frame vx, vy (m/s), wz (rad/s); the sim clips it as the robot does
    (speed to ``max_speed``, yaw rate to ``max_yaw_rate``).
    Reward: see the module docstring (weights as constructor arguments).
    ``terminated`` on GOAL or COLLISION, ``truncated`` on TIMEOUT, with the observation of the
    instant that ended the episode. ``reset(seed=s)`` rebuilds the sim from ``s`` (world,
    sensor and driver streams), so equal seeds replay exactly; ``reset()`` continues the
    streams and the curriculum.

    Args:
        scenario: a recipe name, a recipe path or a :class:`Scenario`.
        progress_weight, collision_penalty, goal_bonus, time_penalty: reward weights.
        render_mode: only None is supported.
    """

    metadata = {"render_modes": []}
    observation_space: spaces.Box  # both from _spaces
    action_space: spaces.Box

    def __init__(self, scenario: str | Path | Scenario = "training", *,
                 progress_weight: float = 1.0, collision_penalty: float = 10.0,
                 goal_bonus: float = 10.0, time_penalty: float = 0.01,
                 render_mode: str | None = None) -> None:  # fmt: skip
        if render_mode is not None:
            raise ConfigError(f"NavEnv has no render modes, got {render_mode!r}")
        w = RewardWeights(progress_weight, collision_penalty, goal_bonus, time_penalty)
        self._init_core(scenario, 1, w)
        self.observation_space, self.action_space = _spaces(self.scenario)
        self._ended = True
        self._code = _NONE

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None or self.sim is None:
            # Unseeded first reset: draw from Gymnasium's own (randomly seeded) generator.
            s = seed if seed is not None else int(self.np_random.integers(2**63))
            self._new_sim(s)
        else:
            self._live.end_episodes(np.ones(1, bool), np.array([self._code], np.int8))
            self._settle(np.ones(1, bool))
        self._ended, self._code = False, _NONE
        self.reset_mask = np.ones(1, bool)
        self.step_instant = self.instant()
        return self._live.observation.vector[0].copy(), self._info(
            self._live.goal_distance(), _NONE
        )

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._ended:
            raise VopdataError("step() after the episode ended: call reset() first")
        codes, r, g = self._sim_step(action)
        code = int(codes[0])
        self._code = code
        self._ended = code != _NONE
        self.reset_mask = np.zeros(1, bool)
        obs = self._stepped().vector[0]
        terminated = code in (_GOAL, _COLLISION)
        truncated = code == _TIMEOUT
        return obs, float(r[0]), terminated, truncated, self._info(g, code)

    @staticmethod
    def _info(g: np.ndarray, code: int) -> dict[str, Any]:
        return {"termination": int(code), "goal_distance": float(g[0])}


class NavVectorEnv(_NavCore, VectorEnv):
    """E lockstep arena envs of one scenario (one :class:`SimEnvs`) as a Gymnasium vector env.

    Spaces, actions, rewards and termination are those of :class:`NavEnv`, batched.

    Autoreset is Gymnasium 1.x ``AutoresetMode.SAME_STEP``: on the step that ends env i's
    episode, ``obs[i]`` is already the new episode's first observation, ``terminated[i]`` /
    ``truncated[i]`` describe the ended one, and ``infos["final_obs"]`` (an object array of
    length E, None where no episode ended) holds its true terminal observation, with the mask
    ``infos["_final_obs"]``; ``infos["final_info"]`` / ``infos["_final_info"]`` likewise hold
    the ended episode's per-env info. The new episode starts at the same sim instant the old
    one ended (time does not advance).

    Args:
        scenario: a recipe name, a recipe path or a :class:`Scenario`.
        num_envs: E.
        progress_weight, collision_penalty, goal_bonus, time_penalty: reward weights.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}
    single_observation_space: spaces.Box  # both from _spaces
    single_action_space: spaces.Box

    def __init__(self, scenario: str | Path | Scenario = "training", num_envs: int = 1, *,
                 progress_weight: float = 1.0, collision_penalty: float = 10.0,
                 goal_bonus: float = 10.0, time_penalty: float = 0.01) -> None:  # fmt: skip
        w = RewardWeights(progress_weight, collision_penalty, goal_bonus, time_penalty)
        self._init_core(scenario, num_envs, w)
        self.num_envs = self._E
        self.single_observation_space, self.single_action_space = _spaces(self.scenario)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start every env afresh; ``seed`` (an int) rebuilds the sim's streams from it."""
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ConfigError(f"NavVectorEnv.reset takes one int seed, got {seed!r}")
        super().reset(seed=seed)
        s = seed if seed is not None else int(self.np_random.integers(2**63))
        self._new_sim(s)
        self.reset_mask = np.ones(self._E, bool)
        self.step_instant = self.instant()
        g = self._live.goal_distance()
        return self._live.observation.vector.copy(), self._infos(g, np.zeros(self._E, np.int8))

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self.sim is None:
            raise VopdataError("step() before reset()")
        codes, r, g = self._sim_step(actions)
        done = codes != _NONE
        terminated = (codes == _GOAL) | (codes == _COLLISION)
        truncated = codes == _TIMEOUT
        infos = self._infos(g, codes)
        self.reset_mask = done
        if done.any():
            final = np.full(self._E, None, dtype=object)
            for i in np.flatnonzero(done).tolist():
                final[i] = self._stepped().vector[i]
            infos["final_obs"], infos["_final_obs"] = final, done.copy()
            infos["final_info"] = {k: v.copy() for k, v in infos.items() if k[0] != "_"
                                   and k != "final_obs"}  # fmt: skip
            infos["final_info"].update({"_" + k: done.copy() for k in list(infos["final_info"])})
            infos["_final_info"] = done.copy()
            self._live.end_episodes(done, codes)
            self._settle(done)
            # As SyncVectorEnv: the top-level info of a reset env is its new episode's.
            infos["termination"][done] = _NONE
            infos["goal_distance"][done] = self._live.goal_distance()[done]
        obs = self._live.observation.vector.copy()
        return obs, r.astype(np.float64), terminated, truncated, infos

    def _infos(self, g: np.ndarray, codes: np.ndarray) -> dict[str, Any]:
        m = np.ones(self._E, bool)
        return {"termination": codes.astype(np.int64), "_termination": m,
                "goal_distance": g.astype(np.float64), "_goal_distance": m.copy()}  # fmt: skip
