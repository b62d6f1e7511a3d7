"""stable-baselines3 ``VecEnv`` views of one batched task (needs the ``train`` extra).

* :class:`FormationVecEnv`: ``num_envs`` centralized envs (as ``CascadeFormation-v1``)
  in one process, so PPO trains on B fleets with whole-array stepping.
* :class:`FollowerVecEnv`: parameter sharing. Every (env, follower) pair is one
  SB3 slot (``num_envs = B N``), each with its own observation ``(D,)``, action
  ``(2,)`` and reward: what SuperSuit's ``pettingzoo_env_to_vec_env_v1`` does for
  one env, without a Python loop per env or per agent.

Both reset a sub-env within the step that ended it (SB3's convention): the last
observation is in ``infos[i]["terminal_observation"]`` and truncation in
``infos[i]["TimeLimit.truncated"]``. Sub-env ``i`` of a run seeded ``s`` starts
as ``CascadeFormation-v1`` with ``reset(seed=s + i)``.

``episode_hooks`` (:class:`EpisodeHooks`) change how the fleets' episodes end
and restart: a training technique (``training.episode_starts``: staggered first
episodes, starts drawn from a pool) plugs in there, and the views stay generic.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .core.config import CascadeFormationConfig
from .core.task import OBS_CLIP, FormationTask
from .single import ResetNeeded, check_keywords, check_seed
from .vector import check_batched_action

__all__ = ["EpisodeHooks", "FormationVecEnv", "FollowerVecEnv"]


class EpisodeHooks:
    """Where a training technique may change how a view's episodes end and restart.

    A view (:class:`FormationVecEnv`, :class:`FollowerVecEnv`) given hooks calls,
    for each hook in order:

    * :meth:`bind` once, from the view's ``__init__``, with the view's
      :class:`~cascade_env.core.task.FormationTask`: the place to check the hook's
      settings against the task (``ValueError`` naming the parameter).
    * :meth:`on_reset` at each ``reset()``, with the seed of the run (``None``
      unseeded): the place to (re)seed the hook's own generators.
    * :meth:`truncate` after each step, with the fleets' ``terminated`` and
      ``truncated`` flags ``(B,)``: returns ``truncated`` with the fleets the hook
      ends now added (a truncation, as a time limit is; never a fleet that
      terminated). The view reports them in ``infos`` as any truncation.
    * :meth:`autoreset` with the indices of the fleets whose episodes ended this
      step, before their new episodes start: the hook may start some itself (by
      ``task.reset(ids, initial_poses=...)``) and returns the others, which go on
      to the next hook; the view starts those left with the config's random draw.

    The base class changes nothing. One instance serves one view (it holds that
    view's per-fleet state).
    """

    _task: FormationTask | None = None

    def bind(self, task: FormationTask) -> None:
        """Attach to the view's task; a hook already serving another view is refused."""
        if self._task is not None and self._task is not task:
            raise ValueError(f"episode_hooks: this {type(self).__name__} already serves another view; "
                             "give each view its own")
        self._task = task

    def on_reset(self, seed: int | None) -> None:
        """The view's ``reset()`` with the run's seed (``None`` unseeded): every fleet starts a new episode."""

    def truncate(self, terminated: np.ndarray, truncated: np.ndarray) -> np.ndarray:
        """``truncated`` ``(B,)`` bool after this step, with any fleet this hook ends now added."""
        return truncated

    def autoreset(self, fleets: np.ndarray) -> np.ndarray:
        """Start new episodes in some of ``fleets`` (indices) if the hook wants; returns those it left."""
        return fleets


class _TaskVecEnv(VecEnv):
    """Shared machinery: a task of ``n_fleets`` fleets, same-step autoreset, SB3 bookkeeping."""

    per_follower = False

    def __init__(self, n_fleets: int, config: CascadeFormationConfig | None = None, *,
                 episode_hooks: Sequence[EpisodeHooks] = (), **kwargs: Any) -> None:
        if not isinstance(n_fleets, (int, np.integer)) or isinstance(n_fleets, bool) or n_fleets < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {n_fleets!r}")
        check_keywords(f"{type(self).__name__}.__init__", kwargs, ("num_envs", "config", "episode_hooks"))
        if isinstance(episode_hooks, EpisodeHooks):
            episode_hooks = (episode_hooks,)
        if not isinstance(episode_hooks, (list, tuple)) or not all(isinstance(h, EpisodeHooks) for h in episode_hooks):
            raise ValueError(f"episode_hooks must be a sequence of EpisodeHooks, got {episode_hooks!r}")
        self.config = CascadeFormationConfig.from_kwargs(config, **kwargs)
        self.task = FormationTask(self.config, int(n_fleets))
        self.episode_hooks: tuple[EpisodeHooks, ...] = tuple(episode_hooks)
        for hook in self.episode_hooks:
            hook.bind(self.task)
        self.n_fleets = int(n_fleets)
        n, d = self.config.n_followers, self.task.obs_dim
        if self.per_follower:
            obs_space = spaces.Box(-OBS_CLIP, OBS_CLIP, (d,), np.float32)
            act_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
            num_envs = self.n_fleets * n
        else:
            obs_space = spaces.Box(-OBS_CLIP, OBS_CLIP, (n * d,), np.float32)
            act_space = spaces.Box(-1.0, 1.0, (2 * n,), np.float32)
            num_envs = self.n_fleets
        self.render_mode = None
        super().__init__(num_envs, obs_space, act_space)
        self._actions: np.ndarray | None = None
        self._has_reset = False

    # -- shape adapters ----------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        obs = self.task.observe()
        return obs.reshape(self.num_envs, -1)

    def _fleet_actions(self, actions: np.ndarray) -> np.ndarray:
        return actions.reshape(self.n_fleets, self.config.n_followers, 2)

    def _per_slot(self, fleet_values: np.ndarray) -> np.ndarray:
        return np.repeat(fleet_values, self.config.n_followers) if self.per_follower else fleet_values

    def _rewards(self, reward: np.ndarray) -> np.ndarray:
        return reward.reshape(-1) if self.per_follower else reward.mean(axis=1)

    # -- VecEnv API ---------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """SB3's ``seed``: slot ``i`` starts its next episode from ``seed + i``; ``seed`` is None or an int >= 0."""
        return super().seed(check_seed(seed))

    def reset(self) -> np.ndarray:
        if not self.per_follower:
            seeds = list(self._seeds)
        else:
            # SB3's seed(s) gives slot i the seed s + i; fleet b takes s + b, so that it
            # starts as CascadeFormation-v1 reset(seed=s + b), like the centralized view.
            first = self._seeds[0]
            seeds = [None if first is None else first + b for b in range(self.n_fleets)]
        self.task.reset(seeds=seeds)
        for hook in self.episode_hooks:
            hook.on_reset(self._seeds[0])
        self._reset_seeds()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._has_reset = True
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        if not self._has_reset:
            raise ResetNeeded("step() called before reset(): call reset() first to start the episodes")
        self._actions = check_batched_action(actions, (self.num_envs,) + self.action_space.shape,
                                             dtype=self.task.dtype)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        reward, terminated, truncated = self.task.step(self._fleet_actions(self._actions))
        self._actions = None
        for hook in self.episode_hooks:
            truncated = hook.truncate(terminated, truncated)
        done_fleet = terminated | truncated
        obs = self._obs()
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        done_fleets = np.flatnonzero(done_fleet)
        if len(done_fleets):
            n = self.config.n_followers if self.per_follower else 1
            for b in done_fleets:  # only the fleets whose episode ended this step
                info = self.task.episode_info(int(b))
                for slot in range(b * n, (b + 1) * n):
                    infos[slot] = {**info, "terminal_observation": obs[slot].copy(),
                                   "TimeLimit.truncated": bool(truncated[b] and not terminated[b]),
                                   "episode_end": True}
            self._autoreset(done_fleets)
            obs = self._obs()
        return obs, self._rewards(reward).astype(np.float32), self._per_slot(done_fleet), infos

    def _autoreset(self, fleets: np.ndarray) -> None:
        """New episodes in ``fleets``: each hook may start some; the config's random draw starts the rest."""
        for hook in self.episode_hooks:
            fleets = hook.autoreset(fleets)
        if len(fleets):
            self.task.reset(fleets)

    def close(self) -> None:
        return None

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list:
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]

    def _indices(self, indices: Any) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices


class FormationVecEnv(_TaskVecEnv):
    """``num_envs`` centralized ``CascadeFormation-v1`` envs for SB3, stepped as one batch."""

    def __init__(self, num_envs: int, config: CascadeFormationConfig | None = None, **kwargs: Any) -> None:
        super().__init__(num_envs, config, **kwargs)


class FollowerVecEnv(_TaskVecEnv):
    """Parameter sharing for SB3: ``n_fleets`` fleets, one SB3 slot per (fleet, follower).

    Slot ``b N + j`` is follower ``j`` of fleet ``b``; its observation is the
    agent's of the PettingZoo env, its reward the agent's, and all slots of a
    fleet end (and reset) together.
    """

    per_follower = True

    def __init__(self, n_fleets: int, config: CascadeFormationConfig | None = None, **kwargs: Any) -> None:
        super().__init__(n_fleets, config, **kwargs)
