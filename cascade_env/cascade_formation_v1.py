"""Cascade formation as a PettingZoo parallel environment (``cascade_formation_v1``).

Laid out as PettingZoo's MPE modules: :func:`env` (AEC), :func:`parallel_env`
and :class:`raw_env`.
"""

from __future__ import annotations

from typing import Any, NoReturn

import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle, seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from .core.config import CascadeFormationConfig
from .core.task import OBS_CLIP
from .single import RENDER_MODES, SingleFleetView, check_action

__all__ = ["env", "parallel_env", "raw_env"]


class raw_env(SingleFleetView, ParallelEnv, EzPickle):
    """Followers of a leader robot reach a formation without colliding, as a PettingZoo parallel env.

    A leader (the paper's reference robot) drives a smooth trajectory; ``N``
    two-wheeled followers, the agents, must take their slots in a formation
    behind it without bodies touching. The cascade formation controller of
    Hitaka et al. is available as the expert (:mod:`baselines.policies`).

    ## Agents

    ``follower_0 ... follower_{N-1}``. The leader is driven by its trajectory and is
    not an agent. The expert ranks robots by priority, the leader first, then the
    followers by index under the default ``slot_assignment``; under ``least_squares``
    each platoon's front before its back (``Fleet.priority``).

    ## Action Space

    ``Box(-1, 1, (2,), float32)`` per agent: ``[a_v, a_omega]`` scaled to
    ``v = a_v * v_max_m_s``, ``omega = a_omega * omega_max_rad_s`` and held for
    ``dt_s`` (exact arc, zero-order hold). Out-of-range values are clipped to
    ``[-1, 1]``; an action holding NaN or inf raises ``ValueError`` naming the
    agent, and so does a dict that misses a live agent or names an unknown one.

    ## Observation Space

    ``Box(-10, 10, (D,), float32)`` per agent, in the agent's own frame, distances
    divided by ``obs_distance_scale_m`` (``s``), everything clipped to ``+-10``
    (names: :func:`cascade_env.core.task.observation_layout`):

    | index            | observation                                                           |
    |------------------|-----------------------------------------------------------------------|
    | 0, 1             | tracking error to its slot ``x_e / s``, ``y_e / s`` (paper eq. 5)     |
    | 2, 3             | the same, fine: ``tanh(x_e / f)``, ``tanh(y_e / f)``, ``f`` =         |
    |                  | ``obs_fine_scale_m`` (0.25 m)                                         |
    | 4, 5             | ``sin theta_e``, ``cos theta_e``, heading error to its slot's         |
    |                  | reference robot (the leader's heading on a straight path)             |
    | 6, 7             | leader's ``v / v_max``, ``omega / omega_max`` now                     |
    | 8, 9             | its own last action (``observe_last_action``, on by default)          |
    | 10 + 10k ... +9  | k-th nearest robot (leader included), nearest first: present (0 pads  |
    |                  | past the fleet), ``dx / s``, ``dy / s``, ``sin``/``cos`` of relative  |
    |                  | heading, its velocity in one's frame ``/ v_max`` (x, y), its          |
    |                  | ``omega / omega_max``, clearance overlap                              |
    |                  | ``clip((2 r_c - d) / (2 (r_c - r_b)), 0, 1)``, the body gap along     |
    |                  | one's heading ``clip((d - 2 r_b) / (cos b 2 (r_c - r_b)), -1, 1)``    |
    |                  | when it is ahead (bearing ``b``, ``cos b > 0``) and ``d < 2 r_c``,    |
    |                  | else 1                                                                |
    | +13              | with ``observe_plan``: P.O.P spot ``dx / s``, ``dy / s`` (with        |
    |                  | ``pop_observed="until_slot"``: 0 once within ``f`` of its slot); 1 if |
    |                  | sub-leader (heads a platoon); predecessor's (the leader for a         |
    |                  | sub-leader) ``dx / s``, ``dy / s``, ``sin``/``cos`` of relative       |
    |                  | heading, its velocity in one's frame ``/ v_max``; the slot offset to  |
    |                  | it (in its frame) ``/ s``; the VR error, predecessor minus one's      |
    |                  | virtual point (paper eq. 6), fine: ``tanh(. / f)`` (with              |
    |                  | ``plan_error="slot"``: one's slot error minus the predecessor's,      |
    |                  | zero wherever both hold their slots, on curves too)                   |
    | +2               | with ``observe_slot_motion``, last: the own slot's reference robot's  |
    |                  | speed ``/ v_max`` and turn rate ``/ omega_max`` this step             |

    ``D = 10 + 10 n_neighbours (+ 13 with observe_plan, + 2 with observe_slot_motion)``,
    2 fewer without ``observe_last_action`` (the neighbours start at 8 then). :meth:`state` gives
    the global state ``(6 (N + 1) + 3,)`` for centralized critics.

    ## Rewards

    Per agent and step, weights from the config (defaults in brackets), ``e`` the
    slot position error (m), ``theta_e`` the heading error (rad)::

        + reward_progress * (|e_before| - |e|) / (v_max dt)                [1]    closing on the slot
        + reward_proximity * exp(-|e| / 0.2 m - |theta_e| / 0.2 rad)       [1]    near the slot
        + reward_in_formation * [within formation tolerance of its slot]   [0.5]
        + reward_tolerance_margin * (1 - |e| / tol_m)+ (1 - |theta_e| / tol_rad)+  [0]  room inside it
        - reward_clearance * sum_k clip((2 r_c - d_k) / (2 (r_c - r_b)), 0, 1)  [2]  clearance intrusion
        - reward_collision * [its body overlaps another]                   [10]
        - reward_effort * |a|^2 - reward_smoothness * |a - a_prev|^2       [0.01, 0.05]
        - reward_heading_per_rad * |theta_e|                               [0.2]
        - reward_formation_per_m * |e|                                     [0]

    The default is bounded (-2 to 2.9 a step before the clearance and collision
    penalties; the slot moves, so closing can outrun v_max): the progress term sums over an
    episode to the distance closed, and the proximity term (scales
    ``reward_proximity_scale_m``, ``reward_proximity_scale_rad``) is what pays for
    the last centimetres. The heading term's slope is the same at every angle, where
    the proximity term's vanishes far from the slot's heading: without it PPO can settle
    on reversing into the slots. A distance penalty alone,
    unbounded and negative, makes ending the episode by a collision pay.

    With ``team_reward=True`` every agent gets the mean over agents.

    ## Starting State

    The leader at the origin with its trajectory's heading; followers uniform in
    ``spawn_x_range_m x spawn_y_range_m`` of the leader's frame, at least
    ``min_spawn_separation_m`` apart (leader included), headings uniform; slots
    assigned by ``slot_assignment``. ``reset(options={"initial_poses": (N, 3)})``
    sets them instead. A config with ``formation_variants`` or ``path_variants``
    first draws the episode's formation and path (its *variant*) from the seeded
    generator; ``reset(options={"variant": v})`` picks it, and every step's infos
    report it (``variant``).

    ## Episode End

    Termination (all agents): two bodies overlap, when ``terminate_on_collision``.
    Stepping or rendering before the first ``reset()`` raises ``ResetNeeded``.
    Truncation (all agents): ``max_steps`` steps (``max_cycles``, PettingZoo's
    name for it, is accepted too).

    ## Info

    ``infos[agent]`` has the same keys at ``reset()`` and at every step, every
    value a finite numpy scalar (what TorchRL's ``PettingZooWrapper``, BenchMARL,
    Minari and Tianshou store as they are): the agent's own entry of the
    per-follower metrics and the fleet-wide figures of the gym env's info table
    (:class:`cascade_env.gym_env.CascadeFormationEnv`): ``formation_error_m``,
    ``heading_error_rad`` (floats of the config's dtype), ``in_formation``,
    ``body_collision`` (bools), ``clearance_contacts`` (int64); ``time_s``,
    ``mean_formation_error_m``, ``min_pair_distance_m`` (float64), ``collided``,
    ``success`` (no body collision and every follower in formation: the
    episode's outcome at its last step), ``formation_reached`` (bools) and
    ``time_to_formation_s`` (float64: since when every follower has been in
    formation without a break; ``-1.0``, a finite sentinel, while
    ``formation_reached`` is False).

    ## Arguments

    ``config`` (a :class:`~cascade_env.core.config.CascadeFormationConfig`) and/or
    its fields as keywords (``n_followers=8, formation="wedge"``), and
    ``render_mode`` (``"rgb_array"`` or ``"human"``). ``max_cycles`` (PettingZoo's
    name, as in MPE) sets ``max_steps``, the episode's length in steps.
    ``dtype="float32"`` runs the simulation in float32 (a speed option for large
    batches: see the config); the spaces are the same either way. Any other
    keyword raises ``TypeError`` in Python's wording (``raw_env.__init__() got
    an unexpected keyword argument 'x'``), naming the accepted ones.
    :attr:`np_random` is the env's generator for wrappers' draws.
    """

    metadata = {"render_modes": list(RENDER_MODES), "name": "cascade_formation_v1", "is_parallelizable": True,
                "render_fps": SingleFleetView.metadata_render_fps}

    def __init__(self, config: CascadeFormationConfig | None = None, render_mode: str | None = None,
                 max_cycles: int | None = None, **kwargs: Any) -> None:
        EzPickle.__init__(self, config=config, render_mode=render_mode, max_cycles=max_cycles, **kwargs)
        if max_cycles is not None:
            kwargs = _with_max_cycles(max_cycles, kwargs)
        self._init_view(config, render_mode, kwargs, ("config", "render_mode", "max_cycles"))
        n = self.config.n_followers
        self.possible_agents = [f"follower_{j}" for j in range(n)]
        self.agents: list[str] = []
        self._index = {a: j for j, a in enumerate(self.possible_agents)}
        # Built once per env, one per agent, as PettingZoo's MPE does. (An lru_cache on the
        # methods would hold every env that ever asked for a space alive, in a cache of the class.)
        d = self.task.obs_dim
        self.observation_spaces = {a: spaces.Box(-OBS_CLIP, OBS_CLIP, (d,), np.float32) for a in self.possible_agents}
        self.action_spaces = {a: spaces.Box(-1.0, 1.0, (2,), np.float32) for a in self.possible_agents}
        self.state_space = spaces.Box(-OBS_CLIP, OBS_CLIP, (self.task.state_dim,), np.float32)
        self._np_random: np.random.Generator | None = None

    def observation_space(self, agent: str) -> spaces.Box:
        try:
            return self.observation_spaces[agent]
        except (KeyError, TypeError):
            self._unknown_agent(agent)

    def action_space(self, agent: str) -> spaces.Box:
        try:
            return self.action_spaces[agent]
        except (KeyError, TypeError):
            self._unknown_agent(agent)

    def _unknown_agent(self, agent: Any) -> NoReturn:
        raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    def reset(self, seed: int | None = None, options: dict | None = None):
        self._reset_task(seed, options)
        if seed is not None:
            self._np_random, _ = seeding.np_random(int(seed))
        self.agents = list(self.possible_agents)
        obs = self.task.observe()[0]
        infos = self._infos()
        return {a: obs[j] for j, a in enumerate(self.agents)}, infos

    def step(self, actions: dict):
        if not self.agents:
            self._check_reset("step()")
            raise RuntimeError("step() called on a finished episode; call reset() first")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            raise ValueError(f"actions for unknown agent(s) {unknown}; agents are {self.possible_agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for agent(s) {missing}")
        # Agents live and end together: self.agents is possible_agents until the episode ends,
        # so the stacked actions are the fleet's, in follower order.
        try:
            stacked = np.asarray([actions[a] for a in self.agents])
        except (TypeError, ValueError):
            stacked = None
        if (stacked is None or stacked.dtype.kind not in "iuf" or stacked.shape != (len(self.agents), 2)
                or not np.isfinite(stacked).all()):
            # Agent by agent, to name the one whose action is bad.
            stacked = np.stack([check_action(a, actions[a]) for a in self.agents])
        stacked = stacked.astype(np.float64, copy=False)
        reward, terminated, truncated = self.task.step(stacked[None])
        self._after_step()
        obs = self.task.observe()[0]
        agents = self.agents
        observations = {a: obs[j] for j, a in enumerate(agents)}
        rewards = dict(zip(agents, reward[0].tolist()))
        ended, cut = bool(terminated[0]), bool(truncated[0])
        terminations = {a: ended for a in agents}
        truncations = {a: cut for a in agents}
        infos = self._infos()
        if ended or cut:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    @property
    def np_random(self) -> np.random.Generator:
        """The env's own generator, as gymnasium's envs have it: ``reset(seed=s)`` seeds it (``seeding.np_random``).

        The env draws nothing from it (the initial poses come from the task's
        generator, so that wrappers drawing here do not move later episodes'
        starts); wrappers that need randomness of the env's seeding read it
        (SuperSuit's ``frame_skip_v0`` draws each step's skip count here).
        Unseeded until a reset with a seed.
        """
        if self._np_random is None:
            self._np_random, _ = seeding.np_random()
        return self._np_random

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self._np_random = value

    def _infos(self) -> dict:
        # Numpy scalars, not Python floats and bools: the same types per key at every step and
        # in every env of this project (what replay buffers infer their specs from).
        per = self.task.step_info(0)
        fleet_wide = self.task.episode_info(0)
        return {a: {**{k: v[self._index[a]] for k, v in per.items()}, **fleet_wide} for a in self.agents}

    def state(self) -> np.ndarray:
        return self.task.state()[0]


