"""Train the hover task with Stable-Baselines3's PPO on uav_policy's environment, then export
the policy with `uav_policy.export_onnx`, so that `train eval` and `autopilot` fly it (issue 20).

SB3 and torch are not in the project's `.venv` (torch is multi-gigabyte): make a venv for this
example (README, "The environment from Python"):

    python3 -m venv /tmp/sb3venv
    /tmp/sb3venv/bin/pip install -r examples/requirements-sb3.txt
    PATH=/tmp/sb3venv/bin:$PATH /tmp/sb3venv/bin/pip install --no-build-isolation ./pyenv
    /tmp/sb3venv/bin/python examples/sb3_hover.py --steps 2000000 --out out/hover_sb3.onnx
    target/release/train eval --policy out/hover_sb3.onnx --config training/configs/hover.toml

The hyper-parameters are those of training/configs/hover.toml's [ppo] (SB3's names), with a
tanh 64-64 MlpPolicy as our PPO's, observations normalised by SB3's VecNormalize (exported
into the graph) and the policy's mean started at the hover action as our PPO starts it.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

import uav_policy


class SB3VecEnv(VecEnv):
    """uav_policy's Gymnasium VectorEnv under SB3's own VecEnv API (SB3 2.x does not take a
    `gymnasium.vector.VectorEnv`): dones = terminated | truncated, the ended episode's last
    observation as `terminal_observation`, `TimeLimit.truncated` for time limits."""

    def __init__(self, num_envs: int, config: str | None) -> None:
        self.venv = gym.make_vec("uav_policy/Hover-v0", num_envs=num_envs, config=config)
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._seed: int | None = None

    def reset(self) -> np.ndarray:
        obs, _ = self.venv.reset(seed=self._seed)
        self._seed = None
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.clip(actions, -1.0, 1.0).astype(np.float32)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rew, term, trunc, info = self.venv.step(self._actions)
        dones = term | trunc
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            infos[i]["episode"] = {
                "r": float(info["final_info"]["return"][i]),
                "l": int(info["final_info"]["length"][i]),
                "t": 0.0,
            }
            infos[i]["is_success"] = bool(info["final_info"]["success"][i])
        return obs, rew.astype(np.float32), dones, infos

    def seed(self, seed: int | None = None) -> list[int | None]:
        self._seed = seed
        return [seed] * self.num_envs

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.venv.unwrapped, attr_name)] * self.num_envs

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.venv.unwrapped, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        return [getattr(self.venv.unwrapped, method_name)(*args, **kwargs)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * self.num_envs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="a train TOML (default: training/configs/hover.toml)")
    ap.add_argument("--envs", type=int, default=256, help="agents (hover.toml's n_agents)")
    ap.add_argument("--steps", type=int, default=2_000_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="out/hover_sb3.onnx")
    a = ap.parse_args()
    torch.set_num_threads(2)
    raw = SB3VecEnv(a.envs, a.config)
    env = VecNormalize(raw, norm_obs=True, norm_reward=False, clip_obs=10.0, epsilon=1e-8)
    hover = float(raw.venv.unwrapped.core.hover_action)
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=64,
        batch_size=2048,
        n_epochs=4,
        learning_rate=1e-3,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        vf_coef=0.5,
        max_grad_norm=0.5,
        policy_kwargs=dict(
            net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh, log_std_init=-1.0
        ),
        seed=a.seed,
        device="cpu",
        verbose=0,
    )
    with torch.no_grad():
        model.policy.action_net.bias.fill_(hover)
    t0 = time.perf_counter()
    model.learn(total_timesteps=a.steps)
    wall = time.perf_counter() - t0
    # The deterministic policy: mlp_extractor.policy_net (Linear, Tanh, ...) then action_net.
    linears = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    linears.append(model.policy.action_net)
    weights = [m.weight.detach().cpu().numpy().T for m in linears]
    biases = [m.bias.detach().cpu().numpy() for m in linears]
    uav_policy.export_onnx(
        a.out,
        weights,
        biases,
        a.config,
        obs_mean=env.obs_rms.mean,
        obs_var=env.obs_rms.var,
        metadata={"training_driver": "examples/sb3_hover.py", "training_env_steps": str(model.num_timesteps)},
    )
    print(f"policy: {a.out}")
    print(f"env_steps: {model.num_timesteps}")
    print(f"wall_s: {wall:.1f} s")
    print(f"env_steps_per_s: {model.num_timesteps / wall:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
