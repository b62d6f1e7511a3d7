"""A native Gymnasium ``VectorEnv``: B fleets stepped together by whole-array numpy.

``gym.make_vec("CascadeFormation-v0", num_envs=B, vectorization_mode="vector_entry_point")``
builds :class:`CascadeFormationVectorEnv`. Each sub-env is exactly the single
``CascadeFormation-v0`` env (same task code, same seeding: sub-env ``i`` of
``reset(seed=s)`` starts as ``gym.make(...).reset(seed=s + i)``).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .core._numpy import as_float
from .core.config import CascadeFormationConfig
from .core.task import OBS_CLIP, FormationTask

__all__ = ["CascadeFormationVectorEnv", "check_batched_action"]


def check_batched_action(action: Any, shape: tuple[int, ...], what: str = "actions",
                         dtype: np.dtype | type = np.float64) -> np.ndarray:
    """``action`` as ``dtype`` of ``shape``; a wrong shape or NaN/inf raises ValueError saying where.

    Finiteness is checked before the cast to ``dtype``, in the input's float type.
    """
    try:
        arr = as_float(action)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be numeric of shape {shape}, got {type(action).__name__}") from exc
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


class CascadeFormationVectorEnv(VectorEnv):
    """``num_envs`` copies of ``CascadeFormation-v0`` on one batched :class:`FormationTask`.

    Observations ``(B, N D)`` float32, actions ``(B, 2 N)``, rewards ``(B,)`` (the
    mean over followers, of the config's ``dtype``: float64 unless ``dtype="float32"``),
    as the single env. ``autoreset_mode`` is gymnasium 1.x's
    ``NEXT_STEP`` by default (the step after an episode ends resets that sub-env
    and ignores its action, returning reward 0) or ``SAME_STEP`` (the sub-env is
    reset within the step that ended it; its last observation and info are in
    ``infos["final_obs"]`` and ``infos["final_info"]``, masked by ``"_final_obs"``).

    ``infos`` holds, per sub-env, the fleet-wide figures of the single env's
    ``info`` (``success``, ``collided``, ``mean_formation_error_m``,
    ``min_pair_distance_m``, ``time_s``) as arrays.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, config: CascadeFormationConfig | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 max_episode_steps: int | None = None, render_mode: str | None = None, **kwargs: Any) -> None:
        self._renderer = None  # first: VectorEnv.__del__ closes even an env whose construction failed
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.config = CascadeFormationConfig.from_kwargs(config, **kwargs)
        mode = AutoresetMode(autoreset_mode)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {mode}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array' for the vector env, got {render_mode!r}")
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.render_mode = render_mode
        self.num_envs = int(num_envs)
        self.max_steps = self.config.max_steps if max_episode_steps is None else min(int(max_episode_steps),
                                                                                    self.config.max_steps)
        self.task = FormationTask(self.config, self.num_envs)
        n = self.config.n_followers
        self.single_observation_space = spaces.Box(-OBS_CLIP, OBS_CLIP, (n * self.task.obs_dim,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2 * n,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    # -- gymnasium API -----------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed: expected an int or {self.num_envs} seeds, got {len(seeds)}")
        options = options or {}
        ids = np.arange(self.num_envs)
        if "reset_mask" in options:
            ids = np.flatnonzero(np.asarray(options["reset_mask"], dtype=bool))
            seeds = [seeds[i] for i in ids]
        self.task.reset(ids, seeds=seeds, initial_poses=options.get("initial_poses"))
        self._needs_reset[ids] = False
        return self._obs(), self._infos()

    def step(self, actions):
        n = self.config.n_followers
        act = check_batched_action(actions, (self.num_envs, 2 * n), dtype=self.task.dtype).reshape(self.num_envs, n, 2)
        task = self.task
        if self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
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
        infos = self._infos()
        if len(done):
            final_obs = self._obs()
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[done] = True
            infos["final_obs"] = final_obs
            infos["_final_obs"] = mask
            infos["final_info"] = {k: v.copy() for k, v in infos.items() if not k.startswith(("final", "_final"))}
            infos["_final_info"] = mask
            task.reset(done)
        return self._obs(), reward.mean(axis=1), terminated, truncated, infos

    def _obs(self) -> np.ndarray:
        return self.task.observe().reshape(self.num_envs, -1)

    def _infos(self) -> dict:
        task = self.task
        success = task.in_formation.all(axis=1) & ~task.collided
        return {
            "success": success,
            "collided": task.collided.copy(),
            "mean_formation_error_m": task.pos_err_m.mean(axis=1),
            "time_s": task.fleet.time_s,
        }

    def render(self):
        """The first sub-env's frame (``rgb_array``)."""
        if self.render_mode is None:
            return None
        if self._renderer is None:
            from .rendering import FleetRenderer

            self._renderer = FleetRenderer(self.config, self.metadata["render_fps"])
        return self._renderer.draw(self.task, 0, None)

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
