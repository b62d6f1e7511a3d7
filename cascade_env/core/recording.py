"""Running a policy on the batched core and recording every step."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .config import CascadeFormationConfig
from .fleet import Fleet, Scenario

__all__ = ["FleetPolicy", "Recording", "simulate"]


class FleetPolicy(Protocol):
    """What :func:`simulate` drives: the batched strategies of ``baselines`` satisfy it."""

    def reset(self, fleet: Fleet, env_mask: np.ndarray | None = None) -> None: ...

    def act(self, fleet: Fleet) -> np.ndarray: ...


@dataclass
class Recording:
    """A recorded batch of episodes.

    Attributes:
        config: the scenario config.
        pose: ``(T + 1, B, R, 3)`` poses at every sample, robot 0 the leader.
        command: ``(T, B, N, 2)`` follower commands applied over each step.
        mode: ``(T, B, N)`` each follower's mode over each step (``-1`` when the
            policy has none).
        slot_of: ``(B, N)`` the slot each follower holds.
        plan: arrays the policy exposes (e.g. the cascade's ``pop_xy``), taken at the start.
        variant: ``(B,)`` each episode's variant (formation and path; all 0 for a config
            without variants).
    """

    config: CascadeFormationConfig
    pose: np.ndarray
    command: np.ndarray
    mode: np.ndarray
    slot_of: np.ndarray
    plan: dict
    variant: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.variant is None:
            self.variant = np.zeros(self.pose.shape[1], dtype=np.int64)

    @property
    def n_steps(self) -> int:
        return self.command.shape[0]

    @property
    def time_s(self) -> np.ndarray:
        return np.arange(self.n_steps + 1) * self.config.dt_s


def simulate(config: CascadeFormationConfig, policy: FleetPolicy, follower_pose: np.ndarray,
             n_steps: int | None = None, *, slot_of: np.ndarray | None = None,
             scenario: Scenario | None = None, progress: Callable[[int], None] | None = None,
             variant: np.ndarray | None = None) -> Recording:
    """Run ``policy`` from initial follower poses ``(B, N, 3)`` for ``n_steps`` (default ``max_steps``).

    Bodies may touch during the run; the run goes on (collisions are counted by
    :mod:`~cascade_env.core.metrics`), as in the paper's simulations. ``variant``
    ``(B,)``: each episode's variant of a config with variants (0 when ``None``).
    """
    scenario = scenario or Scenario(config)
    follower_pose = scenario.check_initial_poses(follower_pose)
    n_steps = config.max_steps if n_steps is None else int(n_steps)
    fleet = Fleet(scenario, len(follower_pose))
    fleet.reset(follower_pose, slot_of=slot_of, variant=variant)
    policy.reset(fleet)
    b, r = fleet.batch_size, config.n_robots
    pose = np.empty((n_steps + 1, b, r, 3))
    command = np.empty((n_steps, b, r - 1, 2))
    mode = np.full((n_steps, b, r - 1), -1, dtype=np.int8)
    pose[0] = fleet.pose
    plan = {k: np.copy(getattr(policy, k)) for k in ("pop_xy",) if hasattr(policy, k)}
    for t in range(n_steps):  # time is sequential; each step is whole-array over envs and robots
        command[t] = fleet.step(policy.act(fleet))
        if hasattr(policy, "mode"):
            mode[t] = policy.mode
        pose[t + 1] = fleet.pose
        if progress is not None:
            progress(t)
    return Recording(config=config, pose=pose, command=command, mode=mode, slot_of=fleet.slot_of.copy(), plan=plan,
                     variant=fleet.variant.copy())
