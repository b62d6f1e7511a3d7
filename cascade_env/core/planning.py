"""The cascade plan decided at each episode start: where each platoon organizes (its P.O.P).

This is geometry of the scenario, not control, so it lives in the core: the
cascade expert follows it, and the environment can show it to a learner.
"""

from __future__ import annotations

import numpy as np

from .fleet import Scenario
from .kinematics import compose

__all__ = ["PopPlan", "plan_pops"]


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
        self.speed_m_s = 0.7 * cfg.v_max_m_s if speed_m_s is None else float(speed_m_s)
        if not 0 < self.speed_m_s <= cfg.v_max_m_s:
            raise ValueError(f"pop_speed_m_s must be in (0, v_max_m_s = {cfg.v_max_m_s}], got {self.speed_m_s}")
        self.back_off_m = cfg.slot_spacing_m if back_off_m is None else float(back_off_m)
        self.lateral_margin_m = cfg.slot_spacing_m if lateral_margin_m is None else float(lateral_margin_m)
        for name, value in (("pop_back_off_m", self.back_off_m), ("pop_lateral_margin_m", self.lateral_margin_m)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")

    def __call__(self, follower_pose: np.ndarray, slot_of: np.ndarray) -> np.ndarray:
        return plan_pops(self.scenario, follower_pose, slot_of, self.speed_m_s, self.back_off_m,
                         self.lateral_margin_m)


def plan_pops(scenario: Scenario, follower_pose: np.ndarray, slot_of: np.ndarray, speed_m_s: float,
              back_off_m: float, lateral_margin_m: float) -> np.ndarray:
    """Each follower's spot at its platoon's P.O.P, ``(B, N, 2)`` world metres.

    A platoon organizes in the shape of its formation slots, shifted back by
    ``back_off_m`` and outward (away from the leader's track) by
    ``lateral_margin_m`` so that platoons organize apart, in the leader's frame
    at the time its slowest member can be there: the straight run from its
    initial position to its slot at ``t = 0`` at ``speed_m_s``, plus a half turn.
    The sub-leader's spot is the P.O.P itself.
    """
    cfg, platoons = scenario.config, scenario.platoons
    n = cfg.n_followers
    robot_of_slot = np.argsort(slot_of, axis=1)
    goal0 = scenario.slot_positions(scenario.leader.pose[0], slot_of)
    run_s = np.linalg.norm(goal0 - follower_pose[..., :2], axis=-1) / speed_m_s + np.pi / cfg.omega_max_rad_s
    run_by_slot = np.take_along_axis(run_s, robot_of_slot, axis=1)
    t_platoon = np.zeros_like(run_by_slot)
    for head in platoons.heads:  # once per platoon, at reset
        members = platoons.head == head
        t_platoon[:, members] = run_by_slot[:, members].max(axis=1, keepdims=True)
    step = np.minimum(np.rint(t_platoon / cfg.dt_s).astype(np.int64), 10 * cfg.max_steps)
    leader_at, _ = scenario.leader.at(step)  # (B, N, 3), one per slot
    side = np.sign(scenario.slots[platoons.head, 1])
    shift = np.stack((np.full(n, -back_off_m), side * lateral_margin_m), axis=-1)
    spot_by_slot = compose(leader_at, scenario.slots + shift)
    return np.take_along_axis(spot_by_slot, slot_of[..., None], axis=1)
