"""Gymnasium's checks of uav_policy's environments (issue 20), run by tests/tests/pyenv.rs.

- `gymnasium.utils.env_checker.check_env` (Gymnasium's checker, single environments) on
  `uav_policy/Hover-v0` and `uav_policy/Gates-v0` made with `gymnasium.make`, every warning an
  error;
- the vector-environment API as Gymnasium 1.4 defines it (it ships no vector checker: these are
  the properties `check_env` checks, for `gymnasium.make_vec`, plus SAME_STEP autoreset):
  spaces, `metadata["autoreset_mode"]`, seeded reset and step determinism, returned data not
  reused, `final_obs` / `final_info` and their masks, `reset(options=...)`, refused input.

Prints `name: value` lines; exits non-zero with the failed check.
"""

import os
import sys
import tempfile
import warnings

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.vector import AutoresetMode, VectorEnv

import uav_policy  # noqa: F401  (registers the ids)


def check_single(env_id: str) -> None:
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()
    print(f"check_env_{env_id.split('/')[1]}: ok")


def check_vector(env_id: str, n: int) -> None:
    env = gym.make_vec(env_id, num_envs=n)
    u = env.unwrapped
    assert isinstance(u, VectorEnv), type(u)
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP, env.metadata
    d = u.core.obs_dim
    assert env.single_observation_space.shape == (d,), env.single_observation_space
    assert env.observation_space.shape == (n, d), env.observation_space
    assert env.single_observation_space.dtype == np.float32
    assert env.action_space.shape == (n, 4) and float(env.action_space.low.min()) == -1.0
    assert float(env.action_space.high.max()) == 1.0

    # Seeded reset: the same seed the same observations; another seed others; `reset()`
    # after a seeded reset deterministic too.
    o1, i1 = env.reset(seed=7)
    o1b, _ = env.reset()
    o2, _ = env.reset(seed=7)
    o2b, _ = env.reset()
    o3, _ = env.reset(seed=8)
    assert isinstance(i1, dict)
    assert data_equivalence(o1, o2, exact=True), "reset(seed=7) twice differs"
    assert data_equivalence(o1b, o2b, exact=True), "reset() after reset(seed=7) differs"
    assert not data_equivalence(o1, o3), "reset(seed=8) equals reset(seed=7)"
    assert o1 in env.observation_space, "reset observation outside the observation space"

    # Step determinism for the same seed and actions.
    env.action_space.seed(3)
    acts = [env.action_space.sample() for _ in range(20)]
    runs = []
    for _ in range(2):
        env.reset(seed=11)
        runs.append([env.step(a) for a in acts])
    for (oa, ra, ta, ua, _), (ob, rb, tb, ub, _) in zip(*runs):
        assert data_equivalence(oa, ob, exact=True) and data_equivalence(ra, rb, exact=True)
        assert data_equivalence(ta, tb, exact=True) and data_equivalence(ua, ub, exact=True)
    # The returned data is not the environment's buffer (copy=True, the default).
    first = runs[0][0][0]
    env.reset(seed=11)
    env.step(acts[0])
    assert data_equivalence(first, runs[1][0][0], exact=True), "a returned array was overwritten"
    o, r, te, tr, info = runs[0][-1]
    assert o.dtype == np.float32 and o.shape == (n, d)
    assert r.shape == (n,) and te.dtype == np.bool_ and tr.dtype == np.bool_
    assert o in env.observation_space

    # SAME_STEP autoreset: run random actions until episodes end, check final_obs/final_info.
    env.reset(seed=5)
    ended_total = 0
    for _ in range(3000):
        o, r, te, tr, info = env.step(env.action_space.sample())
        done = te | tr
        if done.any():
            assert set(info) >= {"final_obs", "_final_obs", "final_info", "_final_info"}, info.keys()
            assert np.array_equal(info["_final_obs"], done), "the final_obs mask is not terminated | truncated"
            for i in np.flatnonzero(done):
                fo = info["final_obs"][i]
                assert fo is not None and fo in env.single_observation_space
                assert not np.array_equal(fo, o[i]), "the new episode's first observation equals the final one"
            for i in np.flatnonzero(~done):
                assert info["final_obs"][i] is None
            fi = info["final_info"]
            for key in ("return", "length", "success", "crash"):
                assert fi[key].shape == (n,) and np.array_equal(fi["_" + key], done), key
            assert (fi["length"][done] > 0).all()
            ended_total += int(done.sum())
        else:
            assert info == {}, info
        if ended_total >= 2 * n:
            break
    assert ended_total >= n, f"only {ended_total} episodes ended"

    # reset(options=...): a known key, an unknown key refused, bad actions refused.
    env.reset(seed=1, options={"mode": "eval"})
    env.reset(options={})
    for bad in ({"nope": 1}, {"mode": "fly"}):
        try:
            env.reset(options=bad)
        except ValueError:
            pass
        else:
            raise AssertionError(f"reset(options={bad}) was accepted")
    for bad_action in (np.zeros((n, 3), np.float32), np.zeros(n * 4 + 1, np.float32)):
        try:
            env.step(bad_action)
        except ValueError:
            pass
        else:
            raise AssertionError(f"step(actions of shape {bad_action.shape}) was accepted")
    # Out-of-range and non-finite actions are the contract's to clamp, never a crash.
    o, *_ = env.step(np.full((n, 4), np.nan, np.float32))
    assert np.isfinite(o).all()
    env.close()

    # A fresh environment refuses a step before reset.
    fresh = gym.make_vec(env_id, num_envs=2)
    try:
        fresh.step(np.zeros((2, 4), np.float32))
    except gym.error.ResetNeeded:
        pass
    else:
        raise AssertionError("step before reset was accepted")
    # Gymnasium's own vectorisation of the single environment works on the same id.
    sync = gym.make_vec(env_id, num_envs=2, vectorization_mode="sync")
    so, _ = sync.reset(seed=2)
    assert so.shape == (2, d)
    sync.step(sync.action_space.sample())
    sync.close()
    print(f"vector_checks_{env_id.split('/')[1]}: ok")


