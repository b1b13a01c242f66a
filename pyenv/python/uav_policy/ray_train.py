"""Our PPO with its rollouts on Ray: ``python -m uav_policy.ray_train``.

Rollout actors (Ray actors) each hold a batch of environments and a copy of the actor-critic
(:class:`uav_policy._core.RolloutWorker`, Rust); the learner (:class:`uav_policy._core.Learner`,
in this driver process) runs ``train learn``'s PPO update on all their rollouts and broadcasts
the new weights (one ``ray.put`` per iteration). The outputs are ``train learn``'s: the ONNX
policy with the contract's metadata, the CSV record and Figures 9-11 beside it, and the
checkpoint ``<out>.ckpt.json`` (``train learn --resume`` continues it).

Without ``--address`` a local Ray cluster is started for the run and shut down at its end;
with ``--address HOST:PORT`` (or ``auto``) the run joins a cluster made with ``ray start``
(README: "Training on a Ray cluster").

The last lines printed are ``name: value`` figures, as ``train learn`` prints them.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from typing import Any

from . import CoreEnv, Learner, RolloutWorker, config_text


class RolloutActor:
    """The body of a Ray rollout actor: a :class:`RolloutWorker` of ``num_envs`` agents."""

    def __init__(self, config_toml: str, num_envs: int, seed: int, origin: str) -> None:
        self._worker = RolloutWorker(config_toml, num_envs, seed, origin)

    def rollout(self, weights: bytes) -> bytes:
        """One rollout with the broadcast weights."""
        return self._worker.rollout(weights)

    def ping(self) -> int:
        """The worker's agents (to wait until the actor is up)."""
        return self._worker.num_envs


def split(total: int, parts: int) -> list[int]:
    """``total`` agents over ``parts`` actors, as evenly as possible, larger shares first."""
    base, extra = divmod(total, parts)
    return [base + (1 if k < extra else 0) for k in range(parts)]


