"""PPO's training techniques over how episodes end and restart, as hooks of the SB3 views.

Both are :class:`~cascade_env.sb3.EpisodeHooks`, given to
:class:`~cascade_env.sb3.FollowerVecEnv` or :class:`~cascade_env.sb3.FormationVecEnv`
as ``episode_hooks=[...]`` (:func:`~training.sb3_models.make_vec_env` builds them from
:class:`~training.settings.PPOSettings`):

* :class:`StaggeredFirstEpisodes` truncates fleet ``b``'s first episode after
  ``round(max_steps (b + 1) / B)`` steps, so that the fleets' episodes, which would
  otherwise all run in lockstep where nothing terminates them, cover every phase
  of an episode in each rollout (a critic fitted to one phase at a time explains
  little); every later episode is a full one.
* :class:`StartPool` starts each episode that autoresets, with probability
  ``start_pool_fraction``, from a pose set drawn uniformly from ``start_pool``
  instead of the config's random draw: rare starting situations (those a policy
  failed from, for the PPO fine-tune) seen often enough to learn from.
* :class:`CrowdedStarts` starts each autoreset episode that the hooks before it
  left, with probability ``crowded_start_fraction``, from the config's draw in a
  spawn rectangle shrunk to a uniform fraction in ``[crowded_start_area_min, 1]``
  of its area: the spawn rectangle is the same for every team size, so a larger
  team starts more crowded than any a policy trained on smaller ones has seen.
"""

from __future__ import annotations

import numpy as np

from cascade_env.core.task import FormationTask
from cascade_env.sb3 import EpisodeHooks

__all__ = ["StaggeredFirstEpisodes", "StartPool", "CrowdedStarts", "training_episode_hooks"]


class StaggeredFirstEpisodes(EpisodeHooks):
    """Fleet ``b`` of ``B`` ends its first episode (a truncation) after ``round(max_steps (b + 1) / B)`` steps.

    After each ``reset()`` of the view the first episodes are staggered again;
    every episode that starts by autoreset runs to the config's ``max_steps``.
    """

    def bind(self, task: FormationTask) -> None:
        super().bind(task)
        b = task.batch_size
        self._first_end = np.round(task.config.max_steps * np.arange(1, b + 1) / b)
        self._in_first = np.zeros(b, dtype=bool)

    def on_reset(self, seed: int | None) -> None:
        self._in_first[:] = True

    def truncate(self, terminated: np.ndarray, truncated: np.ndarray) -> np.ndarray:
        if self._in_first.any():
            truncated = truncated | (self._in_first & (self._task.fleet.step_count >= self._first_end) & ~terminated)
        return truncated

    def autoreset(self, fleets: np.ndarray) -> np.ndarray:
        self._in_first[fleets] = False  # their first episode is over
        return fleets


def _fraction(name: str, value: float, low_open: bool = False) -> float:
    """``value`` as a float in ``[0, 1]`` (``(0, 1]`` with ``low_open``); ValueError naming ``name`` if not."""
    if (isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating))
            or not (0.0 < value <= 1.0 if low_open else 0.0 <= value <= 1.0)):
        raise ValueError(f"{name} must be a number in {'(0, 1]' if low_open else '[0, 1]'}, got {value!r}")
    return float(value)


class StartPool(EpisodeHooks):
    """Start a ``start_pool_fraction`` of the autoreset episodes from poses drawn from ``start_pool``.

    Args:
        start_pool: initial follower poses ``(k, N, 3)`` (world frame, metres and
            radians), as ``FormationTask.reset(initial_poses=...)`` takes them;
            ``None`` or ``k = 0`` for none.
        start_pool_fraction: probability in ``[0, 1]`` that an episode starting by
            autoreset takes a pose set from the pool (uniformly) instead of the
            config's random draw. Episodes started by ``reset()`` always take the
            config's draw.

    The draws come from a generator seeded ``(s, 1)`` at each ``reset()`` of a run
    seeded ``s`` (SB3's ``seed(s)``), so a seeded run draws the same starts.
    Refusals (at the view's construction for the poses) are ``ValueError`` naming
    the parameter.
    """

    def __init__(self, start_pool: np.ndarray | None, start_pool_fraction: float) -> None:
        self.start_pool_fraction = _fraction("start_pool_fraction", start_pool_fraction)
        self._raw_pool = start_pool
        self.start_pool: np.ndarray | None = None
        self._rng = np.random.default_rng()
        if start_pool is None and start_pool_fraction > 0.0:
            raise ValueError(f"start_pool_fraction={start_pool_fraction} needs a non-empty start_pool")

    def bind(self, task: FormationTask) -> None:
        pool = self._raw_pool
        if pool is not None:
            try:
                pool = task.scenario.check_initial_poses(pool)
            except ValueError as exc:
                raise ValueError(f"start_pool: {exc}") from None
            if len(pool) == 0:
                pool = None
        if pool is None and self.start_pool_fraction > 0.0:
            raise ValueError(f"start_pool_fraction={self.start_pool_fraction} needs a non-empty start_pool")
        super().bind(task)
        self.start_pool = pool

    def on_reset(self, seed: int | None) -> None:
        if seed is not None:
            self._rng = np.random.default_rng((seed, 1))

    def autoreset(self, fleets: np.ndarray) -> np.ndarray:
        if self.start_pool is None or self.start_pool_fraction == 0.0:
            return fleets
        from_pool = self._rng.random(len(fleets)) < self.start_pool_fraction
        if from_pool.any():
            picks = self._rng.integers(len(self.start_pool), size=int(from_pool.sum()))
            self._task.reset(fleets[from_pool], initial_poses=self.start_pool[picks])
        return fleets[~from_pool]


