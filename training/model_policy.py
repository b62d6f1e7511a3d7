"""Acting with a model: :class:`ModelPolicy` on the centralized env, and the deployment action filter.

The filter's coefficient travels with the model in its training record
(:data:`ACTION_FILTER_KEY`, written by :func:`write_action_filter`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env.core.config import CascadeFormationConfig

from .records import RECORD_ATTRIBUTE, RECORD_NAME, attach_training_record, write_training_record
from .registry import model_path
from .sb3_models import load_model, model_view, save_model

__all__ = ["ACTION_FILTER_KEY", "check_action_filter_alpha", "record_action_filter_alpha", "write_action_filter",
           "ModelPolicy"]


#: The record's key for the deployment low-pass coefficient (:class:`ModelPolicy`); absent means 0 (no filter).
ACTION_FILTER_KEY = "action_filter_alpha"


def check_action_filter_alpha(alpha: Any, name: str = "action_filter_alpha") -> float:
    """``alpha`` as a float in ``[0, 1)``; ValueError naming ``name`` for anything else."""
    number = isinstance(alpha, (int, float, np.integer, np.floating)) and not isinstance(alpha, (bool, np.bool_))
    if not number or not math.isfinite(alpha) or not 0.0 <= alpha < 1.0:
        raise ValueError(f"{name} must be a number in [0, 1) (0: no filter), got {alpha!r}")
    return float(alpha)


def record_action_filter_alpha(model) -> float:
    """The deployment filter coefficient a model's training record gives (:data:`ACTION_FILTER_KEY`), else 0."""
    record = getattr(model, RECORD_ATTRIBUTE, None)
    if not isinstance(record, Mapping) or record.get(ACTION_FILTER_KEY) is None:
        return 0.0
    return check_action_filter_alpha(record[ACTION_FILTER_KEY], f"the model's record's {ACTION_FILTER_KEY}")


def write_action_filter(path: str | Path, alpha: float) -> Path:
    """Record the deployment low-pass ``alpha`` with the saved model at ``path`` (:data:`ACTION_FILTER_KEY`).

    In the training record inside its zip and in the ``training.json`` beside it
    (where there is one), each replaced atomically; :class:`ModelPolicy` (so
    ``evaluate``, ``rollout`` and the per-cell table) then applies it. A model
    without a training record is refused (a record is what says how to act with
    it). Returns the model's path.
    """
    alpha = check_action_filter_alpha(alpha)
    path = model_path(path)
    model = load_model(path)
    record = getattr(model, RECORD_ATTRIBUTE, None)
    if not isinstance(record, Mapping):
        raise ValueError(f"the model at {str(path)!r} has no training record to hold its action filter")
    attach_training_record(model, {**record, ACTION_FILTER_KEY: alpha})
    save_model(model, path)
    beside = path.parent / RECORD_NAME
    if beside.is_file():
        write_training_record(path.parent, {**json.loads(beside.read_text()), ACTION_FILTER_KEY: alpha})
    return path


class ModelPolicy:
    """A saved or live model acting on the centralized gym env (``(N D,)`` observations).

    A shared model is applied to each follower's slice of the observation; a
    central model to the whole of it.

    The applied action is low-passed, ``u_t = alpha u_(t-1) + (1 - alpha) pi(o_t)``
    per fleet and follower in the normalized action space, with ``u = 0`` before
    an episode's first step: ``alpha = 0`` applies the policy's own actions. A
    first-order filter with time constant ``dt / (1 - alpha)``, so a deployed
    policy commands smoothly (the robot's actuators would see the filtered
    command). ``action_filter_alpha=None`` takes the model's training record's
    (:data:`ACTION_FILTER_KEY`; 0 without one). The filter is not part of the
    SB3 model: ``model.predict`` gives the unfiltered actions, and a model that
    observes its own last action (``observe_last_action``) sees the filtered one
    the env applied. A filter needs
    ``fleet`` (the :class:`~cascade_env.core.fleet.Fleet` acted on) to restart at
    each new episode (its ``episode_id``).

    A residual model (``design: residual`` in its record, :mod:`training.residual`)
    gives corrections to the VR law: the applied action is the VR law's on ``task``
    (given as ``task=``; its ``fleet`` is then the one filtered) plus the bounded
    correction, before the filter.
    """

    def __init__(self, model, config: CascadeFormationConfig, obs_dim: int, fleet=None,
                 action_filter_alpha: float | None = None, task=None) -> None:
        from .residual import record_design

        self.model = model
        self.view = model_view(model, config, obs_dim)
        fleet = task.fleet if fleet is None and task is not None else fleet
        # A residual model's action is a correction to the VR law (training.residual), which reads the task.
        self.design, self.residual_scale = record_design(getattr(model, RECORD_ATTRIBUTE, None))
        self._vr = None
        if self.design == "residual":
            if task is None:
                raise ValueError("the model is a residual design (its action corrects the VR law), which needs the "
                                 "task it acts on: ModelPolicy(..., task=task)")
            from baselines.policies import StrategyPolicy

            self._vr = StrategyPolicy(task, "vr")
        self.n, self.obs_dim = config.n_followers, obs_dim
        self.action_filter_alpha = (record_action_filter_alpha(model) if action_filter_alpha is None
                                    else check_action_filter_alpha(action_filter_alpha))
        if self.action_filter_alpha > 0.0 and fleet is None:
            raise ValueError(f"action_filter_alpha = {self.action_filter_alpha:g} needs the fleet the policy acts "
                             "on (ModelPolicy(..., fleet=task.fleet)) to restart the filter each episode; "
                             "give action_filter_alpha=0 for the unfiltered policy")
        self.fleet = fleet
        self._applied: np.ndarray | None = None
        self._seen_episode: np.ndarray | None = None

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32)
        if self.view == "shared":
            action, _ = self.model.predict(obs.reshape(-1, self.obs_dim), deterministic=True)
            action = action.reshape(obs.shape[:-1] + (2 * self.n,))
        else:
            action, _ = self.model.predict(obs, deterministic=True)
        if self._vr is not None:
            from .residual import apply_correction

            base = self._vr.actions().reshape(action.shape)
            action = apply_correction(base, action, self.residual_scale).astype(np.float32)
        return action if self.action_filter_alpha == 0.0 else self._filter(action)

    def _filter(self, action: np.ndarray) -> np.ndarray:
        episode = self.fleet.episode_id
        rows = action.reshape(len(episode), -1)
        if self._applied is None or self._applied.shape != rows.shape:
            self._applied = np.zeros(rows.shape, dtype=np.float64)
            self._seen_episode = episode.copy()
        fresh = episode != self._seen_episode
        self._applied[fresh] = 0.0
        self._seen_episode = episode.copy()
        alpha = self.action_filter_alpha
        self._applied *= alpha
        self._applied += (1.0 - alpha) * rows
        return self._applied.astype(action.dtype).reshape(action.shape)
