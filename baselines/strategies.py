"""Formation strategies, batched over ``(envs, followers)``: VR-only, hybrid, cascade.

Each strategy holds its per-follower decisions as arrays (modes, plans) and
maps the fleet's state to commands ``(B, N, 2)`` ``(v_m_s, omega_rad_s)`` for
all envs at once. One code path serves one env (B = 1) or thousands.

Priority (paper assumption IV): the leader first, then follower 0, 1, ... A
follower whose clearance circle touches that of a higher-priority robot (the
paper's detection) avoids: l-phi about one conflicting robot, l-l about two.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.fleet import Fleet, Scenario
from cascade_env.core.planning import PopPlan
from cascade_env.core.kinematics import compose, heading_vector, wrap_angle

from .controllers import (
    KanayamaTracking,
    SeparationBearingControl,
    SeparationSeparationControl,
    VirtualRobotTracking,
)

__all__ = ["Mode", "AVOIDANCE_MODES", "FormationStrategy", "VROnlyStrategy", "HybridStrategy", "CascadeStrategy",
           "STRATEGIES", "make_strategy"]


class Mode(IntEnum):
    """What a follower is doing, recorded at every step."""

    TURN_TO_POP = 0  #: turning in place toward its P.O.P (feed-forward)
    GO_TO_POP = 1  #: Kanayama tracking of the straight line to its P.O.P
    FOLLOW_PREDECESSOR = 2  #: VR-following the robot ahead in its platoon (its sub-leader)
    FOLLOW_LEADER = 3  #: VR-following the leader (holding its slot)
    L_PHI = 4  #: avoiding one higher-priority robot (separation-bearing)
    L_L = 5  #: avoiding two higher-priority robots (separation-separation)


AVOIDANCE_MODES = (Mode.L_PHI, Mode.L_L)


class FormationStrategy:
    """Base of the batched strategies: a nominal law per phase, under an optional avoidance layer.

    Args:
        config: the scenario config (limits, radii, time step).
        avoidance: whether the detection/avoidance safety layer runs.
        vr_gain_per_s: gain ``K`` of VR tracking.
        avoid_hysteresis_m: a follower in avoidance goes back to its nominal law
            only once the circles are this far apart; l-phi and l-l hold a
            separation of ``2 clearance_radius_m + 2 avoid_hysteresis_m``.
    """

    name = "strategy"

    def __init__(self, config: CascadeFormationConfig, *, avoidance: bool = True, vr_gain_per_s: float = 1.0,
                 avoid_hysteresis_m: float = 0.05, brake_gain_per_s: float | None = 2.0) -> None:
        if not avoid_hysteresis_m >= 0:
            raise ValueError(f"avoid_hysteresis_m must be >= 0, got {avoid_hysteresis_m!r}")
        if brake_gain_per_s is not None and not brake_gain_per_s > 0:
            raise ValueError(f"brake_gain_per_s must be > 0 or None (no brake), got {brake_gain_per_s!r}")
        self.brake_gain_per_s = brake_gain_per_s
        self.config = config
        self.avoidance = avoidance
        limits = dict(v_max_m_s=config.v_max_m_s, omega_max_rad_s=config.omega_max_rad_s)
        self.vr = VirtualRobotTracking(gain_per_s=vr_gain_per_s, **limits)
        self.l_phi = SeparationBearingControl(**limits)
        self.l_l = SeparationSeparationControl(**limits)
        self.kanayama = KanayamaTracking(**limits)
        self.avoid_hysteresis_m = float(avoid_hysteresis_m)
        n = config.n_followers
        # higher[j, i]: robot i (0 = leader) has priority over follower j (robot j + 1).
        self._higher = np.tril(np.ones((n + 1, n + 1), dtype=bool), k=-1)[1:]
        self.mode = np.zeros((0, n), dtype=np.int8)
        self.phase = np.zeros((0, n), dtype=np.int8)

    # -- episode start --------------------------------------------------------------
    def reset(self, fleet: Fleet, env_mask: np.ndarray | None = None) -> None:
        """Plan for the envs in ``env_mask`` (all when ``None``) from the fleet's current state."""
        b, n = fleet.batch_size, self.config.n_followers
        if self.mode.shape != (b, n):
            self.mode = np.zeros((b, n), dtype=np.int8)
            self.phase = np.zeros((b, n), dtype=np.int8)
        idx = slice(None) if env_mask is None else np.asarray(env_mask)
        self.phase[idx] = Mode.FOLLOW_LEADER
        self.mode[idx] = Mode.FOLLOW_LEADER

    # -- shared pieces --------------------------------------------------------------
    @staticmethod
    def velocities(fleet: Fleet) -> np.ndarray:
        """``(B, R, 2)`` velocities as the robots communicate them (assumption V).

        Followers report the command they last applied; the leader its trajectory's
        command for the step about to be taken.
        """
        vel = fleet.command.copy()
        vel[:, 0] = fleet.scenario.leader.command[fleet.step_count]
        return vel

    def follow_leader(self, fleet: Fleet, vel: np.ndarray):
        """VR tracking of each follower's slot relative to the leader; also returns the slot positions."""
        slot = fleet.scenario.slots[fleet.slot_of]  # (B, N, 2)
        leader = fleet.leader_pose[:, None, :]
        target_vel = vel[:, :1, :1] * heading_vector(leader[..., 2])
        v, w = self.vr(fleet.follower_pose, leader[..., :2], target_vel, -slot[..., 0], -slot[..., 1])
        return v, w, compose(leader, slot)

    def nominal(self, fleet: Fleet, vel: np.ndarray):
        """``(v, omega, goal_xy)`` of the nominal law of every follower; goal is where it is heading."""
        return self.follow_leader(fleet, vel)

    def act(self, fleet: Fleet) -> np.ndarray:
        """Commands ``(B, N, 2)`` for every follower of every env, and update ``mode``."""
        vel = self.velocities(fleet)
        v, w, goal = self.nominal(fleet, vel)
        mode = self.phase.copy()
        if self.avoidance:
            dist = fleet.distances()[:, 1:, :]  # (B, N, R): follower j to robot i
            v, w, mode = self._avoid(fleet, dist, vel, v, w, goal, mode)
            if self.brake_gain_per_s is not None:
                v = self._brake(fleet, dist, v)
        self._after_avoidance(mode)
        self.mode = mode
        return np.stack((v, w), axis=-1)

    def _after_avoidance(self, mode: np.ndarray) -> None:
        """Hook for strategies whose phase depends on having avoided."""

    def _conflict_mask(self, fleet: Fleet) -> np.ndarray | bool:
        """Pairs ``(B, N, R)`` whose contact counts as a conflict (all, here)."""
        return True

    def _brake(self, fleet: Fleet, dist: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Limit each follower's own closing speed toward robots inside clearance contact.

        Our addition to the paper's safety layer (``brake_gain_per_s=None`` turns it
        off): with ``b`` the bearing of robot k from follower j, j's own part of the
        closing speed ``v cos b`` is held below ``gain (D - D_min)``, with
        ``D_min = 2 body_radius_m + avoid_hysteresis_m``, whatever the priorities.
        With equal speed limits a lower-priority robot cannot always outrun a
        higher-priority one that drives at it; this keeps the latter from doing so.
        """
        cfg = self.config
        pose = fleet.pose
        me = pose[:, 1:]
        dx = pose[:, None, :, 0] - me[..., None, 0]
        dy = pose[:, None, :, 1] - me[..., None, 1]
        closing = v[..., None] * (np.cos(me[..., None, 2]) * dx + np.sin(me[..., None, 2]) * dy) / dist
        near = (dist < 2.0 * cfg.clearance_radius_m) & (closing > 0.0)
        if not near.any():
            return v
        allowed = self.brake_gain_per_s * np.maximum(dist - 2.0 * cfg.body_radius_m - self.avoid_hysteresis_m, 0.0)
        scale = np.where(near, np.minimum(allowed / np.where(near, closing, 1.0), 1.0), 1.0).min(axis=-1)
        return v * scale

    def _avoid(self, fleet: Fleet, dist: np.ndarray, vel, v, w, goal, mode):
        cfg = self.config
        avoiding = (self.mode == Mode.L_PHI) | (self.mode == Mode.L_L)
        threshold = 2.0 * cfg.clearance_radius_m + np.where(avoiding, self.avoid_hysteresis_m, 0.0)
        conflict = (dist < threshold[..., None]) & self._higher & self._conflict_mask(fleet)
        n_conflict = conflict.sum(axis=-1)
        if not n_conflict.any():
            return v, w, mode
        masked = np.where(conflict, dist, np.inf)
        first = np.argmin(masked, axis=-1)
        b_idx = np.arange(fleet.batch_size)[:, None]
        pose, me = fleet.pose, fleet.follower_pose
        l_star = 2.0 * cfg.clearance_radius_m + 2.0 * self.avoid_hysteresis_m
        p1, v1 = pose[b_idx, first], vel[b_idx, first]
        # Steer around the conflicting robot toward the side where the goal lies.
        phi_star = wrap_angle(np.arctan2(goal[..., 1] - p1[..., 1], goal[..., 0] - p1[..., 0]) - p1[..., 2])
        v_phi, w_phi = self.l_phi(me, p1, v1[..., 0], v1[..., 1], l_star, phi_star)
        use_ll = n_conflict >= 2
        if use_ll.any():
            masked[b_idx, np.arange(masked.shape[1]), first] = np.inf
            second = np.argmin(masked, axis=-1)
            p2, v2 = pose[b_idx, second], vel[b_idx, second]
            v_ll, w_ll, singular = self.l_l(me, p1, v1[..., 0], p2, v2[..., 0], l_star, l_star)
            # Guard of the l-l singularity: l-phi about the nearer robot instead.
            use_ll &= ~singular
            v_phi = np.where(use_ll, v_ll, v_phi)
            w_phi = np.where(use_ll, w_ll, w_phi)
        avoid = n_conflict >= 1
        mode = np.where(use_ll, Mode.L_L, np.where(avoid, Mode.L_PHI, mode)).astype(np.int8)
        return np.where(avoid, v_phi, v), np.where(avoid, w_phi, w), mode


class VROnlyStrategy(FormationStrategy):
    """Every follower VR-tracks its slot behind the leader; no detection, no avoidance (the lower bound)."""

    name = "vr"

    def __init__(self, config: CascadeFormationConfig, **kwargs) -> None:
        super().__init__(config, avoidance=False, **kwargs)


class HybridStrategy(FormationStrategy):
    """The earlier hybrid strategy (paper refs. [2], [4]): VR tracking + l-phi + l-l.

    Every follower VR-tracks its slot behind the leader. When its clearance
    circle touches that of higher-priority robots it switches to l-phi about the
    nearest one, or l-l about the two nearest, steering toward the side of its
    goal, and back to VR once the circles are apart again.
    """

    name = "hybrid"


class CascadeStrategy(FormationStrategy):
    """Cascade formation control (the paper's section III), for any N and formation.

    Plan, at each episode start, from the initial positions and the formation goal:

    * platoons are the formation's chains of slots behind one another
      (:func:`~cascade_env.core.formations.decompose_platoons`); which follower
      holds which slot is the fleet's ``slot_of`` (the ``"optimal"`` assignment
      puts the platoon's highest-priority member in front: its sub-leader);
    * each platoon's P.O.P is its formation slots, shifted back by
      ``pop_back_off_m`` and outward by ``pop_lateral_margin_m`` (so platoons
      organize apart), placed where the leader will be when the slowest member
      can have arrived (distance / ``pop_speed_m_s`` plus a half turn).

    Phases of each follower (recorded in ``mode``):

    1. ``TURN_TO_POP``: turn in place toward its spot at the P.O.P by feed-forward,
       ``omega = clip(dtheta / dt, +-omega_max)``, ``v = 0``;
    2. ``GO_TO_POP``: Kanayama tracking of a reference moving along the straight
       line at ``pop_speed_m_s`` (``omega_r = 0``);
    3. a member whose control point enters its predecessor's platoon circle
       (radius: slot distance + clearance radius), or that reaches its spot,
       switches to ``FOLLOW_PREDECESSOR``: VR-following the robot ahead in its
       platoon with the slot offset between them;
    4. a sub-leader that reaches its P.O.P switches to ``FOLLOW_LEADER``.

    The hybrid's detection and avoidance stay on underneath; a follower that
    avoided while on its way to the P.O.P turns toward it again afterwards.
    """

    name = "cascade"

    def __init__(self, config: CascadeFormationConfig, *, pop_speed_m_s: float | None = None,
                 pop_back_off_m: float | None = None, pop_lateral_margin_m: float | None = None,
                 exempt_predecessor: bool = True, **kwargs) -> None:
        super().__init__(config, **kwargs)
        self.exempt_predecessor = exempt_predecessor
        self._pop_args = dict(speed_m_s=pop_speed_m_s, back_off_m=pop_back_off_m, lateral_margin_m=pop_lateral_margin_m)
        PopPlan(Scenario(config), **self._pop_args)  # validate the arguments now
        self._pop_plan: PopPlan | None = None
        self.pop_speed_m_s = 0.7 * config.v_max_m_s if pop_speed_m_s is None else float(pop_speed_m_s)
        n = config.n_followers
        self.pop_xy = np.zeros((0, n, 2))
        self.line_start = np.zeros((0, n, 2))
        self.line_heading = np.zeros((0, n))
        self.line_length = np.zeros((0, n))
        self.ref_progress = np.zeros((0, n))
        self.robot_of_slot = np.zeros((0, n), dtype=np.int64)

    def reset(self, fleet: Fleet, env_mask: np.ndarray | None = None) -> None:
        b, n = fleet.batch_size, self.config.n_followers
        if self.pop_xy.shape[0] != b:
            self.pop_xy = np.zeros((b, n, 2))
            self.line_start = np.zeros((b, n, 2))
            self.line_heading = np.zeros((b, n))
            self.line_length = np.zeros((b, n))
            self.ref_progress = np.zeros((b, n))
            self.robot_of_slot = np.zeros((b, n), dtype=np.int64)
        if self._pop_plan is None or self._pop_plan.scenario is not fleet.scenario:
            self._pop_plan = PopPlan(fleet.scenario, **self._pop_args)
        super().reset(fleet, env_mask)
        idx = np.arange(b) if env_mask is None else np.flatnonzero(np.asarray(env_mask))
        slot_of = fleet.slot_of[idx]
        self.robot_of_slot[idx] = np.argsort(slot_of, axis=1)
        self.pop_xy[idx] = self._pop_plan(fleet.follower_pose[idx], slot_of)
        self.phase[idx] = Mode.TURN_TO_POP
        self.mode[idx] = Mode.TURN_TO_POP
        self._plan_lines(fleet, idx)

    def _plan_lines(self, fleet: Fleet, idx) -> None:
        """Aim the straight line to the P.O.P from where each selected follower stands now."""
        pos = fleet.follower_pose[..., :2][idx]
        delta = self.pop_xy[idx] - pos
        self.line_start[idx] = pos
        self.line_heading[idx] = np.arctan2(delta[..., 1], delta[..., 0])
        self.line_length[idx] = np.hypot(delta[..., 0], delta[..., 1])
        self.ref_progress[idx] = 0.0

    def _update_phases(self, fleet: Fleet) -> None:
        cfg, scenario = self.config, fleet.scenario
        pose = fleet.follower_pose
        phase = self.phase
        is_head = scenario.platoons.parent[fleet.slot_of] < 0
        # Turning in place does not move the robot, so aiming every step is aiming once.
        in_turn = phase == Mode.TURN_TO_POP
        delta = self.pop_xy - pose[..., :2]
        self.line_heading = np.where(in_turn, np.arctan2(delta[..., 1], delta[..., 0]), self.line_heading)
        # 1 -> 2: the feed-forward turn is complete (it ends exactly on the line's heading).
        turned = in_turn & (np.abs(wrap_angle(self.line_heading - pose[..., 2])) < 1e-9)
        if turned.any():
            self._plan_lines(fleet, turned)
            self.phase[turned] = Mode.GO_TO_POP
        phase = self.phase
        # 2 -> 3 / 4: arrival at the spot (the line's end reached or passed).
        along = np.einsum("bnk,bnk->bn", pose[..., :2] - self.line_start, heading_vector(self.line_heading))
        arrived = (phase == Mode.GO_TO_POP) & (along >= self.line_length)
        # Members join their predecessor on entering its platoon circle.
        parent_slot = scenario.platoons.parent[fleet.slot_of]
        parent_robot = np.take_along_axis(self.robot_of_slot, np.maximum(parent_slot, 0), axis=1)
        b_idx = np.arange(fleet.batch_size)[:, None]
        gap = np.linalg.norm(pose[..., :2] - pose[b_idx, parent_robot, :2], axis=-1)
        rel = scenario.slots[fleet.slot_of] - scenario.slots[np.maximum(parent_slot, 0)]
        join_radius = np.linalg.norm(rel, axis=-1) + cfg.clearance_radius_m
        joined = (~is_head) & (phase <= Mode.GO_TO_POP) & (gap < join_radius)
        self.phase = np.where(arrived & is_head, Mode.FOLLOW_LEADER,
                              np.where(arrived | joined, np.where(is_head, phase, Mode.FOLLOW_PREDECESSOR),
                                       self.phase)).astype(np.int8)

    def nominal(self, fleet: Fleet, vel: np.ndarray):
        self._update_phases(fleet)
        cfg, scenario = self.config, fleet.scenario
        pose = fleet.follower_pose
        phase = self.phase
        v_lead, w_lead, goal_lead = self.follow_leader(fleet, vel)
        # Turning in place: feed-forward by the remaining angle, completed within the limit.
        turn = wrap_angle(self.line_heading - pose[..., 2])
        w_turn = np.clip(turn / cfg.dt_s, -cfg.omega_max_rad_s, cfg.omega_max_rad_s)
        # Straight line to the P.O.P: Kanayama with omega_r = 0.
        ref = np.empty_like(pose)
        ref[..., :2] = self.line_start + self.ref_progress[..., None] * heading_vector(self.line_heading)
        ref[..., 2] = self.line_heading
        v_go, w_go = self.kanayama(pose, ref, self.pop_speed_m_s, 0.0)
        # VR-following the predecessor with the slot offset between them.
        parent_slot = np.maximum(scenario.platoons.parent[fleet.slot_of], 0)
        parent_robot = np.take_along_axis(self.robot_of_slot, parent_slot, axis=1)
        b_idx = np.arange(fleet.batch_size)[:, None]
        p_pose = fleet.follower_pose[b_idx, parent_robot]
        p_vel = vel[:, 1:][b_idx, parent_robot]
        rel = scenario.slots[fleet.slot_of] - scenario.slots[parent_slot]
        follow = phase == Mode.FOLLOW_PREDECESSOR
        # Heads never follow a predecessor; give them a valid offset so the VR law is defined.
        l_pred = np.where(follow, -rel[..., 0], 1.0)
        v_pred, w_pred = self.vr(pose, p_pose[..., :2], p_vel[..., :1] * heading_vector(p_pose[..., 2]),
                                 l_pred, -rel[..., 1])
        goal_pred = compose(p_pose, rel)
        choose = [phase == Mode.TURN_TO_POP, phase == Mode.GO_TO_POP, follow]
        v = np.select(choose, [np.zeros_like(v_go), v_go, v_pred], v_lead)
        w = np.select(choose, [w_turn, w_go, w_pred], w_lead)
        goal = np.select([c[..., None] for c in choose], [self.pop_xy, self.pop_xy, goal_pred], goal_lead)
        self.ref_progress = np.where(phase == Mode.GO_TO_POP, self.ref_progress + self.pop_speed_m_s * cfg.dt_s,
                                     self.ref_progress)
        return v, w, goal

    def _conflict_mask(self, fleet: Fleet) -> np.ndarray | bool:
        # A member VR-following its predecessor keeps its slot distance from it by
        # construction (the paper's Fig. 3 argument), so that contact is no conflict.
        if not self.exempt_predecessor:
            return True
        follow = self.phase == Mode.FOLLOW_PREDECESSOR
        parent_slot = np.maximum(fleet.scenario.platoons.parent[fleet.slot_of], 0)
        parent_robot = np.take_along_axis(self.robot_of_slot, parent_slot, axis=1) + 1
        mask = np.ones((fleet.batch_size, self.config.n_followers, self.config.n_robots), dtype=bool)
        b, j = np.nonzero(follow)
        mask[b, j, parent_robot[b, j]] = False
        return mask

    def _after_avoidance(self, mode: np.ndarray) -> None:
        # A follower that had to avoid on its way to the P.O.P turns toward it again
        # from wherever avoidance left it (TURN_TO_POP re-aims every step).
        avoided = (mode >= Mode.L_PHI) & (self.phase <= Mode.GO_TO_POP)
        self.phase = np.where(avoided, Mode.TURN_TO_POP, self.phase).astype(np.int8)


STRATEGIES = {"vr": VROnlyStrategy, "hybrid": HybridStrategy, "cascade": CascadeStrategy}


def make_strategy(name: str, config: CascadeFormationConfig, **kwargs) -> FormationStrategy:
    """A strategy by name: ``vr``, ``hybrid`` or ``cascade``."""
    if name not in STRATEGIES:
        raise ValueError(f"strategy must be one of {sorted(STRATEGIES)}, got {name!r}")
    return STRATEGIES[name](config, **kwargs)
