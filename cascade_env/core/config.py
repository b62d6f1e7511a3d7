"""The one configuration of a scenario: a frozen, validated dataclass.

Every number carries its unit in its name. Invalid values raise ``ValueError``
naming the field and the accepted range when the config is built, so a bad
value never reaches the simulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .formations import FORMATIONS, formation_slots, validate_slots
from .slot_reference import slot_feasibility_error
from .trajectories import TRAJECTORIES, make_trajectory

__all__ = ["CascadeFormationConfig"]


def _check(name: str, value: Any, low: float, high: float = math.inf, *, low_open: bool = True,
           integer: bool = False) -> None:
    ok_type = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.number))
    if isinstance(value, bool) or not ok_type or not np.isfinite(value):
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"{name} must be {kind} {'>' if low_open else '>='} {low}, got {value!r}")
    if (value <= low if low_open else value < low) or value > high:
        lo = f"{'>' if low_open else '>='} {low}"
        hi = "" if high == math.inf else f" and <= {high}"
        raise ValueError(f"{name} must be {lo}{hi}, got {value!r}")


@dataclass(frozen=True)
class CascadeFormationConfig:
    """Scenario, robot and episode parameters shared by the core, the envs and the experts.

    Attributes:
        n_followers: number of followers N (>= 1); the leader is extra.
        formation: a name from :data:`~cascade_env.core.formations.FORMATIONS` or a
            sequence of N slot offsets ``(x_m, y_m)`` in the leader frame (x < 0 behind).
        slot_spacing_m: row and neighbour spacing of named formations.
        trajectory: leader trajectory name (``straight``, ``circle``, ``lane_change``, ``figure_eight``).
        leader_speed_m_s: leader cruise speed (> 0, below ``v_max_m_s``).
        dt_s: control period; commands are held over it (zero-order hold).
        body_radius_m: physical radius; bodies overlapping is a collision (a failure).
        clearance_radius_m: the paper's clearance circle; two circles touching is a
            detection, which triggers avoidance but is not a failure.
        v_max_m_s, omega_max_rad_s: robot limits, ``|v| <= v_max``, ``|omega| <= omega_max``.
        spawn_x_range_m, spawn_y_range_m: rectangle in the leader's initial frame from
            which followers' initial positions are drawn (headings uniform).
        spawn_separation_m: least distance between initial positions (robots and
            leader); ``None`` means ``2 * clearance_radius_m`` (no detection at start).
        max_steps: episode length in steps (truncation). ``None`` (the default) applies
            the episode-budget rule :meth:`default_max_steps`: 60 s for up to 4 followers
            and 5 s more per follower past 4, so larger teams, which organize more
            platoons over a larger area, keep the same margin.
        slot_assignment: which follower holds which slot, fixed at reset: ``"optimal"``
            (least total squared distance from the initial positions, then, within each
            platoon, the higher priority (lower index) in front, as the cascade expert
            plans) or ``"index"`` (follower j holds slot j, as the earlier hybrid work).
        formation_tolerance_m, formation_tolerance_rad: a follower is in formation when
            within both of its slot (position, and heading relative to the leader's).
        n_neighbours: K, the nearest robots (leader included) each agent observes.
        obs_distance_scale_m: observed distances are divided by it (then clipped to +-10).
        obs_fine_scale_m: the slot error is observed a second time as
            ``tanh(error / obs_fine_scale_m)``: resolution at the centimetres that
            decide success, which the coarse copy (``error / obs_distance_scale_m``)
            leaves to the last digits of a network's input.
        observe_plan: add the cascade plan (P.O.P, platoon role, predecessor's pose and
            velocity) to observations; imitating the cascade expert needs it.
        observe_last_action: observe one's own last action. A policy that sees it can
            copy it (behaviour cloning's "copycat" shortcut), so imitation is better off
            without; the smoothness reward term depends on it.
        terminate_on_collision: end the episode when two bodies overlap.
        team_reward: every agent gets the mean of the agents' rewards.
        reward_*: weights of the reward terms (see the env's docstring), all >= 0.
            The default reward is bounded and rewards closing on the slot (``reward_progress``)
            and being near it (``reward_proximity``), not distance as such: a reward of
            ``-distance`` is unbounded, and under ``terminate_on_collision`` it pays to end
            the episode by a collision (PPO learnt nothing from it in 3 M steps).
        reward_proximity_scale_m, reward_proximity_scale_rad: length and angle scales
            (> 0) of the proximity term ``exp(-|e| / scale_m - |theta_e| / scale_rad)``.
        render_size_px, render_px_per_m: frame size and zoom of ``render()``.
        dtype: floating-point type of the simulation's state and per-step arrays,
            ``"float64"`` (the default, in which every figure of the README was
            measured) or ``"float32"``: about 1.4 times the steps per second at
            4096 envs (half the memory traffic, twice the SIMD lanes; no gain for one
            env), positions within ~2e-5 m of float64's over the paper's scenario.
            Observations are float32 either way.
    """

    n_followers: int = 4
    formation: str | tuple = "grid"
    slot_spacing_m: float = 1.0
    trajectory: str = "straight"
    leader_speed_m_s: float = 0.4
    dt_s: float = 0.05
    body_radius_m: float = 0.1
    clearance_radius_m: float = 0.3
    v_max_m_s: float = 1.0
    omega_max_rad_s: float = 2.0
    spawn_x_range_m: tuple[float, float] = (-8.0, 0.0)
    spawn_y_range_m: tuple[float, float] = (-4.0, 4.0)
    spawn_separation_m: float | None = None
    max_steps: int | None = None
    slot_assignment: str = "optimal"
    formation_tolerance_m: float = 0.05
    formation_tolerance_rad: float = math.radians(5.0)
    n_neighbours: int = 3
    obs_distance_scale_m: float = 5.0
    obs_fine_scale_m: float = 0.25
    observe_plan: bool = False
    observe_last_action: bool = True
    terminate_on_collision: bool = True
    team_reward: bool = False
    reward_progress: float = 1.0
    reward_proximity: float = 1.0
    reward_proximity_scale_m: float = 0.2
    reward_proximity_scale_rad: float = 0.2
    reward_formation_per_m: float = 0.0
    reward_heading_per_rad: float = 0.2
    reward_clearance: float = 2.0
    reward_collision: float = 10.0
    reward_effort: float = 0.01
    reward_smoothness: float = 0.05
    reward_in_formation: float = 0.5
    render_size_px: int = 512
    render_px_per_m: float = 40.0
    dtype: str = "float64"
    _slots: np.ndarray = field(init=False, repr=False, compare=False)
    _max_steps_by_rule: bool = field(init=False, repr=False, compare=False, default=False)

    def __post_init__(self) -> None:
        _check("n_followers", self.n_followers, 1, 4096, low_open=False, integer=True)
        _check("slot_spacing_m", self.slot_spacing_m, 0.0)
        _check("dt_s", self.dt_s, 0.0, 1.0)
        _check("body_radius_m", self.body_radius_m, 0.0)
        _check("clearance_radius_m", self.clearance_radius_m, 0.0)
        if self.clearance_radius_m <= self.body_radius_m:
            raise ValueError(
                f"clearance_radius_m must be > body_radius_m = {self.body_radius_m}, "
                f"got {self.clearance_radius_m}"
            )
        _check("v_max_m_s", self.v_max_m_s, 0.0)
        _check("omega_max_rad_s", self.omega_max_rad_s, 0.0)
        _check("leader_speed_m_s", self.leader_speed_m_s, 0.0, self.v_max_m_s)
        if self.trajectory not in TRAJECTORIES:
            raise ValueError(f"trajectory must be one of {sorted(TRAJECTORIES)}, got {self.trajectory!r}")
        if self.max_steps is None:
            object.__setattr__(self, "_max_steps_by_rule", True)
            object.__setattr__(self, "max_steps", self.default_max_steps(self.n_followers, self.dt_s))
        _check("max_steps", self.max_steps, 1, low_open=False, integer=True)
        if self.slot_assignment not in ("optimal", "index"):
            raise ValueError(f"slot_assignment must be 'optimal' or 'index', got {self.slot_assignment!r}")
        _check("n_neighbours", self.n_neighbours, 0, 64, low_open=False, integer=True)
        _check("obs_distance_scale_m", self.obs_distance_scale_m, 0.0)
        _check("obs_fine_scale_m", self.obs_fine_scale_m, 0.0)
        for name in ("observe_plan", "observe_last_action", "terminate_on_collision", "team_reward"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        for f in fields(self):
            if f.name.startswith("reward_"):
                _check(f.name, getattr(self, f.name), 0.0, low_open=f.name.startswith("reward_proximity_scale"))
        _check("render_size_px", self.render_size_px, 16, 4096, low_open=False, integer=True)
        _check("render_px_per_m", self.render_px_per_m, 0.0)
        try:  # np.dtype(None) would be float64: None is refused with the rest
            dtype_name = None if self.dtype is None else np.dtype(self.dtype).name
        except TypeError:
            dtype_name = None
        if dtype_name not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}")
        object.__setattr__(self, "dtype", dtype_name)
        _check("formation_tolerance_m", self.formation_tolerance_m, 0.0)
        _check("formation_tolerance_rad", self.formation_tolerance_rad, 0.0, math.pi)
        for name in ("spawn_x_range_m", "spawn_y_range_m"):
            rng = getattr(self, name)
            if (len(rng) != 2 or not all(isinstance(v, (int, float)) and np.isfinite(v) for v in rng)
                    or rng[0] >= rng[1]):
                raise ValueError(f"{name} must be (low, high) with finite low < high, got {rng!r}")
            object.__setattr__(self, name, (float(rng[0]), float(rng[1])))
        if self.spawn_separation_m is not None:
            _check("spawn_separation_m", self.spawn_separation_m, 2.0 * self.body_radius_m)
        if isinstance(self.formation, str):
            if self.formation not in FORMATIONS:
                raise ValueError(
                    f"formation must be one of {list(FORMATIONS)} or a sequence of (x, y) slots, "
                    f"got {self.formation!r}"
                )
            slots = formation_slots(self.formation, self.n_followers, self.slot_spacing_m)
        else:
            slots = np.asarray(self.formation, dtype=float)
            if slots.ndim != 2 or slots.shape != (self.n_followers, 2):
                raise ValueError(
                    f"formation: custom slots must have shape (n_followers, 2) = ({self.n_followers}, 2), "
                    f"got {slots.shape}"
                )
            object.__setattr__(self, "formation", tuple(map(tuple, slots.tolist())))
        slots = validate_slots(slots, self.clearance_radius_m)
        slots.setflags(write=False)
        object.__setattr__(self, "_slots", slots)
        self._check_spawn_area()
        self._check_slots_holdable()

    def _check_slots_holdable(self) -> None:
        # Every slot must be a reference robot a unicycle can track within the limits
        # over the whole episode (cascade_env.core.slot_reference).
        trajectory = make_trajectory(self.trajectory, self.leader_speed_m_s)
        t = np.arange(self.max_steps + 1) * self.dt_s
        v, w = trajectory.velocity(t)
        why = slot_feasibility_error(self._slots, np.broadcast_to(v, t.shape),
                                     np.broadcast_to(w, t.shape), self.dt_s, self.v_max_m_s, self.omega_max_rad_s)
        if why is not None:
            formation = self.formation if isinstance(self.formation, str) else "custom slots"
            raise ValueError(
                f"formation {formation!r} (n_followers={self.n_followers}, slot_spacing_m={self.slot_spacing_m:g}) "
                f"cannot be held on trajectory {self.trajectory!r} (leader_speed_m_s={self.leader_speed_m_s:g}): {why}"
            )

    def _check_spawn_area(self) -> None:
        # Random sequential placement jams near a packing density of ~0.5; refuse
        # a region so small that drawing the initial distribution would not end.
        sep = self.min_spawn_separation_m
        area = (self.spawn_x_range_m[1] - self.spawn_x_range_m[0]) * (self.spawn_y_range_m[1] - self.spawn_y_range_m[0])
        need = (self.n_followers + 1) * math.pi * (0.5 * sep) ** 2 / 0.3
        if area < need:
            raise ValueError(
                f"spawn region of {area:.3g} m^2 is too small for {self.n_followers} followers "
                f"{sep:.3g} m apart; it needs at least {need:.3g} m^2 (widen spawn_x_range_m / spawn_y_range_m)"
            )

    @staticmethod
    def default_max_steps(n_followers: int, dt_s: float) -> int:
        """The episode-budget rule: ``60 s + 5 s * max(0, n_followers - 4)``, in steps of ``dt_s``."""
        return int(math.ceil(round((60.0 + 5.0 * max(0, int(n_followers) - 4)) / dt_s, 6)))

    @property
    def slots(self) -> np.ndarray:
        """Slot offsets ``(N, 2)`` in the leader frame (read-only)."""
        return self._slots

    @property
    def float_dtype(self) -> np.dtype:
        """:attr:`dtype` as a numpy dtype."""
        return np.dtype(self.dtype)

    @property
    def n_robots(self) -> int:
        """Robots in the fleet, the leader (index 0) included."""
        return self.n_followers + 1

    @property
    def min_spawn_separation_m(self) -> float:
        return 2.0 * self.clearance_radius_m if self.spawn_separation_m is None else float(self.spawn_separation_m)

    @property
    def episode_duration_s(self) -> float:
        return self.max_steps * self.dt_s

    def replace(self, **changes: Any) -> "CascadeFormationConfig":
        """A copy with ``changes`` applied and validated again."""
        names = {f.name for f in fields(self) if f.init}
        unknown = set(changes) - names
        if unknown:
            raise TypeError(f"unknown config field(s) {sorted(unknown)}; fields are {sorted(names)}")
        kwargs = {n: getattr(self, n) for n in names}
        if self._max_steps_by_rule:  # the rule again, for the new team size and time step
            kwargs["max_steps"] = None
        kwargs.update(changes)
        return CascadeFormationConfig(**kwargs)

    @classmethod
    def from_kwargs(cls, config: "CascadeFormationConfig | None" = None, **kwargs: Any) -> "CascadeFormationConfig":
        """``config`` (or the defaults) with keyword overrides: how the envs accept either."""
        if config is None:
            names = {f.name for f in fields(cls) if f.init}
            unknown = set(kwargs) - names
            if unknown:
                raise TypeError(f"unknown config field(s) {sorted(unknown)}; fields are {sorted(names)}")
            return cls(**kwargs)
        if not isinstance(config, cls):
            raise TypeError(f"config must be a {cls.__name__}, got {type(config).__name__}")
        return config.replace(**kwargs) if kwargs else config
