"""A native Gymnasium ``VectorEnv``: B fleets stepped together by whole-array numpy.

``gym.make_vec("CascadeFormation-v1", num_envs=B, vectorization_mode="vector_entry_point")``
builds :class:`CascadeFormationVectorEnv`. Each sub-env is exactly the single
``CascadeFormation-v1`` env (same task code, same seeding: sub-env ``i`` of
``reset(seed=s)`` starts as ``gym.make(...).reset(seed=s + i)``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .core._numpy import as_float
from .core.config import CascadeFormationConfig
from .core.task import OBS_CLIP, FormationTask
from .single import (
    RESET_OPTIONS,
    CopiesWithoutRenderer,
    ResetNeeded,
    check_keywords,
    check_options,
    check_seed,
    real_array,
    reset_task,
)

__all__ = ["CascadeFormationVectorEnv", "check_batched_action", "check_seeds", "check_reset_mask"]

VECTOR_RESET_OPTIONS = RESET_OPTIONS + ("reset_mask",)


def check_batched_action(action: Any, shape: tuple[int, ...], what: str = "actions",
                         dtype: np.dtype | type = np.float64) -> np.ndarray:
    """``action`` as ``dtype`` of ``shape``; a wrong shape, NaN/inf or non-numbers raise ValueError saying where.

    Finiteness is checked before the cast to ``dtype``, in the input's float type.
    """
    arr = as_float(real_array(action, what, shape))
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        where = np.unravel_index(int(np.argmax(bad)), shape)
        raise ValueError(f"{what} hold NaN or inf, first at index {tuple(int(i) for i in where)}")
    if arr.dtype != dtype:
        with np.errstate(over="ignore"):  # a finite value past float32's range: inf, which steps clip to +-1
            arr = arr.astype(dtype)
    return arr


def check_seeds(seed: Any, num_envs: int) -> list[int | None]:
    """A vector ``reset``'s ``seed`` as one per env: ``None``, an int ``s`` (env ``i`` gets ``s + i``) or a sequence.

    Each seed is ``None`` or an integer >= 0 (:func:`~cascade_env.single.check_seed`);
    anything else raises TypeError or ValueError naming ``seed``.
    """
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
        first = check_seed(seed)
        return [first + i for i in range(num_envs)]
    if isinstance(seed, (str, bytes, dict)) or not isinstance(seed, (Sequence, np.ndarray)):
        raise TypeError(f"seed must be None or an integer >= 0, or a sequence of {num_envs} of them, "
                        f"got {seed!r} ({type(seed).__name__})")
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ValueError(f"seed: expected an integer >= 0 or {num_envs} seeds, got {len(seeds)}")
    return [check_seed(s, f"seed[{i}]") for i, s in enumerate(seeds)]


def check_reset_mask(mask: Any, num_envs: int) -> np.ndarray:
    """``reset_mask`` as the indices of the envs to reset; it must be a bool array of shape ``(num_envs,)``.

    Gymnasium's convention (``SyncVectorEnv``, ``AsyncVectorEnv``): ``True`` where an
    env resets. An index array (``[0, 2]``) or a 0/1 int array would read as
    something else, so any other dtype or shape raises ValueError naming it.
    """
    arr = np.asarray(mask) if isinstance(mask, (np.ndarray, list, tuple)) else None
    if arr is None or arr.dtype != np.bool_ or arr.shape != (num_envs,):
        got = (f"{type(mask).__name__}" if arr is None else f"dtype {arr.dtype} of shape {arr.shape}")
        raise ValueError(f"reset_mask must be a bool array of shape ({num_envs},) (True: reset that env), got {got}")
    return np.flatnonzero(arr)


class CascadeFormationVectorEnv(CopiesWithoutRenderer, VectorEnv):
    """``num_envs`` copies of ``CascadeFormation-v1`` on one batched :class:`FormationTask`.

    Observations ``(B, N D)`` float32, actions ``(B, 2 N)``, rewards ``(B,)`` (the
    mean over followers, of the config's ``dtype``: float64 unless ``dtype="float32"``),
    as the single env. ``autoreset_mode`` (an attribute, and in ``metadata``) is
    gymnasium 1.x's ``NEXT_STEP`` by default (the step after an episode ends
    resets that sub-env and ignores its action, returning reward 0),
    or ``SAME_STEP`` (the sub-env is reset within the step that ended it; its
    last observation and info are in ``infos["final_obs"]`` and
    ``infos["final_info"]``, masked by ``"_final_obs"``; the step's own info is
    the new episode's there, as gymnasium's ``SyncVectorEnv`` has it): TorchRL's
    ``GymWrapper`` takes ``SAME_STEP``.

    ``infos`` holds every key of the single env's ``info`` (see its table,
    :class:`~cascade_env.gym_env.CascadeFormationEnv`) at reset and at every
    step, batched: per-follower figures ``(B, N)``, fleet-wide ones ``(B,)``,
    all finite numpy arrays (``time_to_formation_s`` is ``-1.0`` where
    ``formation_reached`` is False). Unknown keyword arguments raise
    ``TypeError`` in Python's wording, as the single env's.

    Episodes are truncated at the config's ``max_steps``, or at
    ``max_episode_steps`` (an integer >= 1) where that is smaller.
    ``reset(options={"reset_mask": m})`` resets only the envs where the bool
    array ``m`` of shape ``(num_envs,)`` is ``True`` (``initial_poses`` then holds
    one fleet of poses per such env, and ``variant``, for a config with formation
    or path variants, one variant index per such env); stepping or rendering before
    every env was reset once raises ``ResetNeeded``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, config: CascadeFormationConfig | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 max_episode_steps: int | None = None, render_mode: str | None = None, **kwargs: Any) -> None:
        self._renderer = None  # first: VectorEnv.__del__ closes even an env whose construction failed
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        check_keywords(f"{type(self).__name__}.__init__", kwargs,
                       ("num_envs", "config", "autoreset_mode", "max_episode_steps", "render_mode"))
        self.config = CascadeFormationConfig.from_kwargs(config, **kwargs)
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be NEXT_STEP or SAME_STEP (an AutoresetMode or its value, "
                             f"'NextStep' or 'SameStep'), got {autoreset_mode!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array' for the vector env, got {render_mode!r}")
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.render_mode = render_mode
        self.num_envs = int(num_envs)
        if max_episode_steps is not None and (isinstance(max_episode_steps, (bool, np.bool_))
                                              or not isinstance(max_episode_steps, (int, np.integer))
                                              or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be None or an integer >= 1 (steps per episode), "
                             f"got {max_episode_steps!r}")
        self.max_steps = self.config.max_steps if max_episode_steps is None else min(int(max_episode_steps),
                                                                                    self.config.max_steps)
        self.task = FormationTask(self.config, self.num_envs)
        n = self.config.n_followers
        self.single_observation_space = spaces.Box(-OBS_CLIP, OBS_CLIP, (n * self.task.obs_dim,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2 * n,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)
        self._has_reset = np.zeros(self.num_envs, dtype=bool)  # each env once at least: it has an episode

    # -- gymnasium API -----------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        seeds = check_seeds(seed, self.num_envs)
        options = check_options(options, VECTOR_RESET_OPTIONS)
        ids = np.arange(self.num_envs)
        if options.get("reset_mask") is not None:
            ids = check_reset_mask(options["reset_mask"], self.num_envs)
            seeds = [seeds[i] for i in ids]
        poses = options.get("initial_poses")
        if poses is not None:
            poses = real_array(poses, "initial_poses", (len(ids), self.config.n_followers, 3)).astype(np.float64)
        variants = options.get("variant")
        if variants is not None:  # one per env reset; the task names the accepted range
            variants = np.asarray(variants).reshape(-1) if np.ndim(variants) <= 1 else np.asarray(variants)
        reset_task(self.task, ids, seeds, poses, variants)
        self._needs_reset[ids] = False
        self._has_reset[ids] = True
        return self._obs(), self._infos()

    @property
    def autoreset_mode(self) -> AutoresetMode:
        """How sub-envs whose episode ended start the next: ``NEXT_STEP`` or ``SAME_STEP``.

        The attribute gymnasium's own vector envs have (TorchRL reads it);
        ``metadata["autoreset_mode"]`` holds the same.
        """
        return self.metadata["autoreset_mode"]

    def _check_reset(self, call: str) -> None:
        if not self._has_reset.all():
            never = np.flatnonzero(~self._has_reset)
            raise ResetNeeded(f"{call} called before reset(): env(s) {never.tolist()[:8]}"
                              f"{' ...' if len(never) > 8 else ''} have no episode yet; call reset() first")

    def step(self, actions):
        self._check_reset("step()")
        n = self.config.n_followers
        act = check_batched_action(actions, (self.num_envs, 2 * n), dtype=self.task.dtype).reshape(self.num_envs, n, 2)
        task = self.task
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            resetting = np.flatnonzero(self._needs_reset)
            reward, terminated, truncated = task.step(act)
            if len(resetting):
                task.reset(resetting)
                reward[resetting] = 0.0
                terminated[resetting] = False
            truncated = truncated | (task.fleet.step_count >= self.max_steps)
            truncated &= ~terminated
            if len(resetting):
                truncated[resetting] = False
            self._needs_reset = terminated | truncated
            return self._obs(), reward.mean(axis=1), terminated, truncated, self._infos()
        reward, terminated, truncated = task.step(act)
        truncated = (truncated | (task.fleet.step_count >= self.max_steps)) & ~terminated
        done = np.flatnonzero(terminated | truncated)
        if not len(done):
            return self._obs(), reward.mean(axis=1), terminated, truncated, self._infos()
        # The ended episodes' last observation and info, then the new episodes' (as gymnasium's
        # SyncVectorEnv: the step's info is the reset's where a sub-env reset).
        final_obs, final_info = self._obs(), self._infos()
        task.reset(done)
        infos = self._infos()
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[done] = True
        infos.update(final_obs=final_obs, _final_obs=mask, final_info=final_info, _final_info=mask)
        return self._obs(), reward.mean(axis=1), terminated, truncated, infos

    def _obs(self) -> np.ndarray:
        return self.task.observe().reshape(self.num_envs, -1)

    def _infos(self) -> dict:
        # The single env's info, batched: (B, N) per-follower arrays and (B,) fleet-wide ones.
        everyone = slice(None)
        return {**self.task.step_info(everyone), **self.task.episode_info(everyone)}

    def render(self):
        """The first sub-env's frame (``rgb_array``)."""
        if self.render_mode is None:
            return None
        self._check_reset("render()")
        if self._renderer is None:
            from .rendering import FleetRenderer

            self._renderer = FleetRenderer(self.config, self.metadata["render_fps"])
        return self._renderer.draw(self.task, 0, None)

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
