"""The one configuration of a scenario: a frozen, validated dataclass.

Every number carries its unit in its name. Invalid values raise ``ValueError``
naming the field and the accepted range when the config is built, so a bad
value never reaches the simulation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .formations import FORMATIONS, formation_slots, is_formation_name, validate_slots
from .options import attributes_doc, observed_fields, option
from .slot_reference import slot_feasibility_error
from .trajectories import TRAJECTORIES, is_trajectory_name, make_trajectory

__all__ = ["CascadeFormationConfig", "observation_fields", "cell_name", "path_name", "parse_path_name", "variants_name"]


#: Bounds of the physical quantities (documented in the config's docstring). They are
#: generous for any ground robot; past them the geometry's squares, the plan's times in
#: steps or the scenario's tables leave floating point or memory, so they are refused
#: here rather than met as NaN, inf or an overflow deep in the simulation.
LENGTH_MAX_M = 1e6  # slot spacing, slot coordinates, spawn bounds, radii, scales, initial positions
LENGTH_MIN_M = 1e-6  # radii and the scales that divide (observation and reward scales)
SPEED_MIN_M_S, SPEED_MAX_M_S = 1e-3, 1e3
TURN_RATE_MIN_RAD_S, TURN_RATE_MAX_RAD_S = 1e-3, 1e3
DT_MIN_S, DT_MAX_S = 1e-4, 1.0
WEIGHT_MAX = 1e6  # reward weights
MAX_STEPS_MAX = 10**6
#: Followers times episode steps: the scenario's per-slot tables (the slots' reference
#: robots, their VR offsets, the feasibility check) hold one entry per slot and step.
SLOT_STEPS_MAX = 10**7

#: The rules of ``slot_assignment``, by name, each with what it does (the field's help and
#: its check read them; ``core.fleet.assign_slots`` applies them).
SLOT_ASSIGNMENTS = {
    "optimal": "the assignment of least total squared distance from the initial positions to the slots, then, "
               "within each platoon, the lower index in front: the expert's priority is then the index",
    "least_squares": "that assignment alone, each platoon in the order it gives: fewer followers must get past "
                     "another of their platoon on the way to their slots (the expert ranks each platoon's front "
                     "first, Fleet.priority)",
    "index": "follower j holds slot j, as the earlier hybrid work",
}
#: What the plan's last two observed entries (``observe_plan``) hold, by ``plan_error``: the
#: field's help and its check read them; ``core.task.PLAN_ERROR_FEATURES`` names the entries
#: of each, and ``FormationTask.observe`` writes them.
PLAN_ERRORS = {
    "vr": "the VR law's error: the predecessor minus one's virtual point, the slot offset to it turned by one's "
          "own heading. On a curved path it is not zero where both robots hold their slots, since there one's "
          "heading is the slot's reference heading, not the leader's",
    "slot": "one's slot error minus the predecessor's (a sub-leader's predecessor, the leader, has none), in one's "
            "frame: zero wherever both hold their slots, on any path; the VR law's error on a straight path once "
            "the headings agree",
}
#: When the P.O.P entries of the plan (``observe_plan``: ``pop_dx``, ``pop_dy``) are observed, by
#: ``pop_observed``: the field's help and its check read them; ``FormationTask`` latches and
#: writes them.
POP_OBSERVATIONS = {
    "always": "at every step of the episode. The P.O.P is a fixed point of the world, so once a follower holds "
              "its slot on a curved path the entries keep turning round it with the leader, an input with no "
              "bearing on the slot that a learned policy's actions still move with",
    "until_slot": "until the follower first comes within obs_fine_scale_m of its slot (where the fine slot "
                  "error resolves it), then 0 to the episode's end: the cascade's P.O.P is where a platoon "
                  "organizes on its way, not a place to return to",
}
N_FOLLOWERS_MAX = 4096
TRAJECTORY_SCALE_MIN, TRAJECTORY_SCALE_MAX = 0.01, 100.0  # the leader path's lengths, times the default's
RENDER_PX_PER_M_MIN, RENDER_PX_PER_M_MAX = 1e-3, 1e4


def _is_real(value: Any, integer: bool = False) -> bool:
    """A real number (a Python or numpy int or float, an int only with ``integer``); bools are not."""
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (int, np.integer) if integer else (int, float, np.integer, np.floating))


def _finite(value: Any) -> bool:
    # Python ints of any size are finite (np.isfinite refuses those past int64).
    return isinstance(value, (int, np.integer)) or math.isfinite(value)


def path_name(trajectory: str, mirrored: bool = False, scale: float = 1.0) -> str:
    """A leader path's name: the trajectory's, then ``-mirrored`` and ``-x<scale>`` where they apply.

    ``circle-mirrored-x0.6``; :func:`parse_path_name` reads it back.
    """
    return trajectory + ("-mirrored" if mirrored else "") + (f"-x{scale:g}" if scale != 1.0 else "")


def parse_path_name(name: Any, field_name: str = "path_variants") -> tuple[str, bool, float]:
    """``(trajectory, mirrored, scale)`` of a :func:`path_name`; ``ValueError`` naming ``field_name`` otherwise."""
    what = (f"{field_name}: a path is named <trajectory>[-mirrored][-x<scale>], the trajectory one of "
            f"{sorted(TRAJECTORIES)} or 'turns:<seed>', the scale in [{TRAJECTORY_SCALE_MIN:g}, "
            f"{TRAJECTORY_SCALE_MAX:g}] (circle-mirrored-x0.6)")
    parts = name.split("-") if isinstance(name, str) else []
    if not parts or not is_trajectory_name(parts[0]):
        raise ValueError(f"{what}; got {_short(name)}")
    trajectory, rest = parts[0], parts[1:]
    mirrored = bool(rest) and rest[0] == "mirrored"
    rest = rest[1:] if mirrored else rest
    scale = 1.0
    if rest:
        try:
            scale = float(rest[0][1:]) if len(rest) == 1 and rest[0].startswith("x") else math.nan
        except ValueError:
            scale = math.nan
        if not TRAJECTORY_SCALE_MIN <= scale <= TRAJECTORY_SCALE_MAX:
            raise ValueError(f"{what}; got {_short(name)}")
    return trajectory, mirrored, scale


def cell_name(n_followers: int, formation: str, trajectory: str, mirrored: bool = False, scale: float = 1.0) -> str:
    """A task's name from its parts: ``N4-grid-circle``, ``-mirrored`` and ``-x<scale>`` where they apply.

    ``cascade_env.mixture.task_name`` names a config by it, ``training.tasks.TaskCell`` a cell.
    """
    return f"N{n_followers}-{formation}-{path_name(trajectory, mirrored, scale)}"


def variants_name(n_followers: int, formations: Sequence[str], paths: Sequence[tuple[str, bool, float]]) -> str:
    """The name of a batch that draws every formation with every path: ``N4-grid/wedge-straight/circle``.

    One formation and one path give :func:`cell_name`'s.
    """
    return (f"N{n_followers}-{'/'.join(formations)}-"
            + "/".join(path_name(*p) for p in paths))


def _check(name: str, value: Any, low: float, high: float = math.inf, *, low_open: bool = True,
           integer: bool = False, floor: float | None = None, low_name: str | None = None,
           high_name: str | None = None) -> int | float:
    """Refuse ``value`` outside ``(low, high]`` (``[low, high]`` if not ``low_open``) and below ``floor``.

    The message names the field, the accepted range and what it got; ``low_name`` and
    ``high_name`` say what a bound taken from other fields is (``leader_speed_m_s <=
    v_max_m_s``). Returns the value as a Python int or float (the same number).
    """
    op = ">" if low_open else ">="
    text = f"{op} {low}" + (f" = {low_name}" if low_name else "")
    if high != math.inf:
        text += f" and <= {high if integer else float(high)!r}" + (f" = {high_name}" if high_name else "")
    if floor is not None:
        text += f" (at least {floor:g})"
    if not _is_real(value, integer) or not _finite(value):
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"{name} must be {kind} {text}, got {value!r}")
    if (value <= low if low_open else value < low) or value > high or (floor is not None and value < floor):
        raise ValueError(f"{name} must be {text}, got {value!r}")
    return int(value) if integer else float(value)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _spawn_range(name: str, value: Any) -> tuple[float, float]:
    """``(low, high)`` of real numbers within ``+-LENGTH_MAX_M``, ``low < high``, as Python floats."""
    ok = (isinstance(value, (tuple, list)) or (isinstance(value, np.ndarray) and value.ndim == 1)) and len(value) == 2
    ok = ok and all(_is_real(v) and _finite(v) and abs(v) <= LENGTH_MAX_M for v in value)
    if not ok or not value[0] < value[1]:
        raise ValueError(f"{name} must be a pair (low, high) of finite numbers in [-{LENGTH_MAX_M:g}, "
                         f"{LENGTH_MAX_M:g}] m with low < high, got {_short(value)}")
    return float(value[0]), float(value[1])


def _custom_slots(formation: Any, n_followers: int) -> np.ndarray:
    """Custom slots as a float array, refusing anything but rows of two real numbers, naming ``formation``."""
    what = (f"formation must be one of {list(FORMATIONS)} or a sequence of n_followers = {n_followers} "
            f"slots (x_m, y_m) of finite numbers in [-{LENGTH_MAX_M:g}, {LENGTH_MAX_M:g}] m")
    if isinstance(formation, np.ndarray):
        ok = formation.dtype.kind in "iuf"
    elif isinstance(formation, (list, tuple)):
        # Each row by itself: numpy would read bools as 0 and 1, refuse ragged rows with
        # its own message, and take complex or string rows to float with others.
        ok = all((isinstance(row, (list, tuple)) and all(_is_real(v) for v in row))
                 or (isinstance(row, np.ndarray) and row.ndim == 1 and row.dtype.kind in "iuf")
                 for row in formation)
        ok = ok and len({len(row) for row in formation}) <= 1
    else:
        ok = False
    if not ok:
        raise ValueError(f"{what}, got {_short(formation)}")
    slots = np.array(formation, dtype=float)
    if slots.ndim != 2 or slots.shape != (n_followers, 2):
        raise ValueError(
            f"formation: custom slots must have shape (n_followers, 2) = ({n_followers}, 2), got {slots.shape}"
        )
    if not np.all(np.isfinite(slots)) or np.abs(slots).max() > LENGTH_MAX_M:
        raise ValueError(f"{what}, got {_short(formation)}")
    return slots


def _weight(default: float, help: str, unit: str | None = None) -> Any:
    """A reward term's weight: an option of the ``reward`` group in ``[0, 1e6]`` (``WEIGHT_MAX``, checked at build)."""
    return option(default, "reward", f"{help}; in [0, 1e6]", unit)


