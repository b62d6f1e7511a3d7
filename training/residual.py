"""The residual design: the VR slot-tracking law of :mod:`baselines` plus a bounded learned correction.

A residual model's action is a correction ``c`` in ``[-1, 1]^2`` per follower;
the env applies ``clip(a_VR + residual_scale * c, -1, 1)``, with ``a_VR`` the VR
law's normalized action (``StrategyPolicy(env, "vr")``: each follower tracks its
slot's reference robot, with no avoidance). With ``c = 0`` it is the VR law
exactly, so a model built with :func:`zero_correction` starts there; what it
learns is the avoidance and coordination the VR law lacks (VR alone collides in
most cells of the grid). It is a different design from the pure policy, whose
action is the whole command: every table labels it (``design`` in the model's
training record, :data:`DESIGN_KEY`).

* training views: :class:`ResidualVecEnv` wraps any SB3 view of this project
  (one batched view or a task mixture) so that PPO steps corrections;
* imitation: :func:`residual_labels` turns the expert's actions into the
  corrections that give them;
* deployment: :class:`~training.model_policy.ModelPolicy` adds the VR law where the
  record says ``design: residual`` (:func:`record_design`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

__all__ = ["DESIGNS", "DESIGN_KEY", "SCALE_KEY", "check_residual_scale", "design_entries", "record_design",
           "residual_labels", "apply_correction", "zero_correction", "VRBase", "ResidualVecEnv"]

#: The designs of a learned policy: ``pure`` (the action is the command) or ``residual``.
DESIGNS = ("pure", "residual")
#: The training record's keys for the design and the correction's bound.
DESIGN_KEY, SCALE_KEY = "design", "residual_scale"


def check_residual_scale(scale: Any, name: str = "residual_scale") -> float:
    """``scale`` as a float in ``(0, 2]`` (a correction of 2 reaches every action from any base); ValueError else."""
    number = isinstance(scale, (int, float, np.integer, np.floating)) and not isinstance(scale, (bool, np.bool_))
    if not number or not math.isfinite(scale) or not 0.0 < scale <= 2.0:
        raise ValueError(f"{name} must be a number in (0, 2] (the correction's bound, in normalized action units), "
                         f"got {scale!r}")
    return float(scale)


def design_entries(design: str, scale: float) -> dict[str, Any]:
    """What a training record says of its design: ``{"design": "pure"}``, or the residual's with its scale."""
    return {DESIGN_KEY: design, SCALE_KEY: scale} if design == "residual" else {DESIGN_KEY: "pure"}


def record_design(record: Mapping[str, Any] | None) -> tuple[str, float]:
    """``(design, residual_scale)`` a training record gives: ``("pure", 0.0)`` without one or without the key."""
    if not isinstance(record, Mapping) or record.get(DESIGN_KEY, "pure") == "pure":
        return "pure", 0.0
    design = record[DESIGN_KEY]
    if design not in DESIGNS:
        raise ValueError(f"the model's record's {DESIGN_KEY} must be one of {list(DESIGNS)}, got {design!r}")
    return design, check_residual_scale(record.get(SCALE_KEY), f"the model's record's {SCALE_KEY}")


def apply_correction(base: np.ndarray, correction: np.ndarray, scale: float) -> np.ndarray:
    """``clip(base + scale * clip(correction, -1, 1), -1, 1)``: the command a residual model gives."""
    return np.clip(base + scale * np.clip(correction, -1.0, 1.0), -1.0, 1.0)


def residual_labels(expert: np.ndarray, base: np.ndarray, scale: float) -> np.ndarray:
    """The corrections that give the expert's actions from the VR law's, ``clip((expert - base) / scale, -1, 1)``.

    Exact where ``|expert - base| <= scale``; past it the nearest correction there is.
    """
    return np.clip((np.asarray(expert) - np.asarray(base)) / scale, -1.0, 1.0).astype(np.float32)


def zero_correction(model) -> None:
    """Set the policy's action head to give a mean of exactly 0: the residual model starts as the VR law."""
    import torch

    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.zero_()


class VRBase:
    """The VR law's actions on every task of an SB3 view (one batched view or a task mixture), in its slot order.

    ``actions()`` is ``(num_envs, action size)`` float32 in the view's action layout,
    as :class:`~training.demonstrations._Experts` gives the expert's.
    """

    def __init__(self, venv) -> None:
        from baselines.policies import StrategyPolicy
        from cascade_env.mixture import TaskMixtureVecEnv

        self.envs = list(venv.envs) if isinstance(venv, TaskMixtureVecEnv) else [venv]
        self.laws = [StrategyPolicy(env, "vr") for env in self.envs]

    def actions(self) -> np.ndarray:
        parts = [law.actions().reshape(env.num_envs, -1).astype(np.float32) for env, law in zip(self.envs, self.laws)]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


class ResidualVecEnv(VecEnvWrapper):
    """An SB3 view of this project whose actions are corrections to the VR law (see the module docstring).

    Observations, rewards and infos are the wrapped view's; an action ``c`` is applied
    as :func:`apply_correction` of the VR law's action on the current state.
    """

    def __init__(self, venv, residual_scale: float = 1.0) -> None:
        super().__init__(venv)
        self.residual_scale = check_residual_scale(residual_scale)
        self.base = VRBase(venv)

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(apply_correction(self.base.actions(), actions, self.residual_scale))

    def step_wait(self):
        return self.venv.step_wait()

    def reset(self):
        return self.venv.reset()
