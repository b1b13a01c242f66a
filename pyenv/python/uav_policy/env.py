"""The Gymnasium classes over :class:`uav_policy._core.Env`.

:class:`UavVectorEnv` is a :class:`gymnasium.vector.VectorEnv` (``gymnasium.make_vec``);
:class:`UavEnv` one agent as a :class:`gymnasium.Env` (``gymnasium.make``, and what
``gymnasium.utils.env_checker.check_env`` checks).

Autoreset: the environment restarts an ended episode within the step that ended it, as
``train`` does, which is Gymnasium 1.x's ``AutoresetMode.SAME_STEP``: the step returns the new
episode's first observation, and ``infos["final_obs"]`` (an object array, ``None`` where no
episode ended, with the mask ``infos["_final_obs"]``) and ``infos["final_info"]`` hold the
ended episode's last observation and its record.

Buffers: the observation, reward and flag arrays are allocated once and written by Rust in
place (GIL released). With ``copy=True`` (the default, as Gymnasium's own vector
environments) ``step`` and ``reset`` return copies of them; ``copy=False`` returns the buffers
themselves, which the next call overwrites.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _core, config_text

RESET_OPTIONS = ("mode",)
"""Keys ``reset(options=...)`` takes: ``"mode"``: ``"train"`` (restarts as in training) or
``"eval"`` (as ``train eval``), which applies from this reset on."""


def _spaces(core: _core.Env) -> tuple[spaces.Box, spaces.Box]:
    # Width and bound read from the environment (the contract's to change, issue 17): every
    # component is clamped by the contract, the bound is the largest of its clamps.
    b = np.float32(core.obs_bound)
    obs = spaces.Box(-b, b, shape=(core.obs_dim,), dtype=np.float32)
    act = spaces.Box(-1.0, 1.0, shape=(core.act_dim,), dtype=np.float32)
    return obs, act


def _options_mode(options: dict[str, Any] | None) -> str | None:
    if not options:
        return None
    unknown = sorted(set(options) - set(RESET_OPTIONS))
    if unknown:
        raise ValueError(f"reset options: unknown keys {unknown}, expected some of {list(RESET_OPTIONS)}")
    mode = options.get("mode")
    if mode is not None and mode not in ("train", "eval"):
        raise ValueError(f"reset options: mode {mode!r}, expected 'train' or 'eval'")
    return mode


def _seed(seed: int | list[int | None] | None) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, (list, tuple)):
        if all(s is None for s in seed):
            return None
        raise ValueError(
            "seed: one int for all agents (each agent's stream is seeded from it, as in `train`), "
            f"not a list ({seed!r})"
        )
    s = int(seed)
    if s < 0 or s >= 2**64:
        raise ValueError(f"seed: {s}, expected 0 <= seed < 2**64")
    return s


class UavVectorEnv(VectorEnv):  # type: ignore[misc]
    """``num_envs`` agents of ``train``'s vectorised environment.

    Args:
        num_envs: agents.
        config: a ``train`` TOML file; ``None``: the package's default for ``task``.
        task: ``"hover"`` (default config ``training/configs/hover.toml``) or ``"gates"``
            (``training/configs/paper.toml``).
        mode: ``"train"`` or ``"eval"`` resets (see :data:`RESET_OPTIONS`).
        copy: return copies of the buffers (default) or the buffers themselves.
        max_episode_steps: accepted for ``gymnasium.make_vec``; episodes end inside the
            environment (``episode_s`` for hover, tau_max per gate for gates), so it must be
            ``None``.
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        config: str | os.PathLike[str] | None = None,
        task: str = "hover",
        mode: str = "train",
        copy: bool = True,
        max_episode_steps: int | None = None,
    ) -> None:
        if max_episode_steps is not None:
            raise ValueError("max_episode_steps: episodes end inside the environment; expected None")
        text, origin = config_text(config, task)
        self._core = _core.Env(text, int(num_envs), 0, mode, origin)
        self._mode = mode
        self._seeded = False
        self.num_envs = self._core.num_envs
        self.single_observation_space, self.single_action_space = _spaces(self._core)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.copy = copy
        n, d = self.num_envs, self._core.obs_dim
        self._obs = np.zeros((n, d), dtype=np.float32)
        self._final = np.zeros((n, d), dtype=np.float32)
        self._rew = np.zeros(n, dtype=np.float32)
        self._term = np.zeros(n, dtype=np.bool_)
        self._trunc = np.zeros(n, dtype=np.bool_)
        # The same memory as bytes, what the Rust side writes (0 or 1).
        self._term_u8 = self._term.view(np.uint8)
        self._trunc_u8 = self._trunc.view(np.uint8)
        # Ended episodes' records, one row per agent (_core.EPISODE_COLUMNS), written by Rust.
        self._episodes = np.zeros((n, len(_core.EPISODE_COLUMNS)), dtype=np.float64)
        self._act_shape = (n, self._core.act_dim)

    @property
    def core(self) -> _core.Env:
        """The Rust environment underneath."""
        return self._core

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Restart every agent. ``seed``: make the agents anew from it (``train``'s environment
        with ``--seed`` = seed); ``None``: continue the random streams (the first reset draws a
        seed from Gymnasium's generator)."""
        s = _seed(seed)
        super().reset(seed=s)
        mode = _options_mode(options)
        if mode is not None:
            self._mode = mode
        if s is None and (not self._seeded or mode is not None):
            s = int(self.np_random.integers(0, 2**63))
        if s is not None:
            self._core.reseed(s, self._mode)
            self._seeded = True
        else:
            self._core.reset_all()
        self._core.observe(self._obs)
        return (self._obs.copy() if self.copy else self._obs), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control period of every agent; ``actions`` ``[num_envs, 4]`` in [-1, 1]."""
        if not self._seeded:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        a = np.ascontiguousarray(actions, dtype=np.float32)
        if a.shape != self._act_shape:
            raise ValueError(f"actions: shape {a.shape}, expected {self._act_shape}")
        ended = self._core.step(
            a, self._obs, self._rew, self._term_u8, self._trunc_u8, self._final, self._episodes
        )
        infos: dict[str, Any] = {}
        if ended:
            infos = self._final_infos()
        if self.copy:
            return self._obs.copy(), self._rew.copy(), self._term.copy(), self._trunc.copy(), infos
        return self._obs, self._rew, self._term, self._trunc, infos

    def _final_infos(self) -> dict[str, Any]:
        done = self._term | self._trunc
        n = self.num_envs
        final_obs = np.full(n, None, dtype=object)
        rows = self._final[done]  # one copy of the ended rows
        for k, i in enumerate(np.flatnonzero(done)):
            final_obs[i] = rows[k]
        e = self._episodes
        # One mask object for every key (Gymnasium's masks are read, not written).
        info: dict[str, Any] = {
            "return": e[:, 0].copy(),
            "length": e[:, 1].astype(np.int64),
            "time_s": e[:, 2].copy(),
            "gates": e[:, 3].astype(np.int64),
            "success": e[:, 4] > 0.0,
            "crash": e[:, 5] > 0.0,
            "timeout": e[:, 6] > 0.0,
            "final_error_m": e[:, 7].copy(),
        }
        for key in _core.EPISODE_COLUMNS:
            info["_" + key] = done
        return {"final_obs": final_obs, "_final_obs": done, "final_info": info, "_final_info": done}

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release beyond the Rust object."""


class UavEnv(gymnasium.Env):  # type: ignore[misc]
    """One agent of ``train``'s environment as a :class:`gymnasium.Env` (no autoreset: after
    ``terminated`` or ``truncated`` call ``reset``). Arguments as :class:`UavVectorEnv`."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        config: str | os.PathLike[str] | None = None,
        task: str = "hover",
        mode: str = "train",
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode: {render_mode!r}; this environment does not render")
        text, origin = config_text(config, task)
        self._core = _core.Env(text, 1, 0, mode, origin)
        self._mode = mode
        self._seeded = False
        self._ended = False
        self.observation_space, self.action_space = _spaces(self._core)
        d = self._core.obs_dim
        self._obs = np.zeros((1, d), dtype=np.float32)
        self._final = np.zeros((1, d), dtype=np.float32)
        self._rew = np.zeros(1, dtype=np.float32)
        self._term = np.zeros(1, dtype=np.bool_)
        self._trunc = np.zeros(1, dtype=np.bool_)
        self._term_u8 = self._term.view(np.uint8)
        self._trunc_u8 = self._trunc.view(np.uint8)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``seed`` as :meth:`UavVectorEnv.reset`."""
        s = _seed(seed)
        super().reset(seed=s)
        mode = _options_mode(options)
        if mode is not None:
            self._mode = mode
        if s is None and (not self._seeded or mode is not None):
            s = int(self.np_random.integers(0, 2**63))
        if s is not None:
            self._core.reseed(s, self._mode)
            self._seeded = True
        elif not self._ended:
            self._core.reset_all()
        # else: the episode ended at the last step and the agent already restarted, as in
        # training (the restart rule of the task).
        self._ended = False
        self._core.observe(self._obs)
        return self._obs[0].copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One control period; ``action`` ``[4]`` in [-1, 1]."""
        if not self._seeded or self._ended:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        a = np.ascontiguousarray(action, dtype=np.float32).reshape(1, -1)
        if a.shape != (1, self.action_space.shape[0]):
            raise ValueError(f"action: shape {np.shape(action)}, expected {self.action_space.shape}")
        ended = self._core.step(a, self._obs, self._rew, self._term_u8, self._trunc_u8, self._final)
        info: dict[str, Any] = {}
        obs = self._obs[0]
        if ended:
            self._ended = True
            obs = self._final[0]
            ep = self._core.take_episodes()
            info = {k: v[0] for k, v in ep.items() if k != "index" and v}
        return obs.copy(), float(self._rew[0]), bool(self._term[0]), bool(self._trunc[0]), info
