"""A few PPO updates (Stable-Baselines3) on the VOP-Net-wrapped vector env, saved as TorchScript.

The policy sees the wrapped observation (the sim's vector, then VOP-Net's (d, 2) region, see
``vopdata.policy``) and its reward adds r_VO. The saved ``policy.pt`` is the deterministic actor,
``forward(Tensor (E, N + 5 + 2d)) -> Tensor (E, 3)``, with the layout it was trained on recorded
in the file (``vopdata.policy.layout``), so the collector can drive with it and refuses, in one
line, a run that feeds it another observation (no ``--predictor``, another d):

    python examples/train_policy.py --predictor vopnet.ts --out policy.pt --updates 3
    vopdata collect sim --scenario training --out data/next --driver policy.pt --predictor vopnet.ts

A trained policy is not the point of the defaults: a few updates show the loop works end to
end. ``--variant`` picks the paper's ablation (``bench/study_policy.py`` trains all five for one
wall-clock budget, ``--minutes``, and rolls them out):

| variant | the policy sees | its reward | drive it with |
| --- | --- | --- | --- |
| ``basic`` | the sim's vector | the env's | ``--driver policy.pt`` |
| ``input`` | vector + VOP-Net's region | the env's | ``--driver policy.pt --predictor P`` |
| ``reward`` | the sim's vector | the env's + r_VO of VOP-Net's region | ``--driver policy.pt`` |
| ``vopnav`` | vector + VOP-Net's region | the env's + r_VO | ``--driver policy.pt --predictor P`` |
| ``gt`` | vector + the exact region | the env's + r_VO of it | ``--driver policy.pt --predictor gt`` |
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from vopdata.envs import NavVectorEnv, VOPNetWrapper
from vopdata.labels import LabelConfig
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


VARIANTS = ("basic", "input", "reward", "vopnav", "gt")


class WallClock(BaseCallback):
    """Stops learning once ``seconds`` of wall-clock time have passed since training began."""

    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.seconds = seconds
        self.t0 = 0.0

    def _on_training_start(self) -> None:
        self.t0 = time.perf_counter()

    def _on_step(self) -> bool:
        return time.perf_counter() - self.t0 < self.seconds


def make_env(args):
    """The variant's env: the sim's vector env, wrapped unless ``basic``; returns (env, region)."""
    base = NavVectorEnv(args.scenario, num_envs=args.envs)
    if args.variant == "basic":
        return base, "none"
    if args.variant == "gt":  # the exact labels of the sim's robot disk
        cfg = LabelConfig(robot_radius=float(base.scenario.robot.radius))
        return VOPNetWrapper(base, ground_truth=True, reward_weight=args.vo_weight,
                             label_config=cfg), "gt"  # fmt: skip
    if args.predictor is None:
        raise SystemExit(
            f"--variant {args.variant}: needs --predictor (a VOP-Net export or checkpoint)"
        )
    weight = 0.0 if args.variant == "input" else args.vo_weight
    env = VOPNetWrapper(base, predictor=load_predictor(args.predictor), reward_weight=weight,
                        observe=args.variant != "reward")  # fmt: skip
    return env, "none" if args.variant == "reward" else "vopnet"


def train(args) -> dict:
    """Run the updates (or the wall-clock budget); returns what was trained and the file."""
    torch.set_num_threads(args.threads)
    env, region = make_env(args)
    vec = GymnasiumVecEnv(env)
    vec.seed(args.seed)
    model = PPO("MlpPolicy", vec, n_steps=args.n_steps, batch_size=min(args.batch_size, args.n_steps * args.envs),
                n_epochs=args.epochs, seed=args.seed, device="cpu", verbose=0)  # fmt: skip
    before = torch.cat([p.detach().flatten().clone() for p in model.policy.parameters()])
    t0 = time.perf_counter()
    if args.minutes is None:
        model.learn(total_timesteps=args.updates * args.n_steps * args.envs)
    else:  # a wall-clock budget: as many updates as fit
        model.learn(total_timesteps=10**12, callback=WallClock(60.0 * args.minutes))
    wall = time.perf_counter() - t0
    after = torch.cat([p.detach().flatten() for p in model.policy.parameters()])
    space = vec.action_space
    actor = Actor(model.policy, space.low, space.high).eval()
    example = torch.zeros((1,) + vec.observation_space.shape)
    with warnings.catch_warnings():  # torch deprecates TorchScript; the driver format is ours
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(actor, example)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        # The layout it was trained on goes in the file: the driver checks it before a run.
        beams = int(env.unwrapped.scenario.lidar.beams)
        layout = ObservationLayout(beams, (int(example.shape[1]) - 5 - beams) // 2, region)
        traced.save(str(args.out), _extra_files=layout.extra_files())
    vec.close()
    return {"variant": args.variant, "param_change": float((after - before).norm()),
            "out": str(args.out), "obs_size": int(example.shape[1]),
            "env_steps": int(model.num_timesteps), "wall_s": wall,
            "updates": int(model.num_timesteps // (args.n_steps * args.envs))}  # fmt: skip


def parse(argv=None) -> argparse.Namespace:
    """The command line's arguments (``train`` takes them)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predictor", default=None,
                    help="a VOP-Net export or checkpoint (all variants but basic and gt)")  # fmt: skip
    ap.add_argument("--variant", choices=VARIANTS, default="vopnav",
                    help="the ablation's policy (see the table above)")  # fmt: skip
    ap.add_argument("--scenario", default="training")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--n-steps", type=int, default=32, help="steps per env per PPO update")
    ap.add_argument("--batch-size", type=int, default=64, help="PPO minibatch")
    ap.add_argument("--epochs", type=int, default=1, help="PPO epochs per update")
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--minutes", type=float, default=None,
                    help="train for this wall-clock budget instead of --updates")  # fmt: skip
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--vo-weight", type=float, default=1.0, help="weight of r_VO in the reward")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("policy.pt"))
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse(argv)
    res = train(args)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"wrote {res['out']} ({args.variant}, input {res['obs_size']} floats); parameters "
              f"moved by {res['param_change']:.4f} over {res['updates']} updates "
              f"({res['env_steps']} env-steps in {res['wall_s']:.0f} s)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
