"""Benchmarks of the Python package uav_policy (issue 20), as `name: value unit` lines.

1. Environment steps per second from Python with random actions, at 1, 16, 256 and 1024
   agents: `gymnasium.make_vec("uav_policy/Hover-v0", num_envs=N)` (the Crazyflie hover task of
   training/configs/hover.toml, RK4 at 100 Hz; the default `copy=True`, every step through
   Gymnasium's API with SAME_STEP autoreset and its infos) against L2F's Python vector
   environment (the `l2f` package, requirements-bench.txt: the calls of its own Stable-Baselines3
   wrapper's `step_wait`, `l2f/wrappers/sb3.py`: step, observe, reward, terminated, resample the
   ended, observe; into buffers allocated once, which is faster than the wrapper itself; the
   better of OpenMP on all cores and on one thread), alternating in the same run, the best of
   the rounds each. Random actions: a pool of 64 uniform [-1, 1] arrays drawn before
   timing, cycled, the same for both (so the generator's cost is in neither figure).
2. Training throughput: `python -m uav_policy.ray_train` with 1 and 2 rollout actors on a local
   Ray cluster against `train learn` on the same config and step budget (each run's own
   env_steps_per_s; ray_train's clock starts once its actors are up).

Usage: pyenv_bench.py [--seconds S] [--rounds R] [--train-steps N] [--no-train]
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time

import gymnasium as gym
import numpy as np

import uav_policy  # noqa: F401

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIZES = (1, 16, 256, 1024)


def pool(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.uniform(-1.0, 1.0, (n, 4)).astype(np.float32) for _ in range(64)]


def ours(n: int, seconds: float) -> float:
    env = gym.make_vec("uav_policy/Hover-v0", num_envs=n)
    env.reset(seed=0)
    acts = pool(n)
    steps = 0
    t0 = time.perf_counter()
    while True:
        for a in acts:
            env.step(a)
        steps += len(acts)
        dt = time.perf_counter() - t0
        if dt >= seconds:
            env.close()
            return steps * n / dt


def l2f_env(n: int, seconds: float) -> float | None:
    try:
        import l2f
    except ImportError:
        return None
    vec = l2f.vector_selector[n]
    device = l2f.Device()
    rng = vec.VectorRng()
    vec.initialize_rng(device, rng, 0)
    envs = vec.VectorEnvironment()
    vec.initialize_environment(device, envs)
    params = vec.VectorParameters()
    states, next_states = vec.VectorState(), vec.VectorState()
    vec.sample_initial_parameters(device, envs, params, rng)
    vec.sample_initial_state(device, envs, params, states, rng)
    od = envs.OBSERVATION_DIM
    obs = np.empty((n, od), dtype=np.float32)
    next_obs = np.empty((n, od), dtype=np.float32)
    rew = np.empty(n, dtype=np.float32)
    dones = np.empty(n, dtype=bool)
    acts = pool(n)
    steps = 0
    t0 = time.perf_counter()
    while True:
        for a in acts:
            vec.step(device, envs, params, states, a, next_states, rng)
            vec.observe(device, envs, params, next_states, obs, rng)
            vec.reward(device, envs, params, states, a, next_states, rew, rng)
            vec.terminated(device, envs, params, states, dones, rng)
            vec.sample_initial_parameters_if_truncated(device, envs, params, dones, rng)
            vec.sample_initial_state_if_truncated(device, envs, params, next_states, dones, rng)
            vec.observe(device, envs, params, next_states, next_obs, rng)
            states.assign(next_states)
        steps += len(acts)
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return steps * n / dt


def l2f_best(n: int, seconds: float) -> float | None:
    """L2F at ``n`` in fresh processes, with OpenMP over all cores and on one thread (its
    threads spin at barriers: on a busy 2-core machine one thread can be much faster); the
    better of the two, to be fair to the reference."""
    best = None
    for threads in (None, "1"):
        env = dict(os.environ)
        if threads:
            env["OMP_NUM_THREADS"] = threads
        out = subprocess.run(
            [sys.executable, os.path.abspath(__file__), "--l2f-only", str(n), "--seconds", str(seconds)],
            capture_output=True,
            text=True,
            timeout=600,
            env=env,
        )
        v = figure(out.stdout, "l2f")
        if v is not None:
            best = v if best is None else max(best, v)
    return best


def figure(text: str, name: str) -> float | None:
    for line in text.splitlines():
        k, _, v = line.partition(":")
        if k.strip() == name:
            try:
                return float(v.split()[0])
            except (ValueError, IndexError):
                return None
    return None


def training(steps: int) -> None:
    cfg = os.path.join(ROOT, "training/configs/hover.toml")
    train = os.path.join(ROOT, "target/release/train")
    with tempfile.TemporaryDirectory(prefix="uavb") as tmp:
        runs = [
            ("train_learn", [train, "learn", "--config", cfg, "--out", f"{tmp}/learn.onnx", "--quiet", "--no-tensorboard"]),
        ]
        for k in (1, 2):
            os.makedirs(f"{tmp}/ray{k}", exist_ok=True)
            runs.append(
                (
                    f"ray_{k}_actors",
                    [sys.executable, "-m", "uav_policy.ray_train", "--config", cfg, "--out", f"{tmp}/ray{k}.onnx",
                     "--actors", str(k), "--ray-temp-dir", f"{tmp}/ray{k}", "--quiet"],
                )
            )
        for name, cmd in runs:
            out = subprocess.run(
                cmd + ["--steps", str(steps), "--seed", "1"],
                capture_output=True,
                text=True,
                timeout=3600,
                env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"},
            )
            if out.returncode != 0:
                print(f"# {name} failed: {out.stderr.strip().splitlines()[-1:]}")
                continue
            v = figure(out.stdout, "env_steps_per_s")
            s = figure(out.stdout, "train_success_rate")
            print(f"pyenv_{name}_env_steps_per_s: {v:.0f} steps/s")
            print(f"pyenv_{name}_train_success_rate: {s:.4f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="per measurement (default 2)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds; the best is printed (default 2)")
    ap.add_argument("--train-steps", type=int, default=1_000_000, help="budget of the training runs (default 1 M)")
    ap.add_argument("--no-train", action="store_true", help="only the environment figures")
    ap.add_argument("--l2f-only", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.l2f_only is not None:
        v = l2f_env(a.l2f_only, a.seconds)
        if v is not None:
            print(f"l2f: {v:.0f}")
        return 0
    if not (0 < a.seconds <= 600) or not (1 <= a.rounds <= 100) or a.train_steps < 1:
        print("pyenv_bench: --seconds in (0, 600], --rounds 1-100, --train-steps >= 1", file=sys.stderr)
        return 2
    have_l2f = l2f_env(1, 0.01) is not None
    if not have_l2f:
        print("# (l2f is not installed: make bench installs it from requirements-bench.txt; no reference)")
    for n in SIZES:
        best_ours, best_l2f = 0.0, 0.0
        for _ in range(a.rounds):
            best_ours = max(best_ours, ours(n, a.seconds))
            if have_l2f:
                best_l2f = max(best_l2f, l2f_best(n, a.seconds) or 0.0)
        print(f"pyenv_env{n}_steps_per_s: {best_ours:.0f} steps/s")
        if have_l2f:
            print(f"l2f_env{n}_steps_per_s: {best_l2f:.0f} steps/s")
            print(f"pyenv_env{n}_vs_l2f: {best_ours / best_l2f:.2f} x")
    if not a.no_train:
        training(a.train_steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
