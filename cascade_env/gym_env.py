"""Cascade formation as one centralized Gymnasium env (``CascadeFormation-v1``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .core.config import CascadeFormationConfig
from .core.task import OBS_CLIP
from .single import RENDER_MODES, ResetNeeded, SingleFleetView, check_action, check_seed, real_array

__all__ = ["CascadeFormationEnv"]


class CascadeFormationEnv(SingleFleetView, gym.Env):
    """All followers of the formation task as one agent: the centralized view.

    The same task as :class:`cascade_env.cascade_formation_v1.raw_env` (its
    docstring tables each agent's observation and reward), with the followers'
    observations and actions concatenated in index order.

    ## Action Space

    ``Box(-1, 1, (2 N,), float32)``: ``[a_v_0, a_omega_0, a_v_1, ...]``, each pair
    scaled to ``(v, omega)`` by ``(v_max_m_s, omega_max_rad_s)``. Out-of-range values
    are clipped; NaN or inf raises ``ValueError`` naming the follower.

    ## Observation Space

    ``Box(-10, 10, (N D,), float32)``: follower 0's observation, then follower 1's, ...

    ## Rewards

    The mean over followers of their per-agent rewards.

    ## Starting State

    As the parallel env; ``reset(options={"initial_poses": (N, 3) array})`` sets it, and
    ``reset(options={"variant": v})`` the formation and path of a config with variants.

    ## Episode End

    Terminated when two bodies overlap (``terminate_on_collision``), truncated
    at ``max_steps``.

    ## Info

    The same keys at ``reset()`` and at every step, every value a finite numpy
    array or scalar (what TorchRL, Minari and Tianshou store as they are):

    | key                        | value                                                            |
    |----------------------------|------------------------------------------------------------------|
    | ``formation_error_m``      | ``(N,)`` float, each follower's distance to its slot             |
    | ``heading_error_rad``      | ``(N,)`` float, ``|theta_e|`` to its slot's reference heading    |
    | ``in_formation``           | ``(N,)`` bool, within both formation tolerances                  |
    | ``clearance_contacts``     | ``(N,)`` int64, robots within ``2 clearance_radius_m``           |
    | ``body_collision``         | ``(N,)`` bool, its body overlaps another now                     |
    | ``time_s``                 | float64, time since the episode's start                          |
    | ``mean_formation_error_m`` | float64, the followers' mean distance to their slots             |
    | ``min_pair_distance_m``    | float64, least distance between two robots now                   |
    | ``collided``               | bool, two bodies overlapped in this episode so far               |
    | ``success``                | bool, every follower in formation and no collision (the          |
    |                            | episode's outcome at its last step)                              |
    | ``formation_reached``      | bool, every follower in formation now, without a break           |
    |                            | since ``time_to_formation_s``                                    |
    | ``time_to_formation_s``    | float64, when that began; ``-1.0`` while                         |
    |                            | ``formation_reached`` is False (a finite sentinel, not ``None``) |

    The per-follower floats are of the config's ``dtype``; see
    :meth:`~cascade_env.core.task.FormationTask.step_info` and
    :meth:`~cascade_env.core.task.FormationTask.episode_info`.

    ## Arguments

    ``gym.make("CascadeFormation-v1", n_followers=8, formation="wedge")``: any field
    of :class:`~cascade_env.core.config.CascadeFormationConfig` as a keyword, or
    ``config=``; and ``render_mode``. Any other keyword raises ``TypeError``
    in Python's own wording (``__init__() got an unexpected keyword argument
    'frameskip'``), naming the accepted fields, so that wrappers which probe
    for optional arguments (TorchRL's ``GymEnv`` tries ``frameskip``) fall back.
    The env truncates its episodes itself at
    ``max_steps`` (the id is registered without a ``TimeLimit``); a
    ``max_episode_steps=`` given to ``gym.make`` adds one, which can only cut
    episodes shorter. Stepping or rendering before the first ``reset()``
    raises ``ResetNeeded``, and so does stepping after the episode ended
    (terminated or truncated) until the next ``reset()``: the PettingZoo view
    refuses it too (a ``RuntimeError`` both). Gymnasium's autoreset vector
    envs and wrappers reset before stepping again, as they must.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": SingleFleetView.metadata_render_fps}

    def __init__(self, config: CascadeFormationConfig | None = None, render_mode: str | None = None,
                 **kwargs: Any) -> None:
        self._init_view(config, render_mode, kwargs)
        n = self.config.n_followers
        self.observation_space = spaces.Box(-OBS_CLIP, OBS_CLIP, (n * self.task.obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2 * n,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)  # before gymnasium's own seeding, which takes True for 1
        super().reset(seed=seed)
        if seed is None and self.task._rngs[0] is None:
            seed = int(self.np_random.integers(2**63 - 1))
        self._reset_task(seed, options)
        self._episode_over = False
        return self.task.observe()[0].reshape(-1), self._info()

    def step(self, action):
        self._check_reset("step()")
        if getattr(self, "_episode_over", False):
            raise ResetNeeded("step() called on a finished episode (it terminated or was truncated); call reset() "
                              "first")
        n = self.config.n_followers
        flat = real_array(action, "action", (2 * n,)).astype(np.float64, copy=False)
        if flat.shape != (2 * n,):
            raise ValueError(f"action must have shape ({2 * n},) (2 per follower), got shape {flat.shape}")
        pairs = flat.reshape(n, 2)
        bad = ~np.isfinite(pairs).all(axis=1)
        if bad.any():
            check_action(f"follower_{int(np.argmax(bad))}", pairs[int(np.argmax(bad))])
        reward, terminated, truncated = self.task.step(pairs[None])
        self._episode_over = bool(terminated[0] or truncated[0])
        self._after_step()
        obs = self.task.observe()[0].reshape(-1)
        return obs, float(reward[0].mean()), bool(terminated[0]), bool(truncated[0]), self._info()

    def _info(self) -> dict:
        info = self.task.step_info(0)
        info.update(self.task.episode_info(0))
        return info

    def state(self) -> np.ndarray:
        """Global state for centralized critics (as the parallel env's ``state()``)."""
        return self.task.state()[0]
