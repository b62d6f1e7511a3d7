"""SB3 models of this project: building, loading, and acting with them on any env view.

A model is an SB3 ``PPO`` whose policy is either *shared* (one follower's
observation ``(D,)`` to its action ``(2,)``, applied to every follower:
parameter sharing) or *central* (all followers' observations ``(N D,)`` to all
actions ``(2 N,)``). Behaviour cloning and DAgger train the same ``PPO``
object's policy, so every model here is saved by ``PPO.save`` and opened by
``PPO.load``, and PPO can fine-tune any of them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env.core.config import CascadeFormationConfig

__all__ = ["HYPERPARAMETERS", "hyperparameters", "make_vec_env", "make_model", "load_model", "save_model",
           "atomic_checkpoint_callback", "ModelPolicy", "VIEWS"]

HYPERPARAMETERS = Path(__file__).with_name("hyperparameters.json")
VIEWS = ("shared", "central")


def hyperparameters(algo: str) -> dict[str, Any]:
    """Defaults of ``algo`` (``ppo``, ``bc``, ``dagger``) from ``training/hyperparameters.json``."""
    table = json.loads(HYPERPARAMETERS.read_text())
    if algo not in table:
        raise ValueError(f"no hyperparameters for {algo!r}; known: {sorted(table)}")
    return dict(table[algo])


def make_vec_env(config: CascadeFormationConfig, view: str, n_fleets: int, stagger_first_episodes: bool = False,
                 **view_kwargs: Any):
    """The batched SB3 view: ``FollowerVecEnv`` (shared) or ``FormationVecEnv`` (central).

    ``view_kwargs`` go to the view (``start_pool``, ``start_pool_fraction``).
    """
    from cascade_env.sb3 import FollowerVecEnv, FormationVecEnv

    if view not in VIEWS:
        raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
    return (FollowerVecEnv if view == "shared" else FormationVecEnv)(
        n_fleets, config, stagger_first_episodes=stagger_first_episodes, **view_kwargs)


def make_model(venv, seed: int, net_arch: list[int], log_std_init: float = -1.0, tensorboard_log: str | None = None,
               **ppo_kwargs: Any):
    """A fresh SB3 ``PPO`` on ``venv`` with an MLP of ``net_arch`` for policy and value."""
    from stable_baselines3 import PPO

    policy_kwargs = dict(net_arch=dict(pi=list(net_arch), vf=list(net_arch)), log_std_init=log_std_init)
    return PPO("MlpPolicy", venv, seed=seed, device="cpu", policy_kwargs=policy_kwargs,
               tensorboard_log=tensorboard_log, verbose=0, **ppo_kwargs)


def load_model(path: str | Path, venv=None, **overrides: Any):
    """``PPO.load`` of a saved model (``.zip`` optional), on the CPU; ``overrides`` replace saved PPO settings."""
    from stable_baselines3 import PPO

    path = Path(path)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.exists():
        raise ValueError(f"no saved model at {str(path)!r}")
    return PPO.load(path, env=venv, device="cpu", **overrides)


def save_model(model, path: str | Path) -> Path:
    """``model.save(path)`` to a temporary beside ``path``, renamed onto it: a crash mid-save leaves the old model.

    As SB3's ``save``, a path without a suffix gets ``.zip``. Returns the path written.
    """
    from cascade_env.io import atomic_path

    path = Path(path)
    if path.suffix == "":
        path = Path(f"{path}.zip")
    with atomic_path(path) as tmp:
        model.save(tmp)
    return path


def atomic_checkpoint_callback(save_freq: int, save_path: str | Path, name_prefix: str):
    """SB3's ``CheckpointCallback``, each model checkpoint saved through :func:`save_model` (atomically).

    Only the model is saved (PPO has no replay buffer; no ``VecNormalize`` here).
    """
    from stable_baselines3.common.callbacks import CheckpointCallback

    class AtomicCheckpointCallback(CheckpointCallback):
        def _on_step(self) -> bool:
            if self.n_calls % self.save_freq == 0:
                save_model(self.model, self._checkpoint_path(extension="zip"))
            return True

    return AtomicCheckpointCallback(save_freq=save_freq, save_path=str(save_path), name_prefix=name_prefix)


class ModelPolicy:
    """A saved or live model acting on the centralized gym env (``(N D,)`` observations).

    A shared model is applied to each follower's slice of the observation; a
    central model to the whole of it.
    """

    def __init__(self, model, config: CascadeFormationConfig, obs_dim: int) -> None:
        self.model = model
        n = config.n_followers
        shape = model.observation_space.shape
        if shape == (obs_dim,):
            self.view = "shared"
        elif shape == (n * obs_dim,):
            self.view = "central"
        else:
            raise ValueError(f"model observations of shape {shape} fit neither one follower ({obs_dim},) nor the "
                             f"fleet ({n * obs_dim},) of this config: train and evaluate with the same config")
        self.n, self.obs_dim = n, obs_dim

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32)
        if self.view == "shared":
            action, _ = self.model.predict(obs.reshape(-1, self.obs_dim), deterministic=True)
            return action.reshape(obs.shape[:-1] + (2 * self.n,))
        action, _ = self.model.predict(obs, deterministic=True)
        return action
