"""DAgger against the cascade expert: the learner drives, the expert labels, the policy is refit on all the data.

DAgger and the expert's internal mode: the cascade expert is a switching
controller whose phase (turning, going to the P.O.P, following, avoiding) and
plan (platoons, P.O.P's) are not in the observation. During DAgger the expert
is asked for its action at *every* step of every learner trajectory, whoever
acts, so its phase advances from the states the learner actually visits
(phase changes depend on positions: arrival at the spot, entering the
predecessor's circle, clearance contact, leaving the spot it turns on), and it
re-plans when it sees a new episode. Each fleet is driven, for a whole
iteration, either by the expert (probability ``beta_decay ** iteration``) or by
the learner; with ``collect_through_collisions`` the data fleets do not end at
a collision, so the expert labels the way out of the learner's failures. The
refit is behaviour cloning's (:func:`~training.bc.bc_fit`), on SB3's
``ActorCriticPolicy`` of a ``PPO`` model.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.io import atomic_files

from .bc import _check_imitable, _new_model, _sample_weights, _validate, bc_fit
from .demonstrations import _batched_view, _Experts, _live_rows
from .records import RECORD_NAME, attach_training_record, training_record
from .settings import DAggerSettings
from .tasks import TaskSet, configs_for

__all__ = ["train_dagger"]


def train_dagger(config: CascadeFormationConfig, out: str | Path, iterations: int | None = None, seed: int = 0,
                 init: str | None = None, eval_episodes: int = 50, settings: DAggerSettings | None = None,
                 tasks: TaskSet | None = None, design: str = "pure", residual_scale: float = 1.0,
                 **overrides: Any) -> dict:
    """DAgger: ``iterations`` rounds of (drive with expert or learner, label with the expert, refit).

    ``settings`` (default: ``hyperparameters.json``'s) with ``overrides``, any
    field of :class:`~training.settings.DAggerSettings`; ``iterations`` overrides
    its own. The models and ``out/training.json`` carry ``config`` and the settings.

    With ``eval_episodes`` every iterate is scored on validation episodes (seeds
    ``10000 + seed + i``, apart from any test seeds) and ``out/model.zip`` is the
    best of them (highest success, then lowest collision rate), as DAgger's
    guarantee is for the best policy of the sequence, not the last; the last is
    ``out/last.zip``. Without it ``model.zip`` is the last iterate.

    ``tasks`` (a :class:`~training.tasks.TaskSet`) trains one policy on all its
    cells, ``config`` their base: each iteration drives one task mixture of
    ``episodes_per_iteration`` fleets spread over the cells
    (:func:`~training.tasks.split_count`), each cell's sub-batch labelled by its
    own expert and kept for one episode of its own length; the validation's
    ``eval_episodes`` are spread over the cells too, and the record holds the set.

    ``action_noise_std`` (a setting; DART) drives the expert's fleets with its action
    plus Gaussian noise of that standard deviation (normalized units), clipped, while
    the labels stay its clean actions: the data then covers how the expert recovers
    from the small errors a learner makes near its slot, beside the learner's own
    states that DAgger's relabelling covers.

    ``design="residual"`` (:mod:`training.residual`) learns a correction to the VR
    law, bounded by ``residual_scale``, from a model whose correction starts at
    exactly zero: the labels are the corrections that give the expert's actions,
    and the learner's fleets drive with the VR law plus its correction. The record
    holds ``design`` and ``residual_scale``.
    """
    from .residual import (
        DESIGNS,
        VRBase,
        apply_correction,
        check_residual_scale,
        design_entries,
        residual_labels,
        zero_correction,
    )

    if design not in DESIGNS:
        raise ValueError(f"design must be one of {list(DESIGNS)}, got {design!r}")
    residual = design == "residual"
    scale = check_residual_scale(residual_scale) if residual else None
    _check_imitable(config)
    hp = (settings or DAggerSettings.defaults()).replace(**overrides)
    if iterations is not None:
        hp = hp.replace(iterations=iterations)
    iterations = hp.iterations
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    view, fleets = hp.view, hp.episodes_per_iteration
    configs = [config] if tasks is None else configs_for(tasks, config, view)
    model = _new_model(configs[0], view, seed, hp.net_arch, init, hp.encoder, hp.encoder_width)
    if residual and init is None:
        zero_correction(model)
    record = training_record("dagger", config, hp, tasks=tasks, seed=seed, init=None if init is None else str(init),
                             **design_entries(design, scale))
    attach_training_record(model, record)
    rng = np.random.default_rng(seed)
    data_obs: list[np.ndarray] = []
    data_act: list[np.ndarray] = []
    curve = []
    best: tuple[float, float] | None = None
    selected = iterations
    t0 = time.perf_counter()
    # Through collisions, the learner's fleets go on and the expert labels how to get out:
    # ending them there would leave a few steps of data from exactly where it fails.
    data_config = config.replace(terminate_on_collision=False) if hp.collect_through_collisions else config
    for it in range(iterations):
        beta = hp.beta_decay ** it if init is None else 0.0
        venv, slot_steps, slots = _batched_view(data_config, view, fleets, tasks)
        venv.seed(seed + 1000 * it)
        obs = venv.reset()
        expert = _Experts(venv)
        vr = VRBase(venv) if residual else None
        expert_drives = np.repeat(rng.random(len(slots)) < beta, slots)[:, None]
        noise_rng = np.random.default_rng([seed, it, 0xDA27])
        for t in range(int(slot_steps.max())):
            labels = expert.actions()  # asked every step: its phase follows the visited states
            learner, _ = model.predict(obs, deterministic=True)
            live = slot_steps > t  # the slots still in their cell's first episode
            data_obs.append(_live_rows(obs, live))
            if residual:
                base = vr.actions()
                data_act.append(_live_rows(residual_labels(labels, base, scale), live))
                learner = apply_correction(base, learner, scale)
            else:
                data_act.append(_live_rows(labels, live))
                learner = np.clip(learner, -1, 1)
            driving = labels
            if hp.action_noise_std > 0.0:  # DART: the expert's fleets drive noisily, its labels stay clean
                driving = np.clip(labels + noise_rng.normal(0.0, hp.action_noise_std, labels.shape), -1, 1)
            obs, _, _, _ = venv.step(np.where(expert_drives, driving, learner))
        obs_all, act_all = np.concatenate(data_obs), np.concatenate(data_act)
        # A learning rate decaying across iterations (lr_decay < 1) settles the iterates down.
        learning_rate = hp.learning_rate * hp.lr_decay ** it
        losses = bc_fit(model, obs_all, act_all, hp.epochs_per_iteration, hp.batch_size, learning_rate,
                        seed + it, weights=_sample_weights(config, obs_all, hp.near_contact_weight),
                        final_lr_fraction=hp.final_lr_fraction, precision=hp.train_precision)
        summary = _validate(model, config, tasks, eval_episodes, 10_000 + seed) if eval_episodes else {}
        curve.append({"iteration": it + 1, "beta": beta, "samples": len(obs_all), "nll": losses[-1],
                      "success_rate": summary.get("success_rate"), "collision_rate": summary.get("collision_rate"),
                      "wall_s": time.perf_counter() - t0})
        score = (summary["success_rate"], -summary["collision_rate"]) if summary else None
        improved = score is None or best is None or score > best
        if improved:
            best, selected = score, it + 1
        # The iteration's outputs as one set (cascade_env.io.AtomicSet): the last iterate, the best so far
        # where this one is, the curve and the record, whole or not at all, never a new model beside an
        # earlier run's record or curve.
        with atomic_files() as files:
            model.save(files.path(out / "last.zip"))
            if improved:
                model.save(files.path(out / "model.zip"))
            files.write_json(out / RECORD_NAME, json.loads(json.dumps(record)))
            files.write_csv(out / "curve.csv", curve)
    result = {"iterations": iterations, "samples": int(sum(len(o) for o in data_obs)), "curve": curve,
              "train_wall_s": time.perf_counter() - t0, "model": str(out / "model.zip"),
              "last_model": str(out / "last.zip"), "selected_iteration": selected,
              "evaluation": curve[selected - 1] if curve else None}
    if tasks is not None:
        result["tasks"] = tasks.name
    return result
