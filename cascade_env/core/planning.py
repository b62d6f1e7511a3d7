"""The cascade plan decided at each episode start: where each platoon organizes (its P.O.P).

This is geometry of the scenario, not control, so it lives in the core: the
cascade expert follows it, and the environment can show it to a learner.
"""

from __future__ import annotations

import numpy as np

from .config import LENGTH_MAX_M, SLOT_STEPS_MAX
from .fleet import Scenario
from .kinematics import compose

__all__ = ["PopPlan", "plan_pops"]


def _real(name: str, value) -> float:
    """``value`` as a float if it is a real number (not a bool, a string, a complex number); else ``ValueError``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


class PopPlan:
    """Default parameters of the P.O.P placement, from the config.

    Attributes:
        speed_m_s: reference speed along the straight line to the P.O.P.
        back_off_m: how far behind its formation slots a platoon organizes.
        lateral_margin_m: how far outward (away from the leader's track) it organizes.
    """

    def __init__(self, scenario: Scenario, speed_m_s: float | None = None, back_off_m: float | None = None,
                 lateral_margin_m: float | None = None) -> None:
        cfg = scenario.config
        self.scenario = scenario
        self.speed_m_s = 0.7 * cfg.v_max_m_s if speed_m_s is None else _real("pop_speed_m_s", speed_m_s)
        if not 0 < self.speed_m_s <= cfg.v_max_m_s:
            raise ValueError(f"pop_speed_m_s must be in (0, v_max_m_s = {cfg.v_max_m_s}], got {self.speed_m_s}")
        self.back_off_m = cfg.slot_spacing_m if back_off_m is None else _real("pop_back_off_m", back_off_m)
        self.lateral_margin_m = (cfg.slot_spacing_m if lateral_margin_m is None
                                 else _real("pop_lateral_margin_m", lateral_margin_m))
        for name, value in (("pop_back_off_m", self.back_off_m), ("pop_lateral_margin_m", self.lateral_margin_m)):
            if not (np.isfinite(value) and 0 <= value <= LENGTH_MAX_M):
                raise ValueError(f"{name} must be a finite number >= 0 and <= {LENGTH_MAX_M:g} m, got {value!r}")

    def __call__(self, follower_pose: np.ndarray, slot_of: np.ndarray, variant: np.ndarray | None = None
                 ) -> np.ndarray:
        return plan_pops(self.scenario, follower_pose, slot_of, self.speed_m_s, self.back_off_m,
                         self.lateral_margin_m, variant)


def plan_pops(scenario: Scenario, follower_pose: np.ndarray, slot_of: np.ndarray, speed_m_s: float,
              back_off_m: float, lateral_margin_m: float, variant: np.ndarray | None = None) -> np.ndarray:
    """Each follower's spot at its platoon's P.O.P, ``(B, N, 2)`` world metres.

    A platoon organizes in the shape of its formation slots, shifted back by
    ``back_off_m`` and outward (away from the leader's track) by
    ``lateral_margin_m`` (to the right for a platoon on the track) so that platoons
    organize apart and off the leader's track, in the leader's frame
    at the time its slowest member can be there: the straight run from its
    initial position to its slot at ``t = 0`` at ``speed_m_s``, plus a half turn.
    The sub-leader's spot is the P.O.P itself. ``variant`` ``(B,)``: each fleet's
    variant (its formation and path; 0 when ``None``).
    """
    cfg = scenario.config
    n = cfg.n_followers
    b = len(slot_of)
    variant = np.zeros(b, dtype=np.int64) if variant is None else np.asarray(variant, dtype=np.int64)
    path, formation = scenario.variant_path[variant], scenario.variant_formation[variant]
    robot_of_slot = np.argsort(slot_of, axis=1)
    goal0 = scenario.slot_positions(scenario.paths.start_pose[path], slot_of, variant)
    run_s = np.linalg.norm(goal0 - follower_pose[..., :2], axis=-1) / speed_m_s + np.pi / cfg.omega_max_rad_s
    run_by_slot = np.take_along_axis(run_s, robot_of_slot, axis=1)
    t_platoon = np.zeros_like(run_by_slot)
    for f, platoons in enumerate(scenario.formation_platoons):  # per formation and platoon, at reset
        mine = np.flatnonzero(formation == f)
        if not len(mine):
            continue
        for head in platoons.heads:
            members = platoons.head == head
            t_platoon[np.ix_(mine, members)] = run_by_slot[np.ix_(mine, members)].max(axis=1, keepdims=True)
    # Capped in floating point, before the cast: a time past int64's steps (or an inf)
    # would cast to INT_MIN. The config's and the initial poses' bounds keep the times
    # finite; a NaN could only come from a NaN pose, which is refused before this.
    step_f = np.minimum(t_platoon / cfg.dt_s, 10 * cfg.max_steps)
    if not np.all(np.isfinite(step_f)):
        raise ValueError("P.O.P plan: the platoons' organizing times are not finite (NaN initial poses?)")
    step = np.rint(step_f).astype(np.int64)
    # The leader's tables grow to the look-ups, as far as the tables built from them (one
    # entry per slot and step) stay within the config's bound; past it the look-ups are
    # served without growing them (the same poses).
    leader = scenario.paths
    grown = max(int(step.max(initial=0)) + 1, 2 * leader.n_steps)
    leader_at, _ = leader.at(path[:, None], step, grow=scenario.n_variants * n * grown <= SLOT_STEPS_MAX)  # (B, N, 3)
    # Outward, away from the leader's track; a platoon headed on the track itself (a column,
    # a grid's middle column) organizes to its right: on the track the leader would drive
    # through it on its way ahead of the spots.
    slots = scenario.config.formation_slots  # (F, N, 2)
    heads = np.stack([p.head for p in scenario.formation_platoons])  # (F, N)
    side = np.sign(np.take_along_axis(slots[..., 1], heads, axis=1))
    side = np.where(side == 0.0, -1.0, side)
    shift = np.stack((np.full(side.shape, -back_off_m), side * lateral_margin_m), axis=-1)
    spot_by_slot = compose(leader_at, (slots + shift)[formation])
    return np.take_along_axis(spot_by_slot, slot_of[..., None], axis=1)