def recent(rows: list[dict[str, float]], k: int, key: str) -> float:
    """Mean of the last ``k`` rows' ``key`` over rows that had episodes (``train learn``'s
    ``train_success_rate`` and ``train_mean_return``)."""
    xs = [r[key] for r in reversed(rows) if r["episodes"] > 0][:k]
    return sum(xs) / len(xs) if xs else math.nan


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m uav_policy.ray_train", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="training configuration (TOML), as `train learn --config`")
    p.add_argument("--out", required=True, help="output model, e.g. out/hover_ray.onnx")
    p.add_argument("--actors", type=int, default=2, help="rollout actors (default 2)")
    p.add_argument(
        "--envs",
        type=int,
        default=None,
        help="agents in all, split over the actors (default: the config's n_agents, as `train learn`)",
    )
    p.add_argument("--steps", type=int, default=None, help="stop after this many environment steps")
    p.add_argument("--time-budget-s", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--seed", type=int, default=1, help="seed (learner as `train learn --seed`; actor k: seed + k)")
    p.add_argument("--address", default=None, help="a Ray cluster to join (HOST:PORT or auto); default: start a local one")
    p.add_argument("--cpus-per-actor", type=float, default=1.0, help="Ray CPUs each actor reserves (default 1)")
    p.add_argument("--ray-temp-dir", default=None, help="local cluster: its session folder root (absolute)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    a = p.parse_args(argv)
    if a.actors < 1 or a.actors > 1024:
        p.error(f"--actors: {a.actors}, expected 1 to 1024")
    if a.steps is None and a.time_budget_s is None:
        p.error("give a budget: --time-budget-s S and/or --steps N")
    if a.steps is not None and a.steps < 1:
        p.error(f"--steps: {a.steps}, expected at least 1")
    if a.time_budget_s is not None and not (math.isfinite(a.time_budget_s) and 0 < a.time_budget_s <= 1e7):
        p.error(f"--time-budget-s: {a.time_budget_s}, expected a positive number of seconds, at most 1e7")
    if a.envs is not None and a.envs < a.actors:
        p.error(f"--envs: {a.envs}, expected at least one agent per actor ({a.actors})")
    if not (math.isfinite(a.cpus_per_actor) and a.cpus_per_actor > 0):
        p.error(f"--cpus-per-actor: {a.cpus_per_actor}, expected a positive number")
    if a.ray_temp_dir is not None and not os.path.isabs(a.ray_temp_dir):
        p.error(f"--ray-temp-dir: {a.ray_temp_dir!r}, expected an absolute path")
    return a


def progress_of(a: argparse.Namespace, wall_s: float, steps: int) -> float:
    """The budget spent, as `train learn`'s loop computes it (the larger of time and steps)."""
    ps = [] if a.time_budget_s is None else [wall_s / a.time_budget_s]
    if a.steps is not None:
        ps.append(steps / a.steps)
    return max(ps)


def run(a: argparse.Namespace) -> dict[str, Any]:
    # No telemetry leaves the machine, and the run stays on loopback.
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    text, origin = config_text(a.config)
    total = a.envs if a.envs is not None else CoreEnv(text, 1, 0, "train", origin).config_n_agents
    if total < a.actors:
        raise SystemExit(f"ray_train: {total} agents cannot be split over {a.actors} actors")
    shares = split(total, a.actors)
    learner = Learner(text, total, a.seed, origin)
    started_here = a.address is None
    if started_here:
        init: dict[str, Any] = dict(
            num_cpus=max(2, math.ceil(a.actors * a.cpus_per_actor)),
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            object_store_memory=256 * 1024 * 1024,
            log_to_driver=True,
        )
        if a.ray_temp_dir is not None:
            init["_temp_dir"] = a.ray_temp_dir
        ray.init(**init)
    else:
        ray.init(address=a.address, log_to_driver=True)
    try:
        remote = ray.remote(num_cpus=a.cpus_per_actor)(RolloutActor)
        actors = [remote.remote(text, n, a.seed + k, origin) for k, n in enumerate(shares)]
        # Up and holding their agents before the clock starts (start-up is not training).
        ray.get([x.ping.remote() for x in actors])
        start = time.perf_counter()
        last_line = start
        row: dict[str, float] = {}
        rows: list[dict[str, float]] = []
        while True:
            wall = time.perf_counter() - start
            if progress_of(a, wall, learner.env_steps) >= 1.0:
                break
            progress = progress_of(a, wall, learner.env_steps)
            weights = ray.put(learner.weights())
            t0 = time.perf_counter()
            parts = ray.get([x.rollout.remote(weights) for x in actors])
            rollout_s = time.perf_counter() - t0
            row = learner.learn(parts, progress, wall, rollout_s)
            rows.append(row)
            now = time.perf_counter()
            if not a.quiet and now - last_line >= 10.0:
                last_line = now
                print(
                    f"ray_train: {now - start:.0f} s, {learner.env_steps} steps, "
                    f"{learner.env_steps / (now - start):.0f} steps/s, reward {row['mean_return']:.3f}, "
                    f"success {row['success_rate']:.2f}",
                    file=sys.stderr,
                    flush=True,
                )
        wall = time.perf_counter() - start
        for x in actors:
            ray.kill(x)
    finally:
        ray.shutdown()
    paths = learner.save(a.out)
    return {"paths": paths, "wall_s": wall, "env_steps": learner.env_steps, "updates": learner.updates, "rows": rows, "shares": shares}


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    try:
        r = run(a)
    except ValueError as e:
        print(f"ray_train: error: {e}", file=sys.stderr)
        return 1
    p = r["paths"]
    print(f"policy: {p['policy']}")
    print(f"record: {p['record']}")
    print(f"checkpoint: {p['checkpoint']}")
    if "figures_error" in p:
        print(f"ray_train: warning: plots not written: {p['figures_error']}", file=sys.stderr)
    print(f"actors: {a.actors}")
    print(f"envs_per_actor: {','.join(str(s) for s in r['shares'])}")
    print(f"env_steps: {r['env_steps']}")
    print(f"updates: {r['updates']}")
    print(f"wall_s: {r['wall_s']:.1f} s")
    print(f"env_steps_per_s: {r['env_steps'] / max(r['wall_s'], 1e-9):.0f}")
    print(f"train_success_rate: {recent(r['rows'], 5, 'success_rate'):.4f}")
    print(f"train_mean_return: {recent(r['rows'], 5, 'mean_return'):.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
