"""Behaviour cloning against the cascade expert, and the supervised fit DAgger shares.

The ``imitation`` package pins gymnasium 0.29 and cannot be installed beside
this stack, so behaviour cloning and DAgger (:mod:`training.dagger`) are
written here on ``stable_baselines3``'s ``ActorCriticPolicy``: the learner *is*
a ``PPO`` model, trained by maximum likelihood of the expert's actions
(:func:`bc_fit`), saved with ``PPO.save``; ``PPO.load`` opens it and PPO can
fine-tune it. Here too what both learners share: the model they start from
(:func:`_new_model`), the samples' weights near contact (:func:`_sample_weights`),
the check that the observations let a policy match the expert
(:func:`_check_imitable`) and the validation of an iterate (:func:`_validate`).
BC's data is the expert's episodes, collected live
(:func:`~training.demonstrations.collect_expert`) or read from a Minari dataset
(:func:`~training.datasets.load_dataset_samples`).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.task import observation_layout

from .datasets import dataset_root, load_dataset_samples
from .demonstrations import collect_expert, near_contact
from .precision import training_precision
from .records import attach_training_record, check_model_config, config_to_dict, training_record
from .registry import model_record
from .sb3_models import load_model, make_model, make_vec_env, save_run
from .settings import BCSettings
from .tasks import TaskSet, configs_for, split_count

__all__ = ["bc_fit", "train_bc"]


def _validate(model, config: CascadeFormationConfig, tasks: TaskSet | None, episodes: int, seed: int) -> dict:
    """The validation summary of an iterate: ``config``'s episodes, or over the task set's cells."""
    from .evaluation import evaluate_batched

    if tasks is None:
        return evaluate_batched(config, model, episodes, seed=seed)["summary"]
    from .task_evaluation import validation_summary

    return validation_summary(model, tasks, config, episodes, seed)


def _sample_weights(config: CascadeFormationConfig, obs: np.ndarray, near_contact_weight: float) -> np.ndarray | None:
    """Sample weights: ``near_contact_weight`` where :func:`~training.demonstrations.near_contact`, else 1.

    ``None`` (all ones) when the weight is 1, without neighbours, or for the
    central view (one row per fleet, no per-follower weight).
    """
    if near_contact_weight == 1.0 or obs.shape[-1] != len(observation_layout(config)):
        return None
    near = near_contact(config, obs)
    return None if near is None else np.where(near, near_contact_weight, 1.0)


def bc_fit(model, obs: np.ndarray, act: np.ndarray, epochs: int, batch_size: int, learning_rate: float,
           seed: int = 0, on_epoch: Callable[[int, float], None] | None = None,
           weights: np.ndarray | None = None, final_lr_fraction: float = 1.0,
           precision: str = "float32") -> list[float]:
    """Fit ``model.policy`` to ``(obs, act)`` by maximum likelihood; returns the mean loss of each epoch.

    ``weights`` (one per sample, > 0) weight each sample's log-likelihood.
    ``final_lr_fraction`` < 1 anneals the learning rate along a cosine from
    ``learning_rate`` to ``final_lr_fraction * learning_rate`` over the fit: at
    a constant rate Adam leaves the weights jittering by about the rate, which
    moves the actions by a few hundredths, centimetres at the formation.
    ``precision`` (:data:`~training.precision.PRECISIONS`) is the arithmetic of
    the policy's body during the fit (:func:`~training.precision.training_precision`).
    """
    import torch

    policy = model.policy
    policy.set_training_mode(True)
    optimizer = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    rng = np.random.default_rng(seed)
    obs_t = torch.as_tensor(obs, dtype=torch.float32)
    act_t = torch.as_tensor(act, dtype=torch.float32)
    w_t = None if weights is None else torch.as_tensor(weights, dtype=torch.float32)
    if not 0.0 < final_lr_fraction <= 1.0:
        raise ValueError(f"final_lr_fraction must be > 0 and <= 1, got {final_lr_fraction!r}")
    steps_per_epoch = -(-len(obs) // batch_size)
    total_steps = max(epochs * steps_per_epoch - 1, 1)
    losses = []
    with training_precision(policy, precision):
        for epoch in range(epochs):
            losses.append(_fit_epoch(policy, optimizer, obs_t, act_t, w_t, rng, epoch, batch_size, learning_rate,
                                     final_lr_fraction, steps_per_epoch, total_steps))
            if on_epoch is not None:
                on_epoch(epoch, losses[-1])
    policy.set_training_mode(False)
    return losses


def _fit_epoch(policy, optimizer, obs_t, act_t, w_t, rng: np.random.Generator, epoch: int, batch_size: int,
               learning_rate: float, final_lr_fraction: float, steps_per_epoch: int, total_steps: int) -> float:
    """One epoch of :func:`bc_fit`'s minibatches, in a random order, on its cosine schedule; its mean loss."""
    import torch

    perm = torch.as_tensor(rng.permutation(len(obs_t)))
    total, count = 0.0, 0
    for step, start in enumerate(range(0, len(obs_t), batch_size)):
        progress = (epoch * steps_per_epoch + step) / total_steps
        lr = learning_rate * (final_lr_fraction + (1 - final_lr_fraction) * 0.5 * (1 + np.cos(np.pi * progress)))
        for group in optimizer.param_groups:
            group["lr"] = lr
        idx = perm[start:start + batch_size]
        dist = policy.get_distribution(obs_t[idx])
        log_prob = dist.log_prob(act_t[idx])
        loss = -log_prob.mean() if w_t is None else -(w_t[idx] * log_prob).sum() / w_t[idx].sum()
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        optimizer.step()
        total += loss.item() * len(idx)
        count += len(idx)
    return total / count


