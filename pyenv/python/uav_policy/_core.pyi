"""Type stubs of the compiled module ``uav_policy._core`` (Rust, PyO3; pyenv/src)."""

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__version__: str
EPISODE_COLUMNS: list[str]
"""The columns of ``Env.step``'s ``episodes`` rows: return, length, time_s, gates, success,
crash, timeout, final_error_m (flags as 0 or 1)."""

def default_config(name: str) -> str:
    """The TOML text of a built-in configuration: ``"hover"`` or ``"paper"``."""

def export_onnx(
    path: str,
    weights: Sequence[np.ndarray[Any, np.dtype[np.float32]]],
    biases: Sequence[np.ndarray[Any, np.dtype[np.float32]]],
    config_toml: str,
    obs_mean: Sequence[float] | None = None,
    obs_var: Sequence[float] | None = None,
    metadata: Mapping[str, str] | None = None,
    origin: str = "config",
) -> None:
    """Write a tanh-MLP policy (``weights[l]`` ``[in, out]``, ``biases[l]`` ``[out]``) as ONNX
    with the contract's metadata for ``config_toml``'s vehicle and control rate."""

class Env:
    """``train``'s vectorised environment; steps into caller-owned numpy buffers."""

    def __init__(
        self,
        config_toml: str,
        num_envs: int,
        seed: int = 0,
        mode: str = "train",
        origin: str = "config",
    ) -> None: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def obs_dim(self) -> int:
        """Width of one observation row (read it at run time)."""
    @property
    def obs_bound(self) -> float:
        """Every observation component lies in [-obs_bound, obs_bound]."""
    @property
    def critic_dim(self) -> int: ...
    @property
    def act_dim(self) -> int: ...
    @property
    def dt_s(self) -> float: ...
    @property
    def hover_action(self) -> float: ...
    @property
    def config_name(self) -> str: ...
    @property
    def config_n_agents(self) -> int: ...
    @property
    def task(self) -> str: ...
    @property
    def episode_steps(self) -> int | None: ...
    @property
    def obs_layout(self) -> str: ...
    def reseed(self, seed: int, mode: str | None = None) -> None:
        """Make the agents anew from ``seed`` (``train``'s environment with that seed)."""
    def reset_all(self) -> None:
        """Restart every agent, continuing the random streams."""
    def observe(self, obs: np.ndarray[Any, np.dtype[np.float32]]) -> None:
        """Copy the current observations into ``obs`` (``num_envs * obs_dim`` float32)."""
    def critic_observe(self, out: np.ndarray[Any, np.dtype[np.float32]]) -> None: ...
    def step(
        self,
        actions: np.ndarray[Any, np.dtype[np.float32]],
        obs: np.ndarray[Any, np.dtype[np.float32]],
        reward: np.ndarray[Any, np.dtype[np.float32]],
        terminated: np.ndarray[Any, np.dtype[np.uint8]],
        truncated: np.ndarray[Any, np.dtype[np.uint8]],
        final_obs: np.ndarray[Any, np.dtype[np.float32]] | None = None,
        episodes: np.ndarray[Any, np.dtype[np.float64]] | None = None,
    ) -> int:
        """Step every agent (GIL released), writing into the arrays (the flags as 0/1 bytes: a
        bool array's ``.view(np.uint8)``); returns how many episodes ended."""
    def take_episodes(self) -> dict[str, list[Any]]:
        """Records of the episodes ended since the last call (lists keyed by field)."""

class RolloutWorker:
    """A batch of environments and a copy of the actor-critic (a Ray actor holds one)."""

    def __init__(self, config_toml: str, num_envs: int, seed: int, origin: str = "config") -> None: ...
    @property
    def num_envs(self) -> int: ...
    def rollout(self, weights: bytes) -> bytes:
        """One rollout with the broadcast weights; the bytes ``Learner.learn`` takes."""

class Learner:
    """The actor-critic, its optimiser and the record; runs ``train learn``'s PPO update."""

    def __init__(self, config_toml: str, num_envs: int, seed: int, origin: str = "config") -> None: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def n_steps(self) -> int: ...
    @property
    def env_steps(self) -> int: ...
    @property
    def updates(self) -> int: ...
    @property
    def config_name(self) -> str: ...
    def weights(self) -> bytes: ...
    def learn(
        self, parts: Sequence[bytes], progress: float, wall_s: float, rollout_s: float
    ) -> dict[str, float]:
        """One PPO update on the workers' rollouts; returns the record row."""
    def save(self, out: str) -> dict[str, Any]:
        """Write the ONNX policy, the CSV, Figures 9-11 and the checkpoint beside ``out``."""
