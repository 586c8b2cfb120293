"""A few PPO updates (Stable-Baselines3) on the VOP-Net-wrapped vector env, saved as TorchScript.

The policy sees the wrapped observation (the sim's vector, then VOP-Net's (d, 2) region, see
``vopdata.policy``) and its reward adds r_VO. The saved ``policy.pt`` is the deterministic actor,
``forward(Tensor (E, N + 5 + 2d)) -> Tensor (E, 3)``, with the layout it was trained on recorded
in the file (``vopdata.policy.layout``), so the collector can drive with it and refuses, in one
line, a run that feeds it another observation (no ``--predictor``, another d):

    python examples/train_policy.py --predictor vopnet.ts --out policy.pt --updates 3
    vopdata collect sim --scenario training --out data/next --driver policy.pt --predictor vopnet.ts

A trained policy is not the point here: a few updates show the loop works end to end.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from vopdata.envs import NavVectorEnv, VOPNetWrapper
from vopdata.policy import load_predictor
from vopdata.policy.layout import ObservationLayout


class GymnasiumVecEnv(VecEnv):
    """SB3's VecEnv over a gymnasium VectorEnv with same-step autoreset (``NavVectorEnv``)."""

    def __init__(self, env) -> None:
        self.env = env
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions = None
        self._seed = None

    def reset(self):
        obs, _ = self.env.reset(seed=self._seed)
        self._seed = None
        return obs

    def step_async(self, actions) -> None:
        self._actions = np.asarray(actions, np.float64)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        done = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        final = info.get("_final_obs", np.zeros(self.num_envs, bool))
        for i in np.flatnonzero(done):
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            if final[i]:  # SB3 bootstraps truncated episodes from their true last observation
                infos[i]["terminal_observation"] = info["final_obs"][i]
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        self.env.close()

    def seed(self, seed=None):
        self._seed = seed
        return [seed] * self.num_envs

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.env, attr_name)] * self.num_envs

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self.env, method_name)(*args, **kwargs)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs


class Actor(torch.nn.Module):
    """The PPO policy's deterministic action, clipped to the action space."""

    def __init__(self, policy, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        self.features = policy.features_extractor
        self.body = policy.mlp_extractor.policy_net
        self.head = policy.action_net
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        a = self.head(self.body(self.features(obs.float())))  # (E, 3) robot frame vx, vy, wz
        return torch.maximum(torch.minimum(a, self.high), self.low)


def train(args) -> dict:
    """Run the updates; returns the parameter change and the saved file."""
    predictor = load_predictor(args.predictor)
    env = VOPNetWrapper(NavVectorEnv(args.scenario, num_envs=args.envs),
                        predictor=predictor, reward_weight=args.vo_weight)  # fmt: skip
    vec = GymnasiumVecEnv(env)
    vec.seed(args.seed)
    model = PPO("MlpPolicy", vec, n_steps=args.n_steps, batch_size=min(64, args.n_steps * args.envs),
                n_epochs=1, seed=args.seed, device="cpu", verbose=0)  # fmt: skip
    before = torch.cat([p.detach().flatten().clone() for p in model.policy.parameters()])
    model.learn(total_timesteps=args.updates * args.n_steps * args.envs)
    after = torch.cat([p.detach().flatten() for p in model.policy.parameters()])
    space = env.single_action_space
    actor = Actor(model.policy, space.low, space.high).eval()
    example = torch.zeros((1,) + env.single_observation_space.shape)
    with warnings.catch_warnings():  # torch deprecates TorchScript; the driver format is ours
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(actor, example)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        # The layout it was trained on goes in the file: the driver checks it before a run.
        d = env.directions
        layout = ObservationLayout(int(example.shape[1]) - 5 - 2 * d, d, "vopnet")
        traced.save(str(args.out), _extra_files=layout.extra_files())
    vec.close()
    return {"param_change": float((after - before).norm()), "out": args.out,
            "obs_size": int(example.shape[1])}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predictor", required=True, help="a VOP-Net export or checkpoint")
    ap.add_argument("--scenario", default="training")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--n-steps", type=int, default=32, help="steps per env per PPO update")
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--vo-weight", type=float, default=1.0, help="weight of r_VO in the reward")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("policy.pt"))
    args = ap.parse_args(argv)
    res = train(args)
    print(f"wrote {res['out']} (input {res['obs_size']} floats); parameters moved by "
          f"{res['param_change']:.4f} over {args.updates} updates")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
