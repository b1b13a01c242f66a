"""uav_policy: this workspace's training environment, PPO and ONNX export from Python.

- ``gymnasium.make_vec("uav_policy/Hover-v0", num_envs=N, config=PATH)`` and
  ``"uav_policy/Gates-v0"``: the vectorised environment ``train learn`` trains on (the same
  TOML configurations; defaults: ``training/configs/hover.toml`` and
  ``training/configs/paper.toml`` as built into the package), observations in the autopilot's
  contract layout, actions in [-1, 1]^4. ``gymnasium.make`` of the same ids gives one agent as a
  ``gymnasium.Env``.
- :func:`export_onnx`: a policy trained in any framework written as ONNX with the contract's
  metadata, accepted by ``autopilot --policy`` and ``train eval``.
- ``python -m uav_policy.ray_train``: our PPO with its rollouts on Ray actors.

The compiled part is :mod:`uav_policy._core` (Rust, PyO3).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np

from . import _core
from ._core import Env as CoreEnv
from ._core import Learner, RolloutWorker

__all__ = [
    "CoreEnv",
    "Learner",
    "RolloutWorker",
    "UavEnv",
    "UavVectorEnv",
    "config_text",
    "export_onnx",
    "register_envs",
]

__version__: str = _core.__version__

DEFAULT_CONFIGS = {"hover": "hover", "gates": "paper"}
"""The configuration each task uses when none is given (names of :func:`_core.default_config`)."""


def config_text(config: str | os.PathLike[str] | None, task: str = "hover") -> tuple[str, str]:
    """The TOML text of ``config`` (a path) and a name for its errors; ``None``: the default
    configuration of ``task`` (``"hover"`` or ``"gates"``) shipped with the package."""
    if config is None:
        if task not in DEFAULT_CONFIGS:
            raise ValueError(f"task: {task!r}, expected one of {sorted(DEFAULT_CONFIGS)}")
        name = DEFAULT_CONFIGS[task]
        return _core.default_config(name), f"training/configs/{name}.toml (built in)"
    path = os.fspath(config)
    try:
        with open(path, encoding="utf-8") as f:
            return f.read(), path
    except OSError as e:
        raise ValueError(f"config: {path}: {e.strerror or e}") from e


def export_onnx(
    path: str | os.PathLike[str],
    weights: Sequence[np.ndarray[Any, Any]],
    biases: Sequence[np.ndarray[Any, Any]],
    config: str | os.PathLike[str] | None = None,
    *,
    task: str = "hover",
    obs_mean: np.ndarray[Any, Any] | Sequence[float] | None = None,
    obs_var: np.ndarray[Any, Any] | Sequence[float] | None = None,
    metadata: Mapping[str, str] | None = None,
) -> None:
    """Write a tanh-MLP policy trained in any framework as ONNX with the contract's metadata.

    Args:
        path: the model file to write (e.g. ``hover_sb3.onnx``).
        weights: per layer a ``[in, out]`` array (a ``torch.nn.Linear.weight`` is ``[out, in]``:
            pass its transpose); the first ``in`` is the environment's observation width, the
            last ``out`` the action width 4. Converted to C-contiguous float32.
        biases: per layer a ``[out]`` array.
        config: the ``train`` TOML the policy was trained on (its vehicle and control rate go
            into the metadata); ``None``: the default configuration of ``task``.
        task: ``"hover"`` or ``"gates"`` (only used when ``config`` is ``None``).
        obs_mean, obs_var: the observation statistics the network was trained with (e.g.
            ``VecNormalize.obs_rms``); the graph normalises as ``clip((obs - mean) /
            sqrt(var + 1e-8), -10, 10)``. Neither: no normalisation.
        metadata: extra string key/value pairs for the model's metadata.

    Hidden layers are followed by tanh, the output is clipped to [-1, 1]: the graph ``train
    learn`` writes, so ``autopilot --policy`` and ``train eval`` take the file.
    """
    text, origin = config_text(config, task)
    ws = [np.ascontiguousarray(w, dtype=np.float32) for w in weights]
    bs = [np.ascontiguousarray(b, dtype=np.float32) for b in biases]
    mean = None if obs_mean is None else [float(x) for x in np.asarray(obs_mean).ravel()]
    var = None if obs_var is None else [float(x) for x in np.asarray(obs_var).ravel()]
    _core.export_onnx(
        os.fspath(path),
        ws,
        bs,
        text,
        obs_mean=mean,
        obs_var=var,
        metadata=dict(metadata) if metadata is not None else None,
        origin=origin,
    )


def register_envs() -> None:
    """Register ``uav_policy/Hover-v0`` and ``uav_policy/Gates-v0`` with Gymnasium (done on
    import; calling it again is harmless)."""
    for name, task in (("Hover", "hover"), ("Gates", "gates")):
        env_id = f"uav_policy/{name}-v0"
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="uav_policy.env:UavEnv",
            vector_entry_point="uav_policy.env:UavVectorEnv",
            kwargs={"task": task},
        )


from .env import UavEnv, UavVectorEnv  # noqa: E402  (the classes need the helpers above)

register_envs()
