"""Multi-agent PPO on Ray RLlib: one policy shared by all followers, past one machine.

RLlib (the ``distributed`` extra) samples the PettingZoo parallel env through its
``ParallelPettingZooEnv`` wrapper on ``env_runners`` processes and trains on
``learners``; every follower maps to the one module ``"shared"``. With no
address a local Ray instance is started on this machine; ``address="auto"`` (or
``ray://host:10001``) joins a running cluster (``ray start --head`` first).
Checkpoints (``Algorithm.save_to_path``) load back with :func:`load_rllib_policy`
for ``cascade-formation evaluate --policy rllib:PATH``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.io import atomic_path

__all__ = ["ENV_NAME", "MODULE_ID", "build_config", "train_rllib", "load_rllib_policy", "RLlibPolicy"]

ENV_NAME = "cascade_formation_v1"
MODULE_ID = "shared"


def _env_config(config: CascadeFormationConfig) -> dict[str, Any]:
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config) if f.init}


def _make_env(env_config: dict):
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from cascade_env.cascade_formation_v1 import parallel_env

    return ParallelPettingZooEnv(parallel_env(**dict(env_config)))


def build_config(config: CascadeFormationConfig, env_runners: int = 2, learners: int = 0, seed: int = 0,
                 train_batch_size: int = 4000, minibatch_size: int = 500, num_epochs: int = 5,
                 lr: float = 3e-4, hidden: tuple[int, ...] = (256, 256)):
    """The RLlib ``PPOConfig``: the parallel env, one shared module, sized runners and learners."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    if env_runners < 0 or learners < 0:
        raise ValueError(f"env_runners and learners must be >= 0, got {env_runners} and {learners}")
    register_env(ENV_NAME, _make_env)
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=_env_config(config))
        .env_runners(num_env_runners=env_runners, num_cpus_per_env_runner=1)
        .learners(num_learners=learners)
        .multi_agent(policies={MODULE_ID}, policy_mapping_fn=lambda agent_id, *args, **kwargs: MODULE_ID)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={MODULE_ID: RLModuleSpec()}),
                   model_config=DefaultModelConfig(fcnet_hiddens=list(hidden)))
        .training(train_batch_size_per_learner=train_batch_size, minibatch_size=minibatch_size,
                  num_epochs=num_epochs, lr=lr, gamma=0.99, lambda_=0.95)
        .debugging(seed=seed)
    )


def train_rllib(config: CascadeFormationConfig, out: str | Path, timesteps: int, env_runners: int = 2,
                learners: int = 0, address: str | None = None, seed: int = 0, **ppo: Any) -> dict:
    """Train until ``timesteps`` env steps were sampled; saves ``out/checkpoint`` and ``out/training.json``.

    ``out/training.json`` holds ``config`` and the run's settings, so that
    ``evaluate --policy rllib:out/checkpoint`` runs on the config trained on.

    Returns the env steps sampled, the wall time, env steps per second of wall time
    (sampling and learning together) and the checkpoint path.
    """
    import ray

    if not isinstance(timesteps, int) or timesteps < 1:
        raise ValueError(f"timesteps must be an integer >= 1, got {timesteps!r}")
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            # Logical CPUs: one per env runner, one for the driver's local learner.
            ray.init(num_cpus=env_runners + max(learners, 1), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    algo = build_config(config, env_runners, learners, seed, **ppo).build_algo()
    t0 = time.perf_counter()
    sampled, iterations, history = 0, 0, []
    try:
        while sampled < timesteps:
            result = algo.train()
            iterations += 1
            runners = result.get("env_runners", {})
            sampled = int(runners.get("num_env_steps_sampled_lifetime", sampled))
            history.append({"iteration": iterations, "env_steps": sampled,
                            "episode_return_mean": runners.get("episode_return_mean")})
        # Written beside the old checkpoint, then swapped in: a crash mid-save keeps the old one.
        with atomic_path(out / "checkpoint") as tmp:
            algo.save_to_path(str(tmp.resolve()))
        checkpoint = (out / "checkpoint").resolve()
        # Beside the checkpoint: evaluate --policy rllib:out/checkpoint reads the config from it.
        from .records import training_record, write_training_record

        write_training_record(out, training_record(
            "rllib", config, {"env_runners": env_runners, "learners": learners, **ppo}, seed=seed,
            timesteps=timesteps, env_steps=sampled, address=address))
    finally:
        algo.stop()
        if started_here:
            ray.shutdown()
    wall = time.perf_counter() - t0
    return {"env_steps": sampled, "iterations": iterations, "train_wall_s": wall,
            "env_steps_per_s": sampled / wall, "checkpoint": str(checkpoint), "history": history}


class RLlibPolicy:
    """An RLlib checkpoint's shared module acting on the centralized gym env's observations."""

    def __init__(self, module, n_followers: int, obs_dim: int) -> None:
        self.module, self.n, self.obs_dim = module, n_followers, obs_dim

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        import torch

        obs = torch.as_tensor(np.asarray(observation, dtype=np.float32).reshape(-1, self.obs_dim))
        with torch.no_grad():
            out = self.module.forward_inference({"obs": obs})
        dist_inputs = out["action_dist_inputs"].numpy()
        mean = dist_inputs[:, :2]  # diagonal Gaussian: means, then log-stds; act deterministically
        return np.clip(mean, -1.0, 1.0).reshape(-1)


def load_rllib_policy(path: str | Path, config: CascadeFormationConfig, obs_dim: int) -> RLlibPolicy:
    """The shared module of an RLlib checkpoint folder (as :func:`train_rllib` saves it)."""
    from ray.rllib.core.rl_module.rl_module import RLModule

    path = Path(path)
    module_dir = path / "learner_group" / "learner" / "rl_module" / MODULE_ID
    if not module_dir.exists():
        raise ValueError(f"no RLlib checkpoint with module {MODULE_ID!r} at {str(path)!r} (looked for {module_dir})")
    return RLlibPolicy(RLModule.from_checkpoint(module_dir), config.n_followers, obs_dim)
