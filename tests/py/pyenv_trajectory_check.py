"""Same seed, same trajectory: uav_policy's Gymnasium environment against `train`'s own
(issue 20). tests/tests/pyenv.rs steps training's VecEnv (as `train learn --seed SEED` makes
it) with a sequence of actions and writes what it saw; this replays the same actions through
`gymnasium.make_vec` and requires every observation, reward and flag to be bit-identical.

Usage: pyenv_trajectory_check.py DIR CONFIG NUM_ENVS SEED STEPS
(DIR holds obs.f32 [(STEPS + 1), N, D], act.f32 [STEPS, N, 4], rew.f32 [STEPS, N],
term.u8 and trunc.u8 [STEPS, N], written by the Rust test.)
"""

import os
import sys

import gymnasium as gym
import numpy as np

import uav_policy  # noqa: F401


def main() -> int:
    d, config, n, seed, steps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    env = gym.make_vec("uav_policy/Hover-v0", num_envs=n, config=config)
    od = env.unwrapped.core.obs_dim
    load = lambda name, dt: np.fromfile(os.path.join(d, name), dtype=dt)  # noqa: E731
    ref_obs = load("obs.f32", np.float32).reshape(steps + 1, n, od)
    act = load("act.f32", np.float32).reshape(steps, n, 4)
    ref_rew = load("rew.f32", np.float32).reshape(steps, n)
    ref_term = load("term.u8", np.uint8).reshape(steps, n).astype(bool)
    ref_trunc = load("trunc.u8", np.uint8).reshape(steps, n).astype(bool)
    obs, _ = env.reset(seed=seed)
    if not np.array_equal(obs, ref_obs[0]):
        print(f"reset: observations differ at {np.argwhere(obs != ref_obs[0])[:5].tolist()}")
        return 1
    ended = 0
    for t in range(steps):
        obs, rew, term, trunc, _ = env.step(act[t])
        for name, got, want in (
            ("obs", obs, ref_obs[t + 1]),
            ("reward", rew, ref_rew[t]),
            ("terminated", term, ref_term[t]),
            ("truncated", trunc, ref_trunc[t]),
        ):
            if not np.array_equal(got, want):
                print(f"step {t}: {name} differs at {np.argwhere(got != want)[:5].tolist()}")
                return 1
        ended += int((term | trunc).sum())
    print(f"steps_compared: {steps}")
    print(f"agents: {n}")
    print(f"episodes_ended: {ended}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
