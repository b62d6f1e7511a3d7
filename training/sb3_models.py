"""SB3 models of this project: building them on an env view, saving them (whole runs, checkpoints), loading them.

A model is an SB3 ``PPO`` whose policy is either *shared* (one follower's
observation ``(D,)`` to its action ``(2,)``, applied to every follower:
parameter sharing) or *central* (all followers' observations ``(N D,)`` to all
actions ``(2 N,)``). Behaviour cloning and DAgger train the same ``PPO``
object's policy, so every model here is saved by ``PPO.save`` and opened by
``PPO.load``, and PPO can fine-tune any of them. Acting with one on the
centralized env: :class:`~training.model_policy.ModelPolicy`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env.core.config import CascadeFormationConfig

from .records import RECORD_NAME, model_file_problem
from .registry import model_path
from .settings import ENCODERS, VIEWS

__all__ = ["make_vec_env", "make_model", "load_model", "save_model", "save_run", "atomic_checkpoint_callback",
           "model_view"]


def make_vec_env(config: CascadeFormationConfig, view: str, n_fleets: int, stagger_first_episodes: bool = False,
                 start_pool: np.ndarray | None = None, start_pool_fraction: float = 0.0,
                 crowded_start_fraction: float = 0.0, crowded_start_area_min: float = 1.0):
    """The batched SB3 view: ``FollowerVecEnv`` (shared) or ``FormationVecEnv`` (central).

    ``stagger_first_episodes``, ``start_pool``, ``start_pool_fraction``,
    ``crowded_start_fraction`` and ``crowded_start_area_min`` add PPO's episode
    hooks (:func:`~training.episode_starts.training_episode_hooks`).
    """
    from cascade_env.sb3 import FollowerVecEnv, FormationVecEnv

    from .episode_starts import training_episode_hooks

    if view not in VIEWS:
        raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
    hooks = training_episode_hooks(stagger_first_episodes, start_pool, start_pool_fraction, crowded_start_fraction,
                                   crowded_start_area_min)
    return (FollowerVecEnv if view == "shared" else FormationVecEnv)(n_fleets, config, episode_hooks=hooks)


def make_model(venv, seed: int, net_arch: list[int], log_std_init: float = -1.0, tensorboard_log: str | None = None,
               encoder: str = "mlp", encoder_width: int = 64, config: CascadeFormationConfig | None = None,
               **ppo_kwargs: Any):
    """A fresh SB3 ``PPO`` on ``venv`` with an MLP of ``net_arch`` for policy and value.

    ``encoder`` (:data:`~training.settings.ENCODERS`) is what reads the observation first: ``"mlp"``
    the flat vector (SB3's ``MlpPolicy`` as it is), ``"attention"`` a
    :class:`~training.encoders.NeighbourAttentionExtractor` of embedding width
    ``encoder_width`` shared by policy and value, whose features the MLPs of
    ``net_arch`` then read. The attention encoder needs ``config`` (where its
    neighbour blocks are) and one follower's observations (the shared view);
    ValueError naming ``encoder`` otherwise. ``PPO.load`` rebuilds either from
    the policy's arguments saved in the model.
    """
    from stable_baselines3 import PPO

    policy_kwargs = dict(net_arch=dict(pi=list(net_arch), vf=list(net_arch)), log_std_init=log_std_init)
    if encoder not in ENCODERS:
        raise ValueError(f"encoder must be one of {list(ENCODERS)}, got {encoder!r}")
    if encoder != "mlp":
        from cascade_env.core.task import observation_layout

        from .encoders import encoder_kwargs

        if config is None:
            raise ValueError(f"encoder={encoder!r} needs the config (make_model(..., config=...)) to find the "
                             "neighbours in the observation")
        shape, one = tuple(venv.observation_space.shape), (len(observation_layout(config)),)
        if shape != one:
            raise ValueError(f"encoder={encoder!r} reads one follower's observation {one} of the config (the shared "
                             f"view); these observations are {shape} (the central view, or another config): use "
                             "encoder='mlp'")
        policy_kwargs.update(encoder_kwargs(config, encoder, encoder_width))
    return PPO("MlpPolicy", venv, seed=seed, device="cpu", policy_kwargs=policy_kwargs,
               tensorboard_log=tensorboard_log, verbose=0, **ppo_kwargs)


def load_model(path: str | Path, venv=None, **overrides: Any):
    """``PPO.load`` of a saved model (``.zip`` optional, or ``pretrained:NAME``), on the CPU.

    ``overrides`` replace saved PPO settings.
    """
    from stable_baselines3 import PPO

    path = model_path(path)
    if not path.exists():
        raise ValueError(f"no saved model at {str(path)!r}")
    problem = model_file_problem(path)
    if problem is not None:
        raise ValueError(f"{str(path)!r} is not a usable saved model: {problem}")
    try:
        return PPO.load(path, env=venv, device="cpu", **overrides)
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - what is wrong with the user's file, said with its name
        if venv is not None and "do not match" in str(exc):
            raise  # the file is fine; the env given is another one (the caller's to say)
        said = " ".join(str(exc).split())
        said = said if len(said) <= 200 else said[:200].rsplit(" ", 1)[0] + " ..."
        raise ValueError(f"{str(path)!r} is not a usable saved model: SB3 cannot load it "
                         f"({type(exc).__name__}: {said})") from exc


def save_model(model, path: str | Path) -> Path:
    """``model.save(path)`` to a temporary beside ``path``, renamed onto it: a crash mid-save leaves the old model.

    As SB3's ``save``, a path without a suffix gets ``.zip``. A training record
    attached with :func:`~training.records.attach_training_record` is saved with the model (in SB3's
    own ``data``), so a model and its config are replaced together. Returns the
    path written.
    """
    from cascade_env.io import atomic_path

    path = Path(path)
    if path.suffix == "":
        path = Path(f"{path}.zip")
    with atomic_path(path) as tmp:
        model.save(tmp)
    return path


def save_run(out: str | Path, model, record: Mapping[str, Any], curve: list[dict] | None = None,
             logs: str | Path | None = None) -> Path:
    """A run's outputs as one set, whole or not at all: ``out/training.json``, ``out/curve.csv``, ``out/model.zip``.

    Every file is written to a temporary first and then all are renamed in one
    step (:class:`cascade_env.io.AtomicSet`): an interrupt, a crash or a full
    disk before that step leaves the previous run's set as it was, never a new
    model beside an old record. ``curve`` (rows of one dict each) is the
    learning curve; without one, a ``curve.csv`` an earlier run left in ``out``
    is removed in the same step (it describes another model). The model is
    renamed last: it carries its own record (:func:`~training.records.attach_training_record`).
    ``logs``: a folder (on ``out``'s file system) whose files, SB3's ``progress.csv`` and
    TensorBoard events, join the set; an earlier run's events in ``out`` leave in the same step.
    Returns the model's path.
    """
    from cascade_env.io import atomic_files

    out = Path(out)
    with atomic_files() as files:
        files.write_json(out / RECORD_NAME, dict(record))
        if curve:
            files.write_csv(out / "curve.csv", curve)
        else:
            files.remove(out / "curve.csv")
        if logs is not None:
            for old in out.glob("events.out.tfevents*"):
                files.remove(old)
            for log in sorted(Path(logs).iterdir()):
                if log.is_file():
                    os.replace(log, files.path(out / log.name))
        model.save(files.path(out / "model.zip"))
    return out / "model.zip"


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



def model_view(model, config: CascadeFormationConfig, obs_dim: int) -> str:
    """``"shared"`` or ``"central"``: which of ``config``'s observations ``model`` takes; ValueError for neither."""
    shape = model.observation_space.shape
    if shape == (obs_dim,):
        return "shared"
    if shape == (config.n_followers * obs_dim,):
        return "central"
    raise ValueError(f"model observations of shape {shape} fit neither one follower ({obs_dim},) nor the "
                     f"fleet ({config.n_followers * obs_dim},) of this config: train and evaluate with the same config")
