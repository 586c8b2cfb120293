"""VOP-Net features and the r_VO reward for the arena envs (single or vector).

:class:`VOPNetWrapper` appends a safe-velocity region to every observation and adds
``reward_weight * vo_reward(region, command)`` to every reward, where ``region`` is the one
appended to the observation the agent acted on and ``command`` the (clipped) commanded
robot-frame velocity (vx, vy) of that step. The region is either a VOP-Net's prediction from
the last ``T`` scans (a :class:`~vopdata.policy.HistoryBuffer`, restarted with repeats of an
episode's first scan, as in training) or, with ``ground_truth=True``, the exact label of the
current state (:func:`~vopdata.labels.labels_from_records`, the paper's GT-VOP-Nav ablation).

Observation layout (see :mod:`vopdata.policy`): ``[Observation.vector (N + 5), region (2d)]``,
region row-major ``[v_lo_0, v_hi_0, v_lo_1, ...]``, direction ``j`` at ``-pi + j * 2*pi / d``,
robot frame, m/s. Terminal observations (``infos["final_obs"]`` of a vector env) get the region
of their own instant.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space

from vopdata.envs.nav import Instant, NavEnv, NavVectorEnv
from vopdata.errors import ConfigError
from vopdata.labels import LabelConfig, labels_from_records
from vopdata.policy import HistoryBuffer, Predictor, vo_reward
from vopdata.records import LabelMeta

__all__ = ["VOPNetVectorWrapper", "VOPNetWrapper"]


class _VOPCore:
    """Region bookkeeping shared by the single and the vector wrapper."""

    def _init_vop(
        self,
        env: Any,
        predictor: Predictor | None,
        reward_weight: float,
        ground_truth: bool,
        k: int,
        label_config: LabelConfig | None,
        observe: bool = True,
    ) -> None:
        base = env.unwrapped
        if not isinstance(base, (NavEnv, NavVectorEnv)):
            raise ConfigError(f"VOPNetWrapper needs a NavEnv or NavVectorEnv, got {type(base)}")
        self._base = base
        self._E = 1 if isinstance(base, NavEnv) else base.num_envs
        self.predictor = predictor
        self.history: HistoryBuffer | None
        self.label_config: LabelConfig | None
        self.reward_weight = float(reward_weight)
        self.ground_truth = bool(ground_truth)
        self.k = int(k)
        self.observe = bool(observe)
        sc = base.scenario
        if self.ground_truth:
            if label_config is None and predictor is not None and predictor.label_config:
                label_config = LabelConfig.from_meta(LabelMeta(**predictor.label_config))
            self.label_config = label_config or LabelConfig()
            d, v_max = self.label_config.directions, self.label_config.v_max
            self.history = None
        else:
            if predictor is None:
                raise ConfigError("VOPNetWrapper needs a predictor unless ground_truth=True")
            predictor.require_beams(sc.lidar.beams, f"scenario {sc.name}")
            self.label_config = label_config
            d, v_max = predictor.directions, predictor.v_max
            self.history = HistoryBuffer(self._E, predictor.history, predictor.beams,
                                         ego_motion=predictor.ego_motion)  # fmt: skip
        if not 1 <= self.k <= d:
            raise ConfigError(f"k must be in 1..{d}, got {k}")
        self.directions = int(d)
        self._region = np.zeros((self._E, d, 2), np.float32)  # the region the agent sees now
        # A NavEnv is one env (E = 1), a NavVectorEnv has its single-env space.
        base_space = base.observation_space if isinstance(base, NavEnv) else (
            base.single_observation_space)  # fmt: skip
        if self.observe:
            low = np.concatenate([base_space.low, np.zeros(2 * d, np.float32)])
            high = np.concatenate([base_space.high, np.full(2 * d, v_max, np.float32)])
            self._single_space = spaces.Box(low, high, dtype=np.float32)
        else:  # the only-reward ablation: r_VO shapes the reward, the agent never sees the region
            self._single_space = spaces.Box(base_space.low, base_space.high, dtype=np.float32)

    def _regions(self, inst: Instant, mask: np.ndarray | None = None) -> np.ndarray:
        """(n, d, 2) float32 regions of the masked envs (all when None) at ``inst``."""
        m = slice(None) if mask is None else mask
        if self.ground_truth:
            fp = None if inst.footprints is None else inst.footprints[m]  # mesh pieces
            return labels_from_records(inst.robot[m], inst.obstacles[m], self.label_config, fp)
        h = self.history
        assert h is not None and self.predictor is not None  # both set without ground_truth
        poses = h.poses[m] if h.poses is not None else None
        return self.predictor.predict(h.scans[m], poses).astype(np.float32, copy=False)

    def _augment(self, vector: np.ndarray, region: np.ndarray) -> np.ndarray:
        """(n, N + 5), (n, d, 2) -> (n, N + 5 + 2d) float32 ((n, N + 5) when not observed)."""
        if not self.observe:
            return vector.astype(np.float32, copy=False)
        flat = region.reshape(region.shape[0], -1)  # row-major: v_lo_0, v_hi_0, v_lo_1, ...
        return np.concatenate([vector, flat], axis=1).astype(np.float32, copy=False)

    def _start(self, vector: np.ndarray) -> np.ndarray:
        """After a base reset: every env begins an episode at the current instant."""
        inst = self._base.instant()
        if self.history is not None:
            self.history.reset(np.ones(self._E, bool), inst.ranges, inst.poses)
        self._region = self._regions(inst)
        return self._augment(vector.reshape(self._E, -1), self._region)

    def _advance(
        self, vector: np.ndarray, reward: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """After a base step; returns (obs (E, D'), reward (E,), final obs (E, D') or None)."""
        b = self._base
        cmd = torch.from_numpy(np.ascontiguousarray(b.last_command[:, :2]))  # (E, 2) robot frame
        r_vo = vo_reward(torch.from_numpy(self._region), cmd, self.k).double().numpy()  # (E,)
        reward = np.asarray(reward, np.float64).reshape(self._E) + self.reward_weight * r_vo
        inst = b.step_instant  # t_{k+1} before any respawn
        assert inst is not None  # every base step sets it
        if self.history is not None:
            self.history.push(inst.ranges, inst.poses)
        region = self._regions(inst)
        done = b.reset_mask  # envs already respawned by the step (vector autoreset)
        final = None
        if done.any():
            final = self._augment(inst.vector, region)
            cur = b.instant()
            if self.history is not None:
                self.history.reset(done, cur.ranges, cur.poses)
            region[done] = self._regions(cur, done)
        self._region = region
        return self._augment(vector.reshape(self._E, -1), region), reward, final


class VOPNetWrapper(_VOPCore, gymnasium.Wrapper):
    """Appends a VOP-Net region to the observation and adds the r_VO reward.

    Given a vector env (:class:`NavVectorEnv`), construction returns a
    :class:`VOPNetVectorWrapper` instead, so one call serves both.

    Args:
        env: a :class:`NavEnv` (or wrapper of one) or a :class:`NavVectorEnv`.
        predictor: a :class:`~vopdata.policy.Predictor` (optional with ``ground_truth``).
        reward_weight: the weight of ``vo_reward`` added to the env's reward.
        ground_truth: append the exact label of the current state instead of a prediction.
        k: nearest directions ``vo_reward`` interpolates over.
        label_config: the labels' :class:`LabelConfig` with ``ground_truth`` (default: the
            predictor's ``label_config`` if it has one, else ``LabelConfig()``).
        observe: append the region to the observation; False keeps the env's own observation
            and only adds r_VO to the reward (the paper's "only reward" ablation).
    """

    def __new__(cls, env, *args, **kwargs):
        if cls is VOPNetWrapper and isinstance(env, VectorEnv):
            return VOPNetVectorWrapper(env, *args, **kwargs)
        return super().__new__(cls)

    def __init__(self, env, predictor=None, reward_weight: float = 1.0,
                 ground_truth: bool = False, k: int = 5,
                 label_config: LabelConfig | None = None, observe: bool = True) -> None:  # fmt: skip
        gymnasium.Wrapper.__init__(self, env)
        self._init_vop(env, predictor, reward_weight, ground_truth, k, label_config, observe)
        self.observation_space = self._single_space

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._start(obs)[0], info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        out, r, _ = self._advance(obs, np.array([reward]))
        return out[0], float(r[0]), terminated, truncated, info


class VOPNetVectorWrapper(_VOPCore, VectorWrapper):
    """:class:`VOPNetWrapper` for a :class:`NavVectorEnv` (same arguments); predictions are
    batched over the E envs; ``infos["final_obs"]`` entries are augmented too."""

    def __init__(self, env, predictor=None, reward_weight: float = 1.0,
                 ground_truth: bool = False, k: int = 5,
                 label_config: LabelConfig | None = None, observe: bool = True) -> None:  # fmt: skip
        VectorWrapper.__init__(self, env)
        self._init_vop(env, predictor, reward_weight, ground_truth, k, label_config, observe)
        self.single_observation_space = self._single_space
        self.observation_space = batch_space(self._single_space, self._E)

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._start(obs), infos

    def step(self, actions):
        obs, reward, terminated, truncated, infos = self.env.step(actions)
        out, r, final = self._advance(obs, reward)
        if final is not None:
            fo = np.full(self._E, None, dtype=object)
            for i in np.flatnonzero(infos["_final_obs"]).tolist():
                fo[i] = final[i]
            infos["final_obs"] = fo
        return out, r, terminated, truncated, infos
