"""Expert demonstrations: the cascade expert driving a batched SB3 view, and its actions as labels.

Behaviour cloning (:mod:`training.bc`) fits the expert's own episodes, DAgger
(:mod:`training.dagger`) the learner's with the expert's labels; both ask the
vectorized expert of each task, whole-array, on the view they train
(:func:`~training.sb3_models.make_vec_env`, or a task mixture of a
:class:`~training.tasks.TaskSet`'s cells). The expert is asked at every step,
whoever drives, so its phase (turning, going to the P.O.P, following,
avoiding) follows the states the fleets actually visit. Here: the experts of a
view (:class:`_Experts`), the view and each slot's episode length
(:func:`_batched_view`), the expert's episodes as samples
(:func:`collect_expert`, with DART noise) and the near-contact mask
(:func:`near_contact`) the fits weight and the fine-tune's imitation keeps.
"""

from __future__ import annotations

import numpy as np

from baselines.policies import expert_policy
from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.task import observation_layout

from .sb3_models import make_vec_env
from .tasks import TaskSet, fleet_counts, mixture_for

__all__ = ["collect_expert", "near_contact"]


def _env_actions(venv, expert_actions: np.ndarray) -> np.ndarray:
    """Expert actions ``(B, N, 2)`` in the layout of ``venv``'s actions."""
    return expert_actions.reshape(venv.num_envs, -1).astype(np.float32)


class _Experts:
    """The cascade expert of every task of a batched view: one for a view, one per sub-batch of a task mixture.

    Each is the vectorized expert of its own :class:`~cascade_env.core.task.FormationTask`,
    asked whole-array; :meth:`actions` concatenates them in the mixture's slot order.
    """

    def __init__(self, venv) -> None:
        from cascade_env.mixture import TaskMixtureVecEnv

        inner = venv
        while not isinstance(inner, TaskMixtureVecEnv) and getattr(inner, "venv", None) is not None:
            inner = inner.venv  # through SB3's wrappers (a fine-tune's VecMonitor)
        self.envs = list(inner.envs) if isinstance(inner, TaskMixtureVecEnv) else [venv]
        self.experts = [expert_policy(env) for env in self.envs]

    def actions(self) -> np.ndarray:
        """The experts' actions on the current state, ``(num_envs, action size)`` float32, in the env's layout."""
        parts = [_env_actions(env, expert.actions()) for env, expert in zip(self.envs, self.experts)]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _batched_view(config: CascadeFormationConfig, view: str, fleets: int, tasks: TaskSet | None):
    """The view the data is collected on, each slot's episode length in steps, and each fleet's slots.

    Without ``tasks``: ``make_vec_env``'s view of ``config`` with ``fleets`` fleets.
    With them: the task mixture of their cells on ``config``, ``fleets`` spread over
    the cells, or over a redraw set's sub-batches (:func:`~training.tasks.fleet_counts`).
    """
    if tasks is None:
        venv = make_vec_env(config, view, fleets)
        return venv, np.full(venv.num_envs, config.max_steps), np.full(fleets, venv.num_envs // fleets)
    venv = mixture_for(tasks, config, fleet_counts(tasks, fleets), view)
    sizes = [env.num_envs for env in venv.envs]
    steps = np.repeat([c.max_steps for c in venv.configs], sizes)
    per_fleet = np.repeat([n // b for n, b in zip(sizes, venv.fleets_per_task)], venv.fleets_per_task)
    return venv, steps, per_fleet


def _live_rows(rows: np.ndarray, live: np.ndarray) -> np.ndarray:
    """The rows of the ``live`` slots (those still in their first episode); ``rows`` itself where all are."""
    return rows if live.all() else rows[live]


def collect_expert(config: CascadeFormationConfig, view: str, episodes: int, seed: int,
                   every: int = 1, action_noise_std: float = 0.0,
                   tasks: TaskSet | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Observations and expert actions of ``episodes`` expert episodes (one batch), every ``every``-th step.

    ``action_noise_std`` > 0 drives the fleets with the expert's action plus
    Gaussian noise of that standard deviation (normalized units, clipped to
    [-1, 1]) while the labels stay the expert's clean actions: DART (Laskey et
    al., 2017). The data then holds the expert's corrections from states a
    little off its own path, which plain behaviour cloning never sees and an
    imperfect learner drifts into. The expert is asked at every step, so its
    phase follows the states actually visited, as in DAgger.

    With ``tasks`` the episodes are spread over the task set's cells (one
    sub-batch per cell, each with its own expert, on ``config`` as the base:
    :func:`~training.tasks.split_count`, at least one per cell), stepped as one
    task mixture seeded ``seed``; each fleet gives the steps of one episode of
    its cell (its ``max_steps``). The samples are step-major, the cells in
    order within a step.
    """
    if not (np.isfinite(action_noise_std) and action_noise_std >= 0.0):
        raise ValueError(f"action_noise_std must be a finite number >= 0, got {action_noise_std!r}")
    venv, slot_steps, _ = _batched_view(config, view, episodes, tasks)
    venv.seed(seed)
    obs = venv.reset()
    expert = _Experts(venv)
    rng = np.random.default_rng(seed)
    all_obs, all_act = [], []
    for t in range(int(slot_steps.max())):
        act = expert.actions()
        if t % every == 0:
            live = slot_steps > t  # the slots still in their cell's first episode
            all_obs.append(_live_rows(obs, live))
            all_act.append(_live_rows(act, live))
        if action_noise_std > 0.0:
            noisy = act + rng.normal(0.0, action_noise_std, act.shape).astype(np.float32)
            obs, _, _, _ = venv.step(np.clip(noisy, -1.0, 1.0))
        else:
            obs, _, _, _ = venv.step(act)
    return np.concatenate(all_obs), np.concatenate(all_act)


def near_contact(config: CascadeFormationConfig, obs: np.ndarray) -> np.ndarray | None:
    """Mask ``(M,)``: which per-follower rows ``(M, D)`` have their nearest robot within clearance contact + 0.2 m.

    The learner's collisions happen there (a follower on its way to its P.O.P
    braking for one that joins its platoon), and such states are a few per cent
    of the data. ``None`` where the observation holds no neighbour.
    """
    if config.n_neighbours == 0:
        return None
    i = observation_layout(config).index("neighbour0_dx")
    dist_m = np.hypot(obs[:, i], obs[:, i + 1]) * config.obs_distance_scale_m
    return dist_m < 2.0 * config.clearance_radius_m + 0.2
