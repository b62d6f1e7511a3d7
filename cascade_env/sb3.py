"""stable-baselines3 ``VecEnv`` views of one batched task (needs the ``train`` extra).

* :class:`FormationVecEnv`: ``num_envs`` centralized envs (as ``CascadeFormation-v0``)
  in one process, so PPO trains on B fleets with whole-array stepping.
* :class:`FollowerVecEnv`: parameter sharing. Every (env, follower) pair is one
  SB3 slot (``num_envs = B N``), each with its own observation ``(D,)``, action
  ``(2,)`` and reward: what SuperSuit's ``pettingzoo_env_to_vec_env_v1`` does for
  one env, without a Python loop per env or per agent.

Both reset a sub-env within the step that ended it (SB3's convention): the last
observation is in ``infos[i]["terminal_observation"]`` and truncation in
``infos[i]["TimeLimit.truncated"]``. Sub-env ``i`` of a run seeded ``s`` starts
as ``CascadeFormation-v0`` with ``reset(seed=s + i)``.

``stagger_first_episodes=True`` truncates fleet ``b``'s first episode after
``round(max_steps (b + 1) / B)`` steps, so that the fleets' episodes, which would
otherwise all run in lockstep where nothing terminates them, cover every phase
of an episode in each rollout (a critic fitted to one phase at a time explains
little); every later episode is a full one.

``start_pool`` (initial follower poses ``(k, N, 3)``, world frame, as
``FormationTask.reset(initial_poses=...)`` takes them) with
``start_pool_fraction`` ``p`` starts each episode that autoresets, with
probability ``p``, from a pose set drawn uniformly from the pool instead of the
config's random draw: rare starting situations (those a policy failed from, for
the PPO fine-tune) seen often enough to learn from. The draws come from a
generator seeded with the run's seed (``seed(s)``: ``(s, 1)``).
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

__all__ = ["FormationVecEnv", "FollowerVecEnv"]


class _TaskVecEnv(VecEnv):
    """Shared machinery: a task of ``n_fleets`` fleets, same-step autoreset, SB3 bookkeeping."""

    per_follower = False

    def __init__(self, n_fleets: int, config: CascadeFormationConfig | None = None, *,
                 stagger_first_episodes: bool = False, start_pool: np.ndarray | None = None,
                 start_pool_fraction: float = 0.0, **kwargs: Any) -> None:
        if not isinstance(n_fleets, (int, np.integer)) or isinstance(n_fleets, bool) or n_fleets < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {n_fleets!r}")
        if not isinstance(stagger_first_episodes, (bool, np.bool_)):
            raise ValueError(f"stagger_first_episodes must be True or False, got {stagger_first_episodes!r}")
        self.stagger_first_episodes = bool(stagger_first_episodes)
        check_keywords(f"{type(self).__name__}.__init__", kwargs,
                       ("num_envs", "config", "stagger_first_episodes", "start_pool", "start_pool_fraction"))
        self.config = CascadeFormationConfig.from_kwargs(config, **kwargs)
        self.task = FormationTask(self.config, int(n_fleets))
        if (isinstance(start_pool_fraction, bool) or not isinstance(start_pool_fraction, (int, float, np.floating))
                or not 0.0 <= start_pool_fraction <= 1.0):
            raise ValueError(f"start_pool_fraction must be a number in [0, 1], got {start_pool_fraction!r}")
        if start_pool is not None:
            try:
                start_pool = self.task.scenario.check_initial_poses(start_pool)
            except ValueError as exc:
                raise ValueError(f"start_pool: {exc}") from None
            if len(start_pool) == 0:
                start_pool = None
        if start_pool is None and start_pool_fraction > 0.0:
            raise ValueError(f"start_pool_fraction={start_pool_fraction} needs a non-empty start_pool")
        self.start_pool, self.start_pool_fraction = start_pool, float(start_pool_fraction)
        self._pool_rng = np.random.default_rng()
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
        # Fleet b's first episode is cut (truncated) after round(max_steps (b + 1) / B) steps.
        self._first_end = np.round(self.config.max_steps * np.arange(1, self.n_fleets + 1) / self.n_fleets)
        self._in_first = np.zeros(self.n_fleets, dtype=bool)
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
            # starts as CascadeFormation-v0 reset(seed=s + b), like the centralized view.
            first = self._seeds[0]
            seeds = [None if first is None else first + b for b in range(self.n_fleets)]
        self.task.reset(seeds=seeds)
        if self._seeds[0] is not None:
            self._pool_rng = np.random.default_rng((self._seeds[0], 1))
        self._in_first[:] = self.stagger_first_episodes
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
        if self._in_first.any():
            truncated = truncated | (self._in_first & (self.task.fleet.step_count >= self._first_end) & ~terminated)
        done_fleet = terminated | truncated
        self._in_first &= ~done_fleet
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
        """New episodes in ``fleets``: a ``start_pool_fraction`` of them from the start pool."""
        if self.start_pool is None or self.start_pool_fraction == 0.0:
            self.task.reset(fleets)
            return
        from_pool = self._pool_rng.random(len(fleets)) < self.start_pool_fraction
        if from_pool.any():
            picks = self._pool_rng.integers(len(self.start_pool), size=int(from_pool.sum()))
            self.task.reset(fleets[from_pool], initial_poses=self.start_pool[picks])
        if not from_pool.all():
            self.task.reset(fleets[~from_pool])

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
    """``num_envs`` centralized ``CascadeFormation-v0`` envs for SB3, stepped as one batch."""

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
