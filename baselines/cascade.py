"""Cascade formation control (the paper's section III): the expert, for any N and formation.

Its phases (``Mode.TURN_TO_POP`` ... ``Mode.FOLLOW_LEADER``) are one law each,
dispatched by the phase; their transitions are :meth:`CascadeStrategy._update_phases`
and :meth:`CascadeStrategy._after_avoidance` (the table:
:data:`~cascade_env.core.modes.TRANSITIONS`, docs/control.md). The safety layer and
the slot-holding law are the base's (:mod:`baselines.formation`).
"""

from __future__ import annotations

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.fleet import Fleet, Scenario
from cascade_env.core.kinematics import compose, wrap_angle
from cascade_env.core.modes import AVOIDANCE_MODES, ON_THE_WAY, Mode
from cascade_env.core.planning import PopPlan

from .formation import FormationStrategy
from .state import CascadeState, state_field

__all__ = ["CascadeStrategy"]


# Rows of a 2-D array, by flat follower indices: ``a.take(rows, axis=0)`` gathers them
# several times faster than ``a[rows]`` at large batches (numpy's fancy indexing copies
# each row as a subspace); writes go column by column, faster than ``a[rows] = x`` too.
def _set_rows(a: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """``a[rows] = values`` for a 2-D ``a``, one 1-D assignment per column."""
    for c in range(a.shape[1]):  # the coordinates (2), not the followers
        a[:, c][rows] = values[:, c]


class CascadeStrategy(FormationStrategy):
    """Cascade formation control (the paper's section III), for any N and formation.

    Plan, at each episode start, from the initial positions and the formation goal:

    * platoons are the formation's chains of slots behind one another
      (:func:`~cascade_env.core.formations.decompose_platoons`); which follower
      holds which slot is the fleet's ``slot_of``, and its front member, the
      sub-leader, goes first among them (``Fleet.priority``: under the ``"optimal"``
      assignment, which puts the lowest index in front, the index);
    * each platoon's P.O.P is its formation slots, shifted back by
      ``pop_back_off_m`` and outward by ``pop_lateral_margin_m`` (so platoons
      organize apart), placed where the leader will be when the slowest member
      can have arrived (distance / ``pop_speed_m_s`` plus a half turn).

    Phases of each follower (recorded in ``mode``; one method each, dispatched by :class:`Mode`):

    1. ``TURN_TO_POP``: turn in place toward its spot at the P.O.P by feed-forward,
       ``omega = clip(dtheta / dt, +-omega_max)``, ``v = 0``, until within
       ``turn_tolerance_rad`` of the line's heading (the feed-forward ends on it
       exactly; the tolerance serves states another policy drove to, in DAgger),
       or until it is more than ``turn_drift_m`` from where the turn began (only
       another policy moves it while turning: without this a learner that never
       turns exactly in place would leave the expert turning for ever);
    2. ``GO_TO_POP``: Kanayama tracking of a reference moving along the straight
       line at ``pop_speed_m_s`` (``omega_r = 0``), never more than
       ``reference_lead_m`` ahead of the robot's own progress along the line;
    3. a member whose control point enters its predecessor's platoon circle
       (radius: slot distance + clearance radius), or that reaches its spot,
       switches to ``FOLLOW_PREDECESSOR``: VR tracking of its slot's reference robot
       from the robot ahead in its platoon (:meth:`_track_slot`);
    4. a sub-leader that reaches its P.O.P switches to ``FOLLOW_LEADER``: the same,
       from the leader. Both hold the slot exactly on curved leader paths. A
       follower more than ``approach_radius_m`` (default 1 m) from a slot with a
       longer lever tracks it with a short one first (:meth:`_approach`): far from
       its slot, the long lateral lever of a wide formation drives it backwards.

    The hybrid's detection and avoidance stay on underneath; a follower that
    avoided while on its way to the P.O.P turns toward it again afterwards. Its
    brake stops ``brake_margin_m = 0.15`` m from body contact (the hybrid's 0.05 m),
    which leaves a policy imitating it 15 cm, not 5, between braking and a
    collision. Three deadlock breakers are on (docs/control.md): yielding
    (``yield_speed_m_s``, default half of ``v_max_m_s``: a robot that blocks a
    higher-priority one for ``yield_after_s`` gets out of its way, and a yielder
    wedged in asks the robot that holds its way out to make way too), the detour
    round a pair when l-l would hold the follower in front of them, and the
    squeeze (``squeeze_after_s``, default 5 s: a follower boxed in among robots
    that hold their slots slips through a gap at a smaller separation).

    Every decision lives in its :class:`~baselines.state.CascadeState` (``state``);
    ``display_mode`` shows the sub-states (``APPROACH``, ``TURN_AROUND``, ``DETOUR``,
    ``SQUEEZE``) over the modes they refine.
    """

    name = "cascade"

    def __init__(self, config: CascadeFormationConfig, *, pop_speed_m_s: float | None = None,
                 pop_back_off_m: float | None = None, pop_lateral_margin_m: float | None = None,
                 exempt_predecessor: bool = True, turn_tolerance_rad: float = 0.02, reference_lead_m: float = 1.0,
                 turn_drift_m: float = 0.1, brake_margin_m: float = 0.15, yield_speed_m_s: float | None = None,
                 detour: bool = True, turn_around: bool = True, squeeze_after_s: float | None = 5.0,
                 approach_radius_m: float | None = 1.0, **kwargs) -> None:
        if yield_speed_m_s is None:
            yield_speed_m_s = 0.5 * config.v_max_m_s
        super().__init__(config, brake_margin_m=brake_margin_m, yield_speed_m_s=yield_speed_m_s, detour=detour,
                         turn_around=turn_around, squeeze_after_s=squeeze_after_s,
                         approach_radius_m=approach_radius_m, **kwargs)
        if not turn_drift_m > 0.0:
            raise ValueError(f"turn_drift_m must be > 0, got {turn_drift_m!r}")
        self.turn_drift_m = float(turn_drift_m)
        if not 0.0 < turn_tolerance_rad < np.pi:
            raise ValueError(f"turn_tolerance_rad must be in (0, pi), got {turn_tolerance_rad!r}")
        if not reference_lead_m > 0.0:
            raise ValueError(f"reference_lead_m must be > 0, got {reference_lead_m!r}")
        self.turn_tolerance_rad = float(turn_tolerance_rad)
        self.reference_lead_m = float(reference_lead_m)
        self.exempt_predecessor = exempt_predecessor
        self._pop_args = dict(speed_m_s=pop_speed_m_s, back_off_m=pop_back_off_m, lateral_margin_m=pop_lateral_margin_m)
        plan = PopPlan(Scenario(config), **self._pop_args)  # the arguments validated now, the defaults filled in
        self._pop_plan: PopPlan | None = None
        self.pop_speed_m_s = plan.speed_m_s  # the plan's reference speed (its default: 0.7 v_max)

    def _new_state(self) -> CascadeState:
        return CascadeState(self.config.n_followers, self.dtype)

    pop_xy = state_field("pop_xy", "``(B, N, 2)`` each follower's spot at its platoon's P.O.P, world m (its plan).")

    @property
    def plans_as_task(self) -> bool:
        """Whether this strategy's P.O.P's are the task's own plan (default P.O.P settings)."""
        return all(value is None for value in self._pop_args.values())

    def reset(self, fleet: Fleet, env_mask: np.ndarray | None = None, pop_xy: np.ndarray | None = None) -> None:
        """Plan for the envs in ``env_mask`` (all when ``None``).

        ``pop_xy`` ``(k, N, 2)``: the P.O.P spots of those envs, where the caller hands the
        plan over (the task's, :meth:`~cascade_env.core.task.FormationTask.plan`, for a
        strategy of :attr:`plans_as_task`); otherwise they are planned here from the fleet.
        """
        if self._pop_plan is None or self._pop_plan.scenario is not fleet.scenario:
            self._pop_plan = PopPlan(fleet.scenario, **self._pop_args)
        super().reset(fleet, env_mask)  # the phases and modes start at TURN_TO_POP
        state = self.state
        idx = np.arange(fleet.batch_size) if env_mask is None else np.flatnonzero(np.asarray(env_mask))
        state.pred_robot[idx] = np.maximum(fleet.pred_robot[idx] - 1, 0)
        rel = fleet.pred_offset[idx]
        state.pred_offset[idx] = rel
        state.join_radius[idx] = np.linalg.norm(rel, axis=-1) + self.config.clearance_radius_m
        state.is_head[idx] = fleet.is_head[idx]
        state.pop_xy[idx] = (self._pop_plan(fleet.follower_pose[idx], fleet.slot_of[idx], fleet.variant[idx])
                             if pop_xy is None else pop_xy)
        state.turn_origin[idx] = fleet.follower_pose[idx, :, :2]
        self._plan_lines(fleet, idx)

    def _plan_lines(self, fleet: Fleet, idx) -> None:
        """Aim the straight line to the P.O.P from where each selected follower stands now."""
        pos = fleet.follower_pose[..., :2][idx]
        delta = self.state.pop_xy[idx] - pos
        self.state.line_start[idx] = pos
        heading = np.arctan2(delta[..., 1], delta[..., 0])
        self.state.line_heading[idx] = heading
        self.state.line_cos[idx], self.state.line_sin[idx] = np.cos(heading), np.sin(heading)
        self.state.line_length[idx] = np.hypot(delta[..., 0], delta[..., 1])
        self.state.ref_progress[idx] = 0.0

    def _update_phases(self, fleet: Fleet, pose: np.ndarray) -> None:
        """Phase changes of the followers still on their way (turning or going to the P.O.P)."""
        n = self.config.n_followers
        phase = self.state.phase.reshape(-1)
        rows = np.flatnonzero(ON_THE_WAY.of(phase))
        if not len(rows):
            return
        me = pose.take(rows, axis=0)
        line_heading = self.state.line_heading.reshape(-1)
        # Turning in place does not move the robot, so aiming every step is aiming once.
        turning = rows[phase[rows] == Mode.TURN_TO_POP]
        if len(turning):
            turner = pose.take(turning, axis=0)
            delta = self.state.pop_xy.reshape(-1, 2).take(turning, axis=0) - turner[:, :2]
            line_heading[turning] = np.arctan2(delta[:, 1], delta[:, 0])
            # 1 -> 2: the feed-forward turn is complete (it ends exactly on the line's heading),
            # or the robot has left the spot it turns on: another policy drives it (DAgger),
            # and a turn in place would never end; the line is then aimed from where it is.
            origin = self.state.turn_origin.reshape(-1, 2).take(turning, axis=0)
            moved = np.hypot(*(turner[:, :2] - origin).T) > self.turn_drift_m
            turned = turning[(np.abs(wrap_angle(line_heading[turning] - turner[:, 2])) < self.turn_tolerance_rad)
                             | moved]
            if len(turned):
                b_idx, j_idx = np.divmod(turned, n)
                self._plan_lines(fleet, (b_idx, j_idx))
                phase[turned] = Mode.GO_TO_POP
        # 2 -> 3 / 4: arrival at the spot (the line's end reached or passed).
        start = self.state.line_start.reshape(-1, 2).take(rows, axis=0)
        cos, sin = self.state.line_cos.reshape(-1)[rows], self.state.line_sin.reshape(-1)[rows]
        along = (me[:, 0] - start[:, 0]) * cos + (me[:, 1] - start[:, 1]) * sin
        arrived = (phase[rows] == Mode.GO_TO_POP) & (along >= self.state.line_length.reshape(-1)[rows])
        # Members join their predecessor on entering its platoon circle.
        is_head = self.state.is_head.reshape(-1)[rows]
        pred = pose.take((rows // n) * n + self.state.pred_robot.reshape(-1)[rows], axis=0)
        gap = np.hypot(me[:, 0] - pred[:, 0], me[:, 1] - pred[:, 1])
        joined = ~is_head & (gap < self.state.join_radius.reshape(-1)[rows])
        new = np.where(arrived & is_head, Mode.FOLLOW_LEADER,
                       np.where((arrived | joined) & ~is_head, Mode.FOLLOW_PREDECESSOR, phase[rows]))
        phase[rows] = new

    def nominal(self, fleet: Fleet, vel: np.ndarray, pose: np.ndarray | None = None):
        """Each follower's law by its phase: one method per :class:`Mode`, on the rows in that phase."""
        pose = fleet.follower_pose.reshape(-1, 3) if pose is None else pose
        self._update_phases(fleet, pose)
        m = fleet.batch_size * self.config.n_followers
        phase = self.state.phase.reshape(-1)
        v, w, goal = np.zeros(m, dtype=self.dtype), np.zeros(m, dtype=self.dtype), np.empty((m, 2), dtype=self.dtype)
        for mode, law in self._laws.items():
            rows = np.flatnonzero(phase == mode)
            if len(rows):
                v[rows], w[rows], goal_xy = law(fleet, vel, pose, rows)
                _set_rows(goal, rows, goal_xy)
        return v, w, goal

    @property
    def _laws(self):
        return {Mode.FOLLOW_LEADER: self._follow_leader, Mode.FOLLOW_PREDECESSOR: self._follow_predecessor,
                Mode.GO_TO_POP: self._go_to_pop, Mode.TURN_TO_POP: self._turn_to_pop}

    def _follow_leader(self, fleet: Fleet, vel: np.ndarray, pose: np.ndarray, rows: np.ndarray):
        """Phase 4, a sub-leader holding its slot: its reference tracked from the leader."""
        return self.follow_leader(fleet, vel, rows, pose=pose)

    def _follow_predecessor(self, fleet: Fleet, vel: np.ndarray, pose: np.ndarray, rows: np.ndarray):
        """Phase 3, a platoon member: its slot's reference tracked from the robot ahead in its platoon."""
        n = self.config.n_followers
        env = rows // n
        pred = env * n + self.state.pred_robot.reshape(-1)[rows]
        p_pose = pose.take(pred, axis=0)
        p_cos, p_sin = np.cos(p_pose[:, 2]), np.sin(p_pose[:, 2])  # once, for its velocity and the goal
        p_speed = vel[:, 1:, 0].reshape(-1).take(pred)
        p_vel = np.stack((p_speed * p_cos, p_speed * p_sin), axis=-1)
        rel = self.state.pred_offset.reshape(-1, 2).take(rows, axis=0)
        slot_key = fleet.slot_key.reshape(-1).take(rows)
        vr_offset = fleet.scenario.platoon_vr_offset.take(slot_key, axis=0).astype(self.dtype, copy=False)
        v, w = self._track_slot(fleet, vel, env, slot_key, pose.take(rows, axis=0), p_pose[:, :2], p_vel, rel,
                                vr_offset, rows)
        return v, w, compose(p_pose, rel, p_cos, p_sin)

    def _go_to_pop(self, fleet: Fleet, vel: np.ndarray, pose: np.ndarray, rows: np.ndarray):
        """Phase 2: Kanayama tracking of a reference on the straight line to the P.O.P (``omega_r = 0``)."""
        heading = self.state.line_heading.reshape(-1)[rows]
        cos, sin = self.state.line_cos.reshape(-1)[rows], self.state.line_sin.reshape(-1)[rows]
        progress = self.state.ref_progress.reshape(-1)
        start = self.state.line_start.reshape(-1, 2).take(rows, axis=0)
        ref = np.empty((len(rows), 3), dtype=self.dtype)
        ref[:, 0] = start[:, 0] + progress[rows] * cos
        ref[:, 1] = start[:, 1] + progress[rows] * sin
        ref[:, 2] = heading
        me = pose.take(rows, axis=0)
        v, w = self.kanayama(me, ref, self.pop_speed_m_s, 0.0)
        # The reference waits for a robot that lags (under another policy, in DAgger):
        # it never runs more than ``reference_lead_m`` ahead of the robot's own progress.
        along = (me[:, 0] - start[:, 0]) * cos + (me[:, 1] - start[:, 1]) * sin
        progress[rows] = np.minimum(progress[rows] + self.pop_speed_m_s * self.config.dt_s,
                                    along + self.reference_lead_m)
        return v, w, self.state.pop_xy.reshape(-1, 2).take(rows, axis=0)

    def _turn_to_pop(self, fleet: Fleet, vel: np.ndarray, pose: np.ndarray, rows: np.ndarray):
        """Phase 1: turning in place, feed-forward by the remaining angle, completed within the limit."""
        cfg = self.config
        turn = wrap_angle(self.state.line_heading.reshape(-1)[rows] - pose[:, 2].take(rows))
        w = np.clip(turn / cfg.dt_s, -cfg.omega_max_rad_s, cfg.omega_max_rad_s)
        return np.zeros(len(rows), dtype=self.dtype), w, self.state.pop_xy.reshape(-1, 2).take(rows, axis=0)

    def _conflict_mask(self, fleet: Fleet, rows: np.ndarray) -> np.ndarray | bool:
        # A member VR-following its predecessor keeps its slot distance from it by
        # construction (the paper's Fig. 3 argument), so that contact is no conflict.
        if not self.exempt_predecessor:
            return True
        mask = np.ones((len(rows), self.config.n_robots), dtype=bool)
        follow = self.state.phase.reshape(-1)[rows] == Mode.FOLLOW_PREDECESSOR
        mask[np.flatnonzero(follow), self.state.pred_robot.reshape(-1)[rows[follow]] + 1] = False
        return mask

    def _after_avoidance(self, fleet: Fleet, mode: np.ndarray) -> None:
        # A follower that had to avoid on its way to the P.O.P turns toward it again
        # from wherever avoidance left it (TURN_TO_POP re-aims every step).
        avoided = AVOIDANCE_MODES.of(mode) & ON_THE_WAY.of(self.state.phase)
        if avoided.any():
            self.state.phase[avoided] = Mode.TURN_TO_POP
            self.state.turn_origin[avoided] = fleet.follower_pose[..., :2][avoided]
