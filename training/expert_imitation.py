"""The expert's actions near contact, imitated during a PPO fine-tune (an SB3 callback).

Between PPO's updates the fine-tune also regresses the policy's mean action on
the cascade expert's, on the states it visits within clearance contact plus
0.2 m of another robot: where the starting model's failures are (collisions,
rare events PPO meets a handful of times in a fine-tune, and that its
exploration can make more likely), and where the expert's action (its brake,
the l-phi / l-l avoidance) is the safe one. Elsewhere the policy is PPO's alone,
free to become faster than the expert.
"""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.task import observation_layout

from .demonstrations import _Experts, near_contact

__all__ = ["ExpertImitation"]


class ExpertImitation(BaseCallback):
    """Label the rollouts' near-contact states with the expert; fit the actor to them after each PPO update.

    At every rollout step (the critic's warm-up included) the expert is asked
    for its action on the state the policy acts on. It is asked once per step
    along the policy's trajectory, so its phase (turning, going to the P.O.P,
    following, avoiding) advances from the states the policy visits, and it
    re-plans at each new episode, as in DAgger (:mod:`training.dagger`). On a
    task mixture each cell's (or sub-batch's) own vectorized expert labels its
    fleets. The followers' states that :func:`~training.demonstrations.near_contact` marks
    (for the central view: the fleets with such a follower) are aggregated over
    the run. At the start of each rollout after the first (that is, after each
    PPO update) ``steps`` Adam steps of ``batch_size`` samples drawn from the
    aggregate, at ``learning_rate``, move the mean action towards the expert's
    by least squares (normalized action units). Only the actor moves: not its
    log-std (exploration stays PPO's), not the critic, and not while
    :func:`~training.ppo.fit_critic` has the actor frozen.

    Args:
        config: the task's config (observation layout, clearance radius); a task
            mixture's base config, whose observation every cell shares.
        steps: Adam steps per PPO update (>= 1).
        batch_size: samples per step (>= 1).
        learning_rate: Adam's step size (> 0).
        seed: seeds the draws of the batches.
    """

    def __init__(self, config: CascadeFormationConfig, steps: int, batch_size: int, learning_rate: float,
                 seed: int = 0) -> None:
        super().__init__()
        self.config, self.steps, self.batch_size, self.learning_rate = config, steps, batch_size, learning_rate
        self._rng = np.random.default_rng((seed, 2))
        self._obs_dim = len(observation_layout(config))
        self._expert = None
        self._labels: np.ndarray | None = None
        # The aggregate: rows [0, samples) of buffers that double when full.
        self._obs = np.empty((0, 0), dtype=np.float32)
        self._act = np.empty((0, 0), dtype=np.float32)
        self.samples = 0
        self._optimizer: torch.optim.Optimizer | None = None
        self._rollouts = 0

    # -- labelling ---------------------------------------------------------------------------
    def _label(self) -> np.ndarray:
        """The expert's actions on the current state, in the layout of the env's actions."""
        return self._expert.actions()

    def _on_training_start(self) -> None:
        if self._expert is None:
            # One expert per task of a task mixture (each sub-batch its own), or one for the view.
            self._expert = _Experts(self.training_env)
        # Asking again on the same step returns the same actions (and advances nothing).
        self._labels = self._label()

    def _on_step(self) -> bool:
        # SB3 calls this after env.step and before it replaces model._last_obs: that is
        # still the observation the step's actions were chosen on, which _labels label.
        self._keep(self.model._last_obs, self._labels)
        self._labels = self._label()
        return True

    def _keep(self, obs: np.ndarray, labels: np.ndarray) -> None:
        if obs.shape[-1] == self._obs_dim:  # shared: one row per follower
            near = near_contact(self.config, obs)
        else:  # central: one row per fleet, kept when any of its followers is near contact
            near = near_contact(self.config, obs.reshape(-1, self._obs_dim))
            near = None if near is None else near.reshape(len(obs), -1).any(axis=1)
        if near is None or not near.any():
            return
        new_obs, new_act = obs[near], labels[near]
        end = self.samples + len(new_obs)
        if end > len(self._obs):
            capacity = max(2 * len(self._obs), end, 4096)
            grown_obs = np.empty((capacity, obs.shape[-1]), dtype=np.float32)
            grown_act = np.empty((capacity, labels.shape[-1]), dtype=np.float32)
            if self.samples:
                grown_obs[:self.samples], grown_act[:self.samples] = self._obs[:self.samples], self._act[:self.samples]
            self._obs, self._act = grown_obs, grown_act
        self._obs[self.samples:end], self._act[self.samples:end] = new_obs, new_act
        self.samples = end

    # -- fitting -----------------------------------------------------------------------------
    def _on_rollout_start(self) -> None:
        self._rollouts += 1
        if self._rollouts > 1:  # the run's first rollout follows no update
            self._fit()

    def _actor_parameters(self) -> list[torch.nn.Parameter]:
        policy = self.model.policy
        return [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]

    def _fit(self) -> None:
        params = self._actor_parameters()
        if self.samples == 0 or not all(p.requires_grad for p in params):
            return
        if self._optimizer is None:
            self._optimizer = torch.optim.Adam(params, lr=self.learning_rate)
        policy = self.model.policy
        total = 0.0
        for _ in range(self.steps):
            idx = self._rng.integers(self.samples, size=min(self.batch_size, self.samples))
            obs = torch.as_tensor(self._obs[idx])
            target = torch.as_tensor(self._act[idx])
            mean = policy.get_distribution(obs).distribution.mean
            loss = torch.mean((mean - target) ** 2)
            self._optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, self.model.max_grad_norm)
            self._optimizer.step()
            total += loss.item()
        self.logger.record("imitation/mse", total / self.steps)
        self.logger.record("imitation/samples", self.samples)
