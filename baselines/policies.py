"""The strategies as policies for every env of this project.

The hand-designed controllers need the fleet's true state (positions of all
robots, the leader's trajectory, the slot assignment), which a learned policy
sees only through its observation. A :class:`StrategyPolicy` is therefore built
*on an env* and reads that env's :class:`~cascade_env.core.task.FormationTask`
(``env.unwrapped.task``) directly: the ``observation`` passed to
:meth:`StrategyPolicy.predict` is accepted for SB3 compatibility and ignored.

Its per-episode plan (the cascade's platoons and P.O.P's) is made when it sees a
new episode (``fleet.episode_id`` changed): the P.O.P's are the task's plan,
handed over by :meth:`~cascade_env.core.task.FormationTask.plan` (the one a learner
observes with ``observe_plan``), and kept by the strategy; the policy writes
nothing into the task but what the renderer shows (:meth:`FormationTask.show
<cascade_env.core.task.FormationTask.show>`: the modes and the P.O.P spots).
Its modes advance once per env step: calling it twice on the same step returns
the same actions, so it can label states visited by another policy (DAgger) as
long as it is asked once per step along that trajectory. Actions are in the env's normalized action space:
:meth:`StrategyPolicy.actions` in the core's dtype (float64 by default), with which
the env reproduces the core's trajectory to rounding; ``predict`` and ``__call__``
in the action space's float32.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cascade_env.core.modes import mode_name
from cascade_env.core.task import FormationTask

from .strategies import CascadeStrategy, make_strategy

__all__ = ["StrategyPolicy", "expert_policy", "find_task"]


def find_task(env: Any) -> FormationTask:
    """The :class:`FormationTask` behind any env of this project (wrapped or not), or ``env`` if it is one."""
    if isinstance(env, FormationTask):
        return env
    for candidate in (env, getattr(env, "unwrapped", None)):
        task = getattr(candidate, "task", None)
        if isinstance(task, FormationTask):
            return task
    inner = getattr(env, "env", None) or getattr(env, "venv", None)
    if inner is not None and inner is not env:
        return find_task(inner)
    raise TypeError(f"{type(env).__name__} is not a cascade-formation env (no FormationTask found)")


class StrategyPolicy:
    """A batched strategy (``cascade``, ``hybrid`` or ``vr``) driving an env of this project.

    Args:
        env: the env it drives: the PettingZoo parallel env, the gym env, a vector env, or a bare
            :class:`~cascade_env.core.task.FormationTask`.
        strategy: ``"cascade"`` (the expert), ``"hybrid"`` or ``"vr"``.
        **strategy_kwargs: passed to the strategy's constructor (gains, P.O.P settings).
    """

    def __init__(self, env: Any, strategy: str = "cascade", **strategy_kwargs: Any) -> None:
        self.task = find_task(env)
        # Vector envs (gymnasium's or SB3's) take (B, 2N) actions even for B = 1.
        self._vector = hasattr(env, "num_envs")
        self.name = strategy
        self.strategy = make_strategy(strategy, self.task.config, **strategy_kwargs)
        # The cascade with the default P.O.P settings follows the task's plan; other settings plan their own.
        self._task_plan = isinstance(self.strategy, CascadeStrategy) and self.strategy.plans_as_task
        b = self.task.batch_size
        self._seen_episode = np.zeros(b, dtype=np.int64)
        self._key: tuple | None = None
        limits = self.task.config
        self._action = np.zeros((b, limits.n_followers, 2), dtype=limits.float_dtype)
        self._limit = np.array([limits.v_max_m_s, limits.omega_max_rad_s], dtype=limits.float_dtype)

    def actions(self) -> np.ndarray:
        """Normalized actions ``(B, N, 2)`` for the current state of every env."""
        fleet = self.task.fleet
        fresh = fleet.episode_id != self._seen_episode
        if fresh.any():
            if self._task_plan:
                # The task's own plan, the one it observes: the expert follows what a learner sees.
                self.strategy.reset(fleet, fresh, pop_xy=self.task.plan(fresh))
            else:
                self.strategy.reset(fleet, fresh)
            self._seen_episode = fleet.episode_id.copy()
            self._key = None
        key = (fleet.step_count.tobytes(), fleet.episode_id.tobytes())
        if key != self._key:
            self._action = self.strategy.act(fleet) / self._limit
            self._key = key
            self.task.show(self.strategy.display_mode, getattr(self.strategy, "pop_xy", None))
        return self._action.copy()

    @property
    def mode(self) -> np.ndarray:
        """Each follower's current mode ``(B, N)``: the law that made its action (``modes.RECORDED_MODES``)."""
        return self.strategy.mode

    @property
    def display_mode(self) -> np.ndarray:
        """``(B, N)``: :attr:`mode` refined by its sub-state (turning round, approach, detour, squeeze)."""
        return self.strategy.display_mode

    def info(self, b: int = 0) -> dict[str, np.ndarray | tuple[str, ...]]:
        """What the expert is doing in env ``b``, for an env's ``info``: ``mode`` ``(N,)`` int8 and its names.

        ``mode`` is :attr:`display_mode` (every sub-state a mode of its own), ``mode_name``
        the name of each (:func:`~cascade_env.core.modes.mode_name`, ``"none"`` before the
        policy has acted).
        """
        shown = self.strategy.display_mode
        mode = shown[b].copy() if len(shown) else np.full(self.task.config.n_followers, -1, dtype=np.int8)
        return {"mode": mode, "mode_name": tuple(mode_name(m) for m in mode)}

    def predict(self, observation: Any = None, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """SB3-style: the action for the gym env ``(2 N,)``, or ``(B, 2 N)`` for a vector env of B.

        In the action space's dtype, float32, so that ``action_space.contains(action)``
        holds and clients that check it (Minari's ``DataCollector``, replay buffers
        with the space's dtype) take the expert's actions as they are. The
        strategy computes in the core's dtype (:meth:`actions`, float64 by
        default); an env stepped with these float32 actions follows the core's
        own simulation to float32 rounding of the actions, not bitwise: where a
        bitwise reproduction is wanted, step with :meth:`actions`.
        """
        act = self.actions().astype(np.float32)
        return (act.reshape(act.shape[0], -1) if self._vector else act.reshape(-1)), None

    def __call__(self, observations: Any = None) -> dict[str, np.ndarray]:
        """For the PettingZoo parallel env: ``{agent: action}`` for its live agents, float32 ``(2,)`` each.

        In the agents' action space's dtype, as :meth:`predict` (which says why,
        and what that means for reproducing the core's simulation).
        """
        act = self.actions()[0].astype(np.float32)
        return {f"follower_{j}": act[j] for j in range(act.shape[0])}


def expert_policy(env: Any, **kwargs: Any) -> StrategyPolicy:
    """The cascade formation controller as the expert of ``env``."""
    return StrategyPolicy(env, "cascade", **kwargs)