@dataclass(frozen=True)
class CascadeFormationConfig:
    """Scenario, robot and episode parameters shared by the core, the envs and the experts.

    Every field is declared once, with its group, help and unit in its metadata
    (:func:`~cascade_env.core.options.option`): the command line's flags, the
    fields a trained model records (:func:`observation_fields`), the
    ``Attributes`` below and ``docs/config.md`` are generated from
    :func:`dataclasses.fields`.

    Numbers are Python or numpy ints and floats (not bools, strings or complex
    numbers) and are kept as Python ints and floats. Every one has a bound, given
    in its help as ``[low, high]`` (``(0, high]`` where only > 0 is asked): the
    bounds are generous for any ground robot, and inside them no accepted config
    gives a NaN or an inf anywhere (the geometry's squares, the plan's times in
    steps, the reward), nor tables too large to build.

    The default reward (the env's docstring tables its terms) is bounded and
    rewards closing on the slot (``reward_progress``) and being near it
    (``reward_proximity``), not distance as such: a reward of ``-distance`` is
    unbounded, and under ``terminate_on_collision`` it pays to end the episode by
    a collision.

    Invalid values raise ``ValueError`` naming the field, its accepted range and the
    value given; unknown fields (in :meth:`replace` and :meth:`from_kwargs`) ``TypeError``.
    """

    n_followers: int = option(
        4, "cell", "number of followers N, in [1, 4096]; the leader is extra. n_followers * max_steps "
        "is at most 10**7: the scenario keeps tables of every slot at every step (the slots' "
        "reference robots and VR offsets)", "followers", flag=True)
    formation: str | tuple = option(
        "grid", "cell", f"the slots' template: a name of {list(FORMATIONS)} (grid is the paper's for N = 4), a "
        "procedural template 'random:<seed>' (seed in [0, 2**31 - 1]: a random shape, count and spacing of its "
        "own, the same for the same seed and team size; core.formations.random_formation), or a sequence of N "
        "slot offsets (x_m, y_m) in the leader frame, x < 0 behind, each coordinate a finite number in [-1e6, 1e6] "
        "m (on the command line as JSON: [[-1, 0.5], [-1, -0.5]])", flag=True)
    slot_spacing_m: float = option(
        1.0, "scenario", "row and neighbour spacing of named formations, in (0, 1e6]; their slots are one spacing "
        "apart, so it must be more than 2 * clearance_radius_m for them. Also the P.O.P plan's back-off", "m")
    trajectory: str = option(
        "straight", "cell", f"the leader's path: one of {sorted(TRAJECTORIES)}, or a procedural path 'turns:<seed>' "
        "(core.trajectories.RandomTurns: its turn changes sign and rate, never tighter than a 7.2 m radius times "
        "trajectory_scale). Every slot must be holdable by a unicycle within v_max_m_s and omega_max_rad_s on it "
        "for the whole episode, or the config is refused", flag=True)
    mirror_trajectory: bool = option(
        False, "cell", "reflect the leader's path in the line of its start heading (core.trajectories.Mirrored): "
        "every turn rate negated, so the circle turns clockwise and the lane change and figure-eight go right "
        "first. The straight line is its own mirror image", flag=True)
    trajectory_scale: float = option(
        1.0, "cell", "the path's lengths (circle radius 12 m, lane change amplitude 3 m and wavelength 30 m, "
        "figure-eight size 25 m) times this, at the same speed: every turn rate divided by it. In "
        "[0.01, 100]; no effect on the straight line", flag=True)
    formation_variants: tuple[str, ...] = option(
        (), "cell", "further named formations an episode may take (distinct, none the formation itself). With any, "
        "or with path_variants, every reset draws the episode's variant, a (formation, path) pair, uniformly from "
        "(formation, *formation_variants) times (the config's path, *path_variants), from the env's own generator: "
        "one batch of one team size holds episodes of several formations and paths, stepped whole-array. Variant v "
        "is formation v // P and path v % P (P paths); variant 0 is the config's own. Every pair must be holdable, "
        "and variants * n_followers * max_steps at most 10**7. Empty: every episode is the "
        "config's own task", flag=True)
    path_variants: tuple[str, ...] = option(
        (), "cell", "further leader paths an episode may take (see formation_variants), each named "
        "<trajectory>[-mirrored][-x<scale>] ('circle-mirrored-x0.6': the circle mirrored at trajectory_scale 0.6), "
        "distinct, none the config's own", flag=True)
    leader_speed_m_s: float = option(0.4, "scenario", "the leader's cruise speed, in [1e-3, v_max_m_s]", "m/s")
    dt_s: float = option(0.05, "robot", "control period, in [1e-4, 1]; commands are held over it (zero-order hold)",
                         "s", observed=True)
    body_radius_m: float = option(
        0.1, "robot", "physical radius, in [1e-6, 1e6]; bodies overlapping is a collision (a failure)", "m")
    clearance_radius_m: float = option(
        0.3, "robot", "the paper's clearance circle, in [1e-6, 1e6] and more than body_radius_m; two circles "
        "touching is a detection, which triggers avoidance but is not a failure", "m")
    v_max_m_s: float = option(1.0, "robot", "speed limit, |v| <= v_max_m_s, in [1e-3, 1e3]; observed speeds are "
                              "scaled by it", "m/s", observed=True)
    omega_max_rad_s: float = option(2.0, "robot", "turn-rate limit, |omega| <= omega_max_rad_s, in [1e-3, 1e3]; "
                                    "observed turn rates are scaled by it", "rad/s", observed=True)
    spawn_x_range_m: tuple[float, float] = option(
        (-8.0, 0.0), "scenario", "x range (low, high), low < high, within [-1e6, 1e6], of the rectangle in the "
        "leader's initial frame from which followers' initial positions are drawn (headings uniform)", "m")
    spawn_y_range_m: tuple[float, float] = option(
        (-4.0, 4.0), "scenario", "y range (low, high) of that rectangle, as spawn_x_range_m", "m")
    spawn_separation_m: float | None = option(
        None, "scenario", "least distance between initial positions (robots and leader), in (2 * body_radius_m, "
        "1e6]; None means 2 * clearance_radius_m (no detection at start)", "m")
    max_steps: int | None = option(
        None, "scenario", "episode length in steps (truncation), in [1, 10**6]. None applies the episode-budget "
        "rule (default_max_steps): 60 s for up to 4 followers and 5 s more per follower past 4, so larger teams, "
        "which organize more platoons over a larger area, keep the same margin", "steps", flag=True)
    slot_assignment: str = option(
        "least_squares", "scenario", "which follower holds which slot, fixed at reset: " + "; ".join(
            f"'{name}' ({rule})" for name, rule in SLOT_ASSIGNMENTS.items()))
    formation_tolerance_m: float = option(
        0.05, "scenario", "a follower is in formation when within this of its slot's position, and within "
        "formation_tolerance_rad of its heading (relative to the slot's reference robot, the leader's heading on a "
        "straight path: core.slot_reference); in (0, 1e6]", "m")
    formation_tolerance_rad: float = option(
        math.radians(5.0), "scenario", "the heading half of the formation tolerance (5 degrees); in (0, pi]", "rad")
    n_neighbours: int = option(
        3, "observation", "K, the nearest robots (leader included) each agent observes, in [0, 64]", "robots")
    obs_distance_scale_m: float = option(
        5.0, "observation", "observed distances are divided by it (then clipped to +-10); in [1e-6, 1e6]", "m")
    obs_fine_scale_m: float = option(
        0.25, "observation", "the slot error is observed a second time as tanh(error / obs_fine_scale_m): "
        "resolution at the centimetres that decide success, which the coarse copy (error / obs_distance_scale_m) "
        "leaves to the last digits of a network's input. In [1e-6, 1e6]", "m")
    observe_plan: bool = option(
        False, "observation", "add the cascade plan (P.O.P, platoon role, predecessor's pose and velocity) to "
        "observations; imitating the cascade expert needs it", flag=True)
    observe_last_action: bool = option(
        True, "observation", "observe one's own last action. A policy that sees it can copy it (behaviour "
        "cloning's 'copycat' shortcut), so imitation is better off without; the smoothness reward term depends on "
        "it", flag="--no-last-action")
    observe_slot_motion: bool = option(
        False, "observation", "add the own slot's reference motion (its reference robot's speed over v_max_m_s "
        "and turn rate over omega_max_rad_s, this step; core.slot_reference): the feed-forward the expert holds "
        "its slot with. Without it a policy learns of a change in the leader's turn only from the slot error it "
        "leaves", flag=True)
    plan_error: str = option(
        "vr", "observation", "with observe_plan, what its last two entries hold (tanh of a distance over "
        "obs_fine_scale_m): " + "; ".join(f"'{name}' ({what})" for name, what in PLAN_ERRORS.items()))
    pop_observed: str = option(
        "always", "observation", "with observe_plan, when its P.O.P entries are observed: "
        + "; ".join(f"'{name}' ({what})" for name, what in POP_OBSERVATIONS.items()))
    terminate_on_collision: bool = option(True, "scenario", "end the episode when two bodies overlap")
    team_reward: bool = option(False, "reward", "every agent gets the mean of the agents' rewards")
    reward_progress: float = _weight(1.0, "weight of closing on the slot, (|e_before| - |e|) / (v_max dt)")
    reward_proximity: float = _weight(1.0, "weight of being near the slot, exp(-|e| / reward_proximity_scale_m "
                                      "- |theta_e| / reward_proximity_scale_rad)")
    reward_proximity_scale_m: float = option(0.2, "reward", "length scale of the proximity term, in [1e-6, 1e6]", "m")
    reward_proximity_scale_rad: float = option(
        0.2, "reward", "angle scale of the proximity term, in [1e-6, 1e6]", "rad")
    reward_formation_per_m: float = _weight(0.0, "penalty per metre of slot position error |e|", "1/m")
    reward_heading_per_rad: float = _weight(0.2, "penalty per radian of heading error |theta_e|", "1/rad")
    reward_clearance: float = _weight(2.0, "weight of the clearance intrusion, sum over the others of "
                                      "clip((2 r_c - d) / (2 (r_c - r_b)), 0, 1)")
    reward_collision: float = _weight(10.0, "penalty of a step whose body overlaps another's")
    reward_effort: float = _weight(0.01, "weight of the effort |a|^2")
    reward_smoothness: float = _weight(0.05, "weight of the action change |a - a_prev|^2")
    reward_in_formation: float = _weight(0.5, "pay of a step within the formation tolerance of its slot")
    reward_tolerance_margin: float = _weight(
        0.0, "weight of the margin inside the formation tolerance, (1 - |e| / formation_tolerance_m)(1 - |theta_e| "
        "/ formation_tolerance_rad) where both are inside it, else 0: 1 at the slot, 0 at the tolerance's edge. "
        "Where reward_in_formation pays the same anywhere inside, this pays for holding the slot with room to "
        "spare (an objective for a fine-tune)")
    render_size_px: int = option(512, "render", "frame size of render(), in [16, 4096]", "px")
    render_px_per_m: float = option(40.0, "render", "zoom of render(), in [1e-3, 1e4]", "px/m")
    dtype: str = option(
        "float64", "simulation", "floating-point type of the simulation's state and per-step arrays, 'float64' or "
        "'float32' (faster at large batches: half the memory traffic, twice the SIMD lanes; at float32's rounding, "
        "docs/results.md compares the two). Observations are float32 either way", flag=True)
    _slots: np.ndarray = field(init=False, repr=False, compare=False)
    _max_steps_by_rule: bool = field(init=False, repr=False, compare=False, default=False)
    _formation_slots: np.ndarray = field(init=False, repr=False, compare=False)
    _paths: tuple = field(init=False, repr=False, compare=False)

    def _field(self, name: str, low: float, high: float = math.inf, **kwargs: Any) -> None:
        # Checked (see _check), then kept as a Python int or float: a numpy scalar would carry
        # its own precision into the arithmetic that reads it (a float32 dt_s, a float32 weight).
        object.__setattr__(self, name, _check(name, getattr(self, name), low, high, **kwargs))

    def __post_init__(self) -> None:
        self._field("n_followers", 1, N_FOLLOWERS_MAX, low_open=False, integer=True)
        self._field("slot_spacing_m", 0.0, LENGTH_MAX_M)
        self._field("dt_s", 0.0, DT_MAX_S, floor=DT_MIN_S)
        self._field("body_radius_m", 0.0, LENGTH_MAX_M, floor=LENGTH_MIN_M)
        self._field("clearance_radius_m", 0.0, LENGTH_MAX_M, floor=LENGTH_MIN_M)
        if self.clearance_radius_m <= self.body_radius_m:
            raise ValueError(
                f"clearance_radius_m must be > body_radius_m = {self.body_radius_m}, "
                f"got {self.clearance_radius_m}"
            )
        self._field("v_max_m_s", 0.0, SPEED_MAX_M_S, floor=SPEED_MIN_M_S)
        self._field("omega_max_rad_s", 0.0, TURN_RATE_MAX_RAD_S, floor=TURN_RATE_MIN_RAD_S)
        self._field("leader_speed_m_s", 0.0, self.v_max_m_s, floor=SPEED_MIN_M_S, high_name="v_max_m_s")
        if not is_trajectory_name(self.trajectory):
            raise ValueError(f"trajectory must be one of {sorted(TRAJECTORIES)} or 'turns:<seed>' (a procedural "
                             f"path, seed in [0, 2**31 - 1]), got {_short(self.trajectory)}")
        self._field("trajectory_scale", TRAJECTORY_SCALE_MIN, TRAJECTORY_SCALE_MAX, low_open=False)
        if self.max_steps is None:
            object.__setattr__(self, "_max_steps_by_rule", True)
            object.__setattr__(self, "max_steps", self.default_max_steps(self.n_followers, self.dt_s))
            if self.max_steps > MAX_STEPS_MAX:
                raise ValueError(
                    f"max_steps by the episode-budget rule (60 s + 5 s per follower past 4, n_followers="
                    f"{self.n_followers}, dt_s={self.dt_s:g}) is {self.max_steps}, past the most accepted, "
                    f"{MAX_STEPS_MAX}; raise dt_s or give max_steps"
                )
        self._field("max_steps", 1, MAX_STEPS_MAX, low_open=False, integer=True)
        if self.n_followers * self.max_steps > SLOT_STEPS_MAX:
            rule = " (by the episode-budget rule)" if self._max_steps_by_rule else ""
            raise ValueError(
                f"n_followers * max_steps must be <= {SLOT_STEPS_MAX} (the scenario keeps tables of every "
                f"slot at every step), got n_followers={self.n_followers} * max_steps={self.max_steps}{rule}; "
                f"lower n_followers or max_steps, or raise dt_s"
            )
        if not isinstance(self.slot_assignment, str) or self.slot_assignment not in SLOT_ASSIGNMENTS:
            raise ValueError(f"slot_assignment must be one of {list(SLOT_ASSIGNMENTS)}, got "
                             f"{_short(self.slot_assignment)}")
        if not isinstance(self.plan_error, str) or self.plan_error not in PLAN_ERRORS:
            raise ValueError(f"plan_error must be one of {list(PLAN_ERRORS)}, got {_short(self.plan_error)}")
        if not isinstance(self.pop_observed, str) or self.pop_observed not in POP_OBSERVATIONS:
            raise ValueError(f"pop_observed must be one of {list(POP_OBSERVATIONS)}, got {_short(self.pop_observed)}")
        self._field("n_neighbours", 0, 64, low_open=False, integer=True)
        self._field("obs_distance_scale_m", 0.0, LENGTH_MAX_M, floor=LENGTH_MIN_M)
        self._field("obs_fine_scale_m", 0.0, LENGTH_MAX_M, floor=LENGTH_MIN_M)
        for name in ("mirror_trajectory", "observe_plan", "observe_last_action", "observe_slot_motion",
                     "terminate_on_collision",
                     "team_reward"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        for f in fields(self):
            if f.name.startswith("reward_proximity_scale"):
                self._field(f.name, 0.0, LENGTH_MAX_M, floor=LENGTH_MIN_M)
            elif f.name.startswith("reward_"):
                self._field(f.name, 0.0, WEIGHT_MAX, low_open=False)
        self._field("render_size_px", 16, 4096, low_open=False, integer=True)
        self._field("render_px_per_m", 0.0, RENDER_PX_PER_M_MAX, floor=RENDER_PX_PER_M_MIN)
        try:  # np.dtype(None) would be float64: None is refused with the rest
            dtype_name = None if self.dtype is None else np.dtype(self.dtype).name
        except (TypeError, ValueError):
            dtype_name = None
        if dtype_name not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}")
        object.__setattr__(self, "dtype", dtype_name)
        self._field("formation_tolerance_m", 0.0, LENGTH_MAX_M)
        self._field("formation_tolerance_rad", 0.0, math.pi)
        for name in ("spawn_x_range_m", "spawn_y_range_m"):
            object.__setattr__(self, name, _spawn_range(name, getattr(self, name)))
        if self.spawn_separation_m is not None:
            self._field("spawn_separation_m", 2.0 * self.body_radius_m, LENGTH_MAX_M, low_name="2 * body_radius_m")
        if isinstance(self.formation, str):
            if not is_formation_name(self.formation):
                raise ValueError(
                    f"formation must be one of {list(FORMATIONS)}, 'random:<seed>' (a procedural template, seed "
                    f"in [0, 2**31 - 1]) or a sequence of (x, y) slots, got {self.formation!r}"
                )
            slots = formation_slots(self.formation, self.n_followers, self.slot_spacing_m)
            try:
                slots = validate_slots(slots, self.clearance_radius_m)
            except ValueError as exc:  # the named formations' slots are one spacing apart
                raise ValueError(
                    f"formation {self.formation!r} at slot_spacing_m={self.slot_spacing_m:g}: {exc}; "
                    f"slot_spacing_m must be > 2 * clearance_radius_m = {2 * self.clearance_radius_m:g}"
                ) from None
        else:
            slots = validate_slots(_custom_slots(self.formation, self.n_followers), self.clearance_radius_m)
            object.__setattr__(self, "formation", tuple(map(tuple, slots.tolist())))
        slots.setflags(write=False)
        object.__setattr__(self, "_slots", slots)
        self._check_variants()
        self._check_spawn_area()
        self._check_slots_holdable()

    def _check_variants(self) -> None:
        # The formations and paths an episode may draw (formation_variants, path_variants).
        own_path = (self.trajectory, self.mirror_trajectory, self.trajectory_scale)
        for name in ("formation_variants", "path_variants"):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not isinstance(value, (tuple, list)):
                raise ValueError(f"{name} must be a sequence of names (empty for none), got {_short(value)}")
            object.__setattr__(self, name, tuple(value))
        formations = [self.formation if isinstance(self.formation, str) else None]
        for name in self.formation_variants:
            if not is_formation_name(name):
                raise ValueError(f"formation_variants must name formations of {list(FORMATIONS)} or "
                                 f"'random:<seed>', got {_short(name)}")
            if name in formations:
                raise ValueError(f"formation_variants must be distinct and not the config's formation "
                                 f"{self.formation!r}: {name!r} repeats one")
            formations.append(name)
        def same_as(path: tuple[str, bool, float]) -> tuple[str, bool, float]:
            # The straight line is its own mirror image, at any scale.
            return ("straight", False, 1.0) if path[0] == "straight" else path

        paths, seen = [own_path], [same_as(own_path)]
        for name in self.path_variants:
            path = parse_path_name(name)
            if same_as(path) in seen:
                raise ValueError(f"path_variants must be distinct paths, none the config's own "
                                 f"{path_name(*own_path)!r}: {name!r} repeats one")
            paths.append(path)
            seen.append(same_as(path))
        n_variants = len(formations) * len(paths)
        if n_variants * self.n_followers * self.max_steps > SLOT_STEPS_MAX:
            raise ValueError(
                f"variants * n_followers * max_steps must be <= {SLOT_STEPS_MAX} (the scenario keeps tables of "
                f"every slot of every variant at every step), got {n_variants} variants ({len(formations)} "
                f"formations x {len(paths)} paths) * n_followers={self.n_followers} * max_steps={self.max_steps}; "
                "draw fewer formation_variants or path_variants")
        every = [self._slots]
        for name in self.formation_variants:
            try:
                every.append(validate_slots(formation_slots(name, self.n_followers, self.slot_spacing_m),
                                            self.clearance_radius_m))
            except ValueError as exc:
                raise ValueError(f"formation_variants: {name!r} cannot be drawn: {exc}") from None
        formation_slots_all = np.stack(every)
        formation_slots_all.setflags(write=False)
        object.__setattr__(self, "_formation_slots", formation_slots_all)
        object.__setattr__(self, "_paths", tuple(paths))

    def _check_slots_holdable(self) -> None:
        # Every slot of every variant must be a reference robot a unicycle can track within
        # the limits over the whole episode (cascade_env.core.slot_reference).
        t = np.arange(self.max_steps + 1) * self.dt_s
        for trajectory_name, mirrored, scale in self._paths:
            trajectory = make_trajectory(trajectory_name, self.leader_speed_m_s, mirrored, scale)
            v, w = trajectory.velocity(t)
            for formation, slots in zip(self.formation_names, self._formation_slots):
                why = slot_feasibility_error(slots, np.broadcast_to(v, t.shape), np.broadcast_to(w, t.shape),
                                             self.dt_s, self.v_max_m_s, self.omega_max_rad_s)
                if why is not None:
                    formation = "custom slots" if formation == "custom" else formation
                    raise ValueError(
                        f"formation {formation!r} (n_followers={self.n_followers}, slot_spacing_m="
                        f"{self.slot_spacing_m:g}) cannot be held on trajectory {trajectory_name!r}"
                        f"{' (mirrored)' if mirrored else ''}"
                        f"{f' at trajectory_scale={scale:g}' if scale != 1.0 else ''}"
                        f" (leader_speed_m_s={self.leader_speed_m_s:g}): {why}"
                    )

    def _check_spawn_area(self) -> None:
        # Random sequential placement jams near a packing density of ~0.5; refuse
        # a region so small that drawing the initial distribution would not end.
        sep = self.min_spawn_separation_m
        area = (self.spawn_x_range_m[1] - self.spawn_x_range_m[0]) * (self.spawn_y_range_m[1] - self.spawn_y_range_m[0])
        need = self.min_spawn_area_m2
        if area < need:
            apart = ("spawn_separation_m" if self.spawn_separation_m is not None
                     else "spawn_separation_m = None: 2 * clearance_radius_m")
            raise ValueError(
                f"spawn region of {area:.3g} m^2 is too small for n_followers={self.n_followers} followers "
                f"{sep:.3g} m apart ({apart}); it needs at least {need:.3g} m^2 "
                f"(widen spawn_x_range_m / spawn_y_range_m)"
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
    def formation_names(self) -> tuple[str, ...]:
        """The formations episodes draw from: ``formation`` (``"custom"`` for custom slots), then the variants."""
        return ((self.formation if isinstance(self.formation, str) else "custom"),) + self.formation_variants

    @property
    def formation_slots(self) -> np.ndarray:
        """Slot offsets ``(F, N, 2)`` of each of :attr:`formation_names` (read-only; ``[0]`` is :attr:`slots`)."""
        return self._formation_slots

    @property
    def paths(self) -> tuple[tuple[str, bool, float], ...]:
        """The leader paths episodes draw from, ``(trajectory, mirrored, scale)``, the config's own first."""
        return self._paths

    @property
    def n_variants(self) -> int:
        """(formation, path) pairs an episode draws from; 1 without variants."""
        return len(self._formation_slots) * len(self._paths)

    def variant(self, index: int) -> tuple[str, tuple[str, bool, float]]:
        """Formation name and path of variant ``index`` (formation ``index // P``, path ``index % P``)."""
        if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)) \
                or not 0 <= index < self.n_variants:
            raise ValueError(f"variant must be an integer in [0, {self.n_variants - 1}], got {index!r}")
        f, p = divmod(int(index), len(self._paths))
        return self.formation_names[f], self._paths[p]

    def variant_name(self, index: int) -> str:
        """Variant ``index``'s task name, as :func:`cell_name` (``N4-wedge-circle-mirrored``)."""
        formation, path = self.variant(index)
        return cell_name(self.n_followers, formation, *path)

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
    def min_spawn_area_m2(self) -> float:
        """The least spawn area the team's initial draw needs: discs of the spawn separation, leader included,
        at a packing density of 0.3 (random sequential placement jams near 0.5)."""
        return (self.n_followers + 1) * math.pi * (0.5 * self.min_spawn_separation_m) ** 2 / 0.3

    def replace(self, **changes: Any) -> CascadeFormationConfig:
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
    def from_kwargs(cls, config: CascadeFormationConfig | None = None, **kwargs: Any) -> CascadeFormationConfig:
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


CascadeFormationConfig.__doc__ = (f"{CascadeFormationConfig.__doc__.rstrip()}\n\n"
                                  f"{attributes_doc(CascadeFormationConfig)}\n")


def observation_fields() -> tuple[str, ...]:
    """The config's fields a trained model must be run with as it was trained, in declaration order.

    The ``observation`` group (what an agent observes) and the fields that scale
    what it observes and how it acts (``dt_s``, ``v_max_m_s``,
    ``omega_max_rad_s``): their metadata's ``observed``. A model's training
    record keeps them (``training.records.OBSERVATION_FIELDS``), and a config that
    differs in any is refused for it.
    """
    return observed_fields(CascadeFormationConfig)