def _with_max_cycles(max_cycles: Any, kwargs: dict) -> dict:
    """``kwargs`` with ``max_steps = max_cycles`` (overriding a config's, as any keyword does)."""
    if not isinstance(max_cycles, (int, np.integer)) or isinstance(max_cycles, bool) or max_cycles < 1:
        raise ValueError(f"max_cycles must be an integer >= 1 (steps per episode), got {max_cycles!r}")
    if "max_steps" in kwargs and kwargs["max_steps"] != max_cycles:
        raise ValueError(f"max_cycles={max_cycles} and max_steps={kwargs['max_steps']!r} disagree; max_cycles "
                         "is PettingZoo's name for max_steps: give one of them")
    return {**kwargs, "max_steps": int(max_cycles)}


def parallel_env(config: CascadeFormationConfig | None = None, render_mode: str | None = None,
                 max_cycles: int | None = None, **kwargs: Any) -> raw_env:
    """The parallel env (PettingZoo's ``parallel_env``)."""
    return raw_env(config=config, render_mode=render_mode, max_cycles=max_cycles, **kwargs)


def env(config: CascadeFormationConfig | None = None, render_mode: str | None = None,
        max_cycles: int | None = None, **kwargs: Any):
    """The AEC view (PettingZoo's ``env``): ``parallel_to_aec`` of the parallel env, order enforced."""
    return parallel_to_aec(raw_env(config=config, render_mode=render_mode, max_cycles=max_cycles, **kwargs))