def check_stack() -> None:
    """A config with a stack of 3 observations (contract version 2): the width follows the
    config, and an ended episode's final_obs is the stack its last step started from with the
    last frame pushed on."""
    text = uav_policy._core.default_config("hover").replace("[task]\n", "[task]\nobs_stack = 3\n", 1)
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
        f.write(text)
    n = 16
    env = gym.make_vec("uav_policy/Hover-v0", num_envs=n, config=f.name)
    os.unlink(f.name)
    k = env.unwrapped.core.obs_dim
    plain = gym.make_vec("uav_policy/Hover-v0", num_envs=1).unwrapped.core.obs_dim
    assert k == 3 * plain, (k, plain)
    assert env.single_observation_space.shape == (k,)
    o, _ = env.reset(seed=3)
    checked = 0
    for _ in range(400):
        prev = o
        o, _, te, tr, info = env.step(env.action_space.sample())
        for i in np.flatnonzero(te | tr):
            fo = info["final_obs"][i]
            assert np.array_equal(fo[: k - plain], prev[i][plain:]), "final_obs is not the shifted stack"
            # The new episode's stack starts afresh: all frames its first observation.
            assert np.array_equal(o[i][:plain], o[i][k - plain :])
            checked += 1
        for i in np.flatnonzero(~(te | tr)):
            assert np.array_equal(o[i][: k - plain], prev[i][plain:]), "the stack did not shift"
        if checked >= n:
            break
    assert checked > 0, "no episode ended"
    env.close()
    print(f"obs_stack_3: ok ({checked} episode ends)")


def check_config_errors() -> None:
    for kwargs, needle in (
        ({"config": "/nonexistent/x.toml"}, "/nonexistent/x.toml"),
        ({"task": "fly"}, "task"),
        ({"num_envs": 0}, "num_envs"),
    ):
        try:
            gym.make_vec("uav_policy/Hover-v0", **{"num_envs": 2, **kwargs})
        except ValueError as e:
            assert needle in str(e), f"{kwargs}: {e}"
        else:
            raise AssertionError(f"{kwargs} was accepted")
    print("config_errors: ok")


def main() -> int:
    check_single("uav_policy/Hover-v0")
    check_single("uav_policy/Gates-v0")
    check_vector("uav_policy/Hover-v0", 8)
    check_vector("uav_policy/Gates-v0", 4)
    check_stack()
    check_config_errors()
    return 0


if __name__ == "__main__":
    sys.exit(main())