class CrowdedStarts(EpisodeHooks):
    """Start a ``crowded_start_fraction`` of the autoreset episodes in a smaller spawn rectangle.

    Args:
        crowded_start_fraction: probability in ``[0, 1]`` that an episode starting
            by autoreset (one the hooks before this one left) is drawn crowded.
        crowded_start_area_min: the least area fraction in ``(0, 1]``; each crowded
            episode's is uniform in ``[crowded_start_area_min, 1]``. The rectangle
            shrinks about its centre and the config's separation is kept
            (:meth:`~cascade_env.core.fleet.Scenario.sample_initial_poses`), so a
            crowded start is one the config could have drawn for a larger team.
            Bound to a task whose team cannot be drawn that crowded (the config's
            spawn-area rule, :meth:`~cascade_env.core.fleet.Scenario.least_spawn_area_fraction`),
            it is refused by name.

    The crowded episode's formation-and-path variant is drawn uniformly, as the
    task draws it. The draws come from a generator seeded ``(s, 2)`` at each
    ``reset()`` of a run seeded ``s``, so a seeded run draws the same starts.
    """

    def __init__(self, crowded_start_fraction: float, crowded_start_area_min: float) -> None:
        self.crowded_start_fraction = _fraction("crowded_start_fraction", crowded_start_fraction)
        self.crowded_start_area_min = _fraction("crowded_start_area_min", crowded_start_area_min, low_open=True)
        self._rng = np.random.default_rng()

    def bind(self, task: FormationTask) -> None:
        least = task.scenario.least_spawn_area_fraction()
        if self.crowded_start_area_min < least:
            raise ValueError(f"crowded_start_area_min={self.crowded_start_area_min:g} is too crowded for "
                             f"n_followers={task.config.n_followers}: the config's spawn-area rule needs at least "
                             f"{least:.3g} of its spawn rectangle")
        super().bind(task)

    def on_reset(self, seed: int | None) -> None:
        if seed is not None:
            self._rng = np.random.default_rng((seed, 2))

    def autoreset(self, fleets: np.ndarray) -> np.ndarray:
        if self.crowded_start_fraction == 0.0 or len(fleets) == 0:
            return fleets
        crowded = self._rng.random(len(fleets)) < self.crowded_start_fraction
        count = int(crowded.sum())
        if count:
            task = self._task
            variants = self._rng.integers(task.scenario.n_variants, size=count)
            area = self._rng.uniform(self.crowded_start_area_min, 1.0, size=count)
            poses = task.scenario.sample_initial_poses(self._rng, count, variant=variants, spawn_area_fraction=area)
            task.reset(fleets[crowded], initial_poses=poses, variants=variants)
        return fleets[~crowded]


def training_episode_hooks(stagger_first_episodes: bool = False, start_pool: np.ndarray | None = None,
                           start_pool_fraction: float = 0.0, crowded_start_fraction: float = 0.0,
                           crowded_start_area_min: float = 1.0) -> list[EpisodeHooks]:
    """The hooks for a PPO run's view: staggered first episodes, a start pool and crowded starts, where asked for.

    ``stagger_first_episodes`` must be a bool; ``start_pool`` and
    ``start_pool_fraction`` are :class:`StartPool`'s (none when the pool is
    ``None`` and the fraction 0); ``crowded_start_fraction`` and
    ``crowded_start_area_min`` are :class:`CrowdedStarts`' (none when the
    fraction is 0), which draws among the autoresets the pool leaves. Bad input
    raises ``ValueError`` naming it.
    """
    if not isinstance(stagger_first_episodes, (bool, np.bool_)):
        raise ValueError(f"stagger_first_episodes must be True or False, got {stagger_first_episodes!r}")
    hooks: list[EpisodeHooks] = [StaggeredFirstEpisodes()] if stagger_first_episodes else []
    if start_pool is not None or start_pool_fraction != 0.0:
        hooks.append(StartPool(start_pool, start_pool_fraction))
    crowded = CrowdedStarts(crowded_start_fraction, crowded_start_area_min)  # checks both, used or not
    if crowded.crowded_start_fraction > 0.0:
        hooks.append(crowded)
    return hooks