def _check_imitable(config: CascadeFormationConfig) -> None:
    """Warn where ``config`` hides the expert's plan: no policy of such observations can match the expert."""
    if not config.observe_plan:
        warnings.warn("the cascade expert acts on its plan (P.O.P's, platoon roles), which these observations "
                      "leave out, so no policy of them can match it: pass observe_plan=True (--observe-plan)",
                      stacklevel=3)


def _new_model(config, view, seed, net_arch, init: str | None, encoder: str = "mlp", encoder_width: int = 64):
    """The learner: the model ``init`` names (its record checked against ``config``), else a new one."""
    venv = make_vec_env(config, view, 1)
    if init is not None:
        found = model_record(init)
        if found is not None:
            check_model_config(found[0], config, f"the model to start from ({found[1]})")
        return load_model(init, venv)
    return make_model(venv, seed, list(net_arch), encoder=encoder, encoder_width=encoder_width, config=config)


def train_bc(config: CascadeFormationConfig | None, out: str | Path, episodes: int | None = None, seed: int = 0,
             init: str | None = None, eval_episodes: int = 50, settings: BCSettings | None = None,
             dataset: str | None = None, root: str | Path | None = None, tasks: TaskSet | None = None,
             **overrides: Any) -> dict:
    """Behaviour cloning on expert episodes; saves ``out/model.zip``, ``out/curve.csv`` and ``out/training.json``.

    The episodes are collected live (:func:`~training.demonstrations.collect_expert`: ``episodes`` fleets
    seeded ``seed + i``, DART noise ``action_noise_std``), or read from the Minari
    dataset ``dataset`` (under ``root``, see :func:`~training.datasets.dataset_root`) that
    :func:`~training.datasets.write_expert_dataset` wrote: then ``config`` is the dataset's
    (``None`` takes it; another is refused, naming the fields that differ) and the
    settings' ``episodes`` and ``action_noise_std`` say what the dataset holds. The
    same episodes give the same samples in the same order either way, so the same
    model. ``settings`` (default: ``hyperparameters.json``'s) with ``overrides``,
    any field of :class:`~training.settings.BCSettings`; an unknown name or a value
    out of range raises ``ValueError`` naming it.

    ``tasks`` (a :class:`~training.tasks.TaskSet`) trains one policy on all its
    cells, ``config`` their base: the settings' ``episodes`` (and
    ``eval_episodes``) are spread over the cells (:func:`~training.demonstrations.collect_expert`), and
    the record holds the set. Not with a dataset (one config's episodes).
    """
    hp = (settings or BCSettings.defaults()).replace(**overrides)
    if dataset is not None and tasks is not None:
        raise ValueError(f"dataset={dataset!r} and tasks={tasks.name!r}: a dataset holds one config's episodes; "
                         "give one of them")
    if dataset is not None:
        if episodes is not None:
            raise ValueError(f"episodes={episodes!r} and dataset={dataset!r}: the dataset holds its own episodes; "
                             "give one of them")
        obs, act, data_config, meta = load_dataset_samples(dataset, hp.view, root)
        if config is not None and config != data_config:
            raise ValueError(f"dataset {dataset!r} was recorded with another config: "
                             f"{_config_difference(data_config, config)}; train on the dataset's (config=None)")
        config = data_config
        hp = hp.replace(episodes=int(meta["episodes"]), action_noise_std=float(meta.get("action_noise_std", 0.0)))
        data = {"dataset": dataset, "root": str(dataset_root(root)), "policy": meta.get("policy"),
                "seed": meta.get("seed")}
    else:
        if config is None:
            raise ValueError("config is needed to collect live expert episodes (or give a dataset)")
        hp = hp if episodes is None else hp.replace(episodes=episodes)
        data = {"seed": seed}
    _check_imitable(config)
    configs = [config] if tasks is None else configs_for(tasks, config, hp.view)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if dataset is None:
        obs, act = collect_expert(config, hp.view, hp.episodes, seed, action_noise_std=hp.action_noise_std,
                                  tasks=tasks)
    model = _new_model(configs[0], hp.view, seed, hp.net_arch, init, hp.encoder, hp.encoder_width)
    curve = []
    bc_fit(model, obs, act, hp.epochs, hp.batch_size, hp.learning_rate, seed,
           weights=_sample_weights(config, obs, hp.near_contact_weight),
           final_lr_fraction=hp.final_lr_fraction, precision=hp.train_precision,
           on_epoch=lambda e, loss: curve.append({"epoch": e + 1, "nll": loss,
                                                  "wall_s": time.perf_counter() - t0}))
    record = training_record("bc", config, hp, tasks=tasks, seed=seed, init=None if init is None else str(init),
                             data=data)
    attach_training_record(model, record)
    save_run(out, model, record, curve)  # the model, its record and its curve: whole or not at all
    episodes_run = hp.episodes if tasks is None else sum(split_count(hp.episodes, len(tasks)))
    result = {"samples": len(obs), "episodes": episodes_run, "train_wall_s": time.perf_counter() - t0,
              "model": str(out / "model.zip"), "curve": curve}
    if dataset is not None:
        result["dataset"] = dataset
    if tasks is not None:
        result["tasks"] = tasks.name
    if eval_episodes:
        result["evaluation"] = _validate(model, config, tasks, eval_episodes, 10_000 + seed)
    return result


def _config_difference(a: CascadeFormationConfig, b: CascadeFormationConfig) -> str:
    """The fields where ``a`` (there) and ``b`` (here) differ, for a message."""
    left, right = config_to_dict(a), config_to_dict(b)
    return ", ".join(f"{k}={left[k]!r} there, {right[k]!r} here" for k in left if left[k] != right[k])
