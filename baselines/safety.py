"""The safety layer under every nominal law, and the cascade's deadlock breakers.

A mixin of :class:`~baselines.formation.FormationStrategy`, in the order
:meth:`~baselines.formation.FormationStrategy.act` runs it (docs/control.md,
"Priority, detection and the safety layer"):

1. detection and avoidance (:meth:`SafetyLayer._avoid`): l-phi about one
   conflicting higher-priority robot, l-l about two; the cascade's detour round a
   pair (``Mode.DETOUR``) and squeeze between two (``Mode.SQUEEZE``) are its sub-states;
2. the brake (:meth:`SafetyLayer._brake`) on every follower's closing speed;
3. the deadlock breaker (:meth:`SafetyLayer._break_deadlocks`): yielding, and a wedged
   yielder's request to the robot that holds its way out.

Each runs only on the followers near another robot (flat indices into the ``B N``
followers), so the cost follows what the fleet is doing: avoidance, rare, costs little.
"""

from __future__ import annotations

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.fleet import Fleet
from cascade_env.core.kinematics import wrap_angle
from cascade_env.core.modes import HELD_OFF, Mode

from .controllers import SeparationBearingControl, SeparationSeparationControl
from .state import FollowerState, Step

__all__ = ["SafetyLayer"]


class SafetyLayer:
    """Detection, l-phi / l-l avoidance, the brake and yielding, on the flat rows of a :class:`~baselines.state.Step`.

    Reads of its host (:class:`~baselines.formation.FormationStrategy`): ``config``,
    ``state``, the laws ``l_phi`` and ``l_l``, and the safety parameters it validates.
    """

    config: CascadeFormationConfig
    state: FollowerState
    l_phi: SeparationBearingControl
    l_l: SeparationSeparationControl
    avoidance: bool
    avoid_hysteresis_m: float
    brake_gain_per_s: float | None
    brake_margin_m: float
    yield_speed_m_s: float | None
    yield_turn_rad_s: float | None
    yield_below: float
    detour: bool
    squeeze_after_steps: int | None
    squeeze_ramp_steps: int
    squeeze_separation_m: float
    _yield_after_steps: int

    # -- the phases act() runs ------------------------------------------------------
    def _safety_layer(self, step: Step) -> None:
        """Detection and avoidance, then the brake, for the followers within reach of another robot."""
        if not self.avoidance:
            return
        cfg, fleet = self.config, step.fleet
        # (B N,) in env-major order, like the flat rows below.
        near = fleet.dist_rnb.min(axis=0).T.reshape(-1) < 2.0 * cfg.clearance_radius_m + self.avoid_hysteresis_m
        rows = np.flatnonzero(near)
        if not len(rows):
            return
        step.rows = rows
        step.near_dist = fleet.dist_rnb[:, rows % cfg.n_followers, rows // cfg.n_followers].T  # (rows, R)
        self._avoid(fleet, step.pose, rows, step.near_dist, step.vel, step.v, step.w, step.goal, step.mode)
        if self.brake_gain_per_s is not None:
            step.scale, step.limiter = self._brake(fleet, step.pose, rows, step.near_dist, step.v)

    def _break_deadlocks(self, step: Step) -> None:
        """Yielding (it needs the brake's figures), and a wedged yielder's request to make way."""
        if self.yield_speed_m_s is None or step.scale is None:
            return
        fleet, pose, rows = step.fleet, step.pose, step.rows
        yielder, root = self._yield(fleet, pose, rows, step.scale, step.limiter, step.v, step.w, step.mode,
                                    step.held, step.asked_by)
        if not len(yielder):
            return
        # The brake again, on the way out, toward the others.
        at = np.searchsorted(rows, yielder)
        out_scale, out_limiter = self._brake(fleet, pose, yielder, step.near_dist[at], step.v)
        # A yielder wedged in (its way out held by a follower of lower priority than the
        # robot it makes way for) asks that one to make way for the same robot at the
        # next step: a knot unwinds from its inside out.
        n = self.config.n_followers
        env = yielder // n
        wedged = (out_scale < self.yield_below) & (fleet.priority[env, out_limiter] > fleet.priority[env, root])
        if wedged.any():
            asked = env[wedged] * n + out_limiter[wedged] - 1
            self.state.asked_by.reshape(-1)[asked] = root[wedged]

    # -- the laws ---------------------------------------------------------------------
    def _conflict_mask(self, fleet: Fleet, rows: np.ndarray) -> np.ndarray | bool:
        """Which pairs ``(len(rows), R)`` of followers ``rows`` count as conflicts (all, here)."""
        return True

    def _brake(self, fleet: Fleet, pose: np.ndarray, rows: np.ndarray, dist: np.ndarray, v: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """Limit each follower's own closing speed toward robots inside clearance contact (in place).

        Our addition to the paper's safety layer (``brake_gain_per_s=None`` turns it
        off): with ``b`` the bearing of robot k from follower j, j's own part of the
        closing speed ``v cos b`` is held below ``gain (D - D_min)``, with
        ``D_min = 2 body_radius_m + brake_margin_m``, whatever the priorities.
        With equal speed limits a lower-priority robot cannot always outrun a
        higher-priority one that drives at it; this keeps the latter from doing so.
        Inside ``D_min`` the limit is negative: a robot that would drive on backs
        off instead (at most as fast as it would have driven), so a state closer
        than ``D_min``, which the expert's own runs do not reach, is labelled with
        the way out rather than with standing still.
        """
        cfg, n = self.config, self.config.n_followers
        j, env = rows % n, rows // n
        dx, dy = fleet.rel_x_rnb[:, j, env].T, fleet.rel_y_rnb[:, j, env].T  # (rows, R)
        theta = pose[rows, 2:3]
        vr = v[rows]
        closing = vr[:, None] * (np.cos(theta) * dx + np.sin(theta) * dy) / dist
        near = (dist < 2.0 * cfg.clearance_radius_m) & (closing > 0.0)
        if not near.any():
            return np.ones(len(rows), dtype=dist.dtype), np.zeros(len(rows), dtype=np.int64)
        allowed = self.brake_gain_per_s * (dist - 2.0 * cfg.body_radius_m - self.brake_margin_m)
        ratio = np.where(near, np.clip(allowed / np.where(near, closing, 1.0), -1.0, 1.0), 1.0)
        scale = ratio.min(axis=-1)
        v[rows] = vr * scale
        return scale, np.argmin(ratio, axis=-1)


    def _yield(self, fleet: Fleet, pose: np.ndarray, rows: np.ndarray, scale: np.ndarray, limiter: np.ndarray,
               v: np.ndarray, w: np.ndarray, mode: np.ndarray, held: np.ndarray,
               asked_by: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The deadlock breaker: a robot in the way of a higher-priority one gets out of its way.

        A follower yields when the brake has left a higher-priority follower i less than
        ``yield_below`` of its speed for ``yield_after_s`` in a row (``held``: the steps
        before this one) and it is the robot that limits i; or at once when it is inside
        the leader's clearance circle and the leader drives at it (the leader never
        waits). It drops its own law for this step and moves out along its own axis,
        forward or backward, whichever opens the gaps: ``v = v_yield cos b``,
        ``omega = omega_yield sin 2b``, with ``b`` the bearing of the way out from its
        heading. The way out points away from every robot inside clearance contact,
        weighted by the overlap, so that a robot wedged between two does not back from
        one into the other. The brake still applies to it toward the others. Without
        this, a knot of robots each braked by the next stays put for ever while the
        leader drives away. A yielder whose way out is held by a follower of lower priority
        than the robot it makes way for asks that follower to make way for the same robot
        at the next step (``asked_by``: flat ``(B N,)``, that robot's index, -1 for none):
        a robot wedged among several cannot get out until one of them moves, and no robot
        is ever asked to make way for one of lower priority than itself, so requests
        cannot run round in a circle. Returns the yielding rows (flat indices) and the
        robot each makes way for.
        """
        n, cfg = self.config.n_followers, self.config
        j, env = rows % n, rows // n
        # By a robot of lower priority (Fleet.priority) than the braked follower.
        limited = (scale < self.yield_below) & (fleet.priority[env, limiter] > fleet.priority[env, j + 1])
        # Only a block that lasts is a deadlock: ``yield_after_s`` of it, in a row.
        held = held.reshape(-1)[rows] + 1
        self.state.blocked_steps.reshape(-1)[rows[limited]] = held[limited]
        blocked = limited & (held >= self._yield_after_steps)
        # The leader, at r = (x_L - x_j, y_L - y_j) from follower j, drives at it where
        # e(theta_L) . r < 0.
        lead_x, lead_y = fleet.rel_x_rnb[0, j, env], fleet.rel_y_rnb[0, j, env]
        threatened = ((fleet.dist_rnb[0, j, env] < 2.0 * cfg.clearance_radius_m)
                      & (fleet.cos_rb[0, env] * lead_x + fleet.sin_rb[0, env] * lead_y < 0.0))
        asker = np.full(len(rows), -1, dtype=np.int64) if asked_by is None else asked_by[rows]
        asked = asker >= 0
        if not (blocked.any() or threatened.any() or asked.any()):
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        # (yielder, robot it yields to), the leader's first: a robot asked by several yields
        # to the highest-priority one.
        yielder = np.concatenate((rows[threatened], env[blocked] * n + limiter[blocked] - 1, rows[asked]))
        blocker = np.concatenate((np.zeros(int(threatened.sum()), dtype=np.int64), j[blocked] + 1, asker[asked]))
        order = np.lexsort((fleet.priority[yielder // n, blocker], yielder))
        yielder, first = np.unique(yielder[order], return_index=True)
        blocker = blocker[order][first]
        blocked_robot = fleet.pose[yielder // n, blocker]
        me = pose.take(yielder, axis=0)
        # The way out: away from every robot within clearance contact, the nearer the more,
        # so that a robot wedged between two does not back from one into the other.
        j_y, env_y = yielder % n, yielder // n
        dist = fleet.dist_rnb[:, j_y, env_y].T  # (yielders, R), inf for itself
        push = np.clip(2.0 * cfg.clearance_radius_m - dist, 0.0, None) / np.where(np.isfinite(dist), dist, 1.0)
        out_x = -(push * fleet.rel_x_rnb[:, j_y, env_y].T).sum(axis=-1)
        out_y = -(push * fleet.rel_y_rnb[:, j_y, env_y].T).sum(axis=-1)
        # Balanced pushes (of measure zero): away from the blocked robot alone.
        flat = np.hypot(out_x, out_y) < 1e-6
        out_x = np.where(flat, me[:, 0] - blocked_robot[:, 0], out_x)
        out_y = np.where(flat, me[:, 1] - blocked_robot[:, 1], out_y)
        c, s = np.cos(me[:, 2]), np.sin(me[:, 2])
        norm = np.maximum(np.hypot(out_x, out_y), 1e-9)
        cos_b, sin_b = (c * out_x + s * out_y) / norm, (c * out_y - s * out_x) / norm
        v[yielder] = self.yield_speed_m_s * cos_b
        w[yielder] = self.yield_turn_rad_s * 2.0 * sin_b * cos_b
        mode[yielder] = Mode.YIELD
        return yielder, blocker


    def _avoid(self, fleet: Fleet, pose: np.ndarray, rows: np.ndarray, dist: np.ndarray, vel, v, w, goal,
               mode) -> None:
        """The paper's detection and avoidance for followers ``rows``; writes ``v, w, mode`` in place."""
        cfg, n = self.config, self.config.n_followers
        previous = self.state.mode.reshape(-1)[rows]
        threshold = 2.0 * cfg.clearance_radius_m + np.where(HELD_OFF.of(previous), self.avoid_hysteresis_m, 0.0)
        # Robots ranked before the follower (``Fleet.priority``: the leader, then each platoon front first).
        priority = fleet.priority[rows // n]  # (rows, R)
        higher = priority < priority[np.arange(len(rows)), rows % n + 1][:, None]
        conflict = (dist < threshold[:, None]) & higher & self._conflict_mask(fleet, rows)
        n_conflict = conflict.sum(axis=-1)
        hit = n_conflict > 0
        if not hit.any():
            return
        rows, conflict, n_conflict, dist = rows[hit], conflict[hit], n_conflict[hit], dist[hit]
        masked = np.where(conflict, dist, np.inf)
        first = np.argmin(masked, axis=-1)
        env = rows // n
        me, robots = pose[rows], fleet.pose
        # l-phi and l-l hold their off-axle point, d ahead of the robot, at l*. With ``detour``
        # (the cascade) l* grows by d, so that the robot itself ends outside the detection
        # zone and avoidance ends; at the paper's l* the robot can settle d inside it and
        # stay in avoidance for ever.
        l_star = 2.0 * cfg.clearance_radius_m + 2.0 * self.avoid_hysteresis_m + (self.l_phi.d_m if self.detour else 0.0)
        squeezing = None
        if self.squeeze_after_steps is not None:
            l_star, squeezing = self._squeeze(rows, n_conflict, l_star)
        p1, v1 = robots[env, first], vel[env, first]
        g = goal[rows]
        # Steer around the conflicting robot toward the side where the goal lies.
        phi_star = wrap_angle(np.arctan2(g[:, 1] - p1[:, 1], g[:, 0] - p1[:, 0]) - p1[:, 2])
        v_new, w_new = self.l_phi(me, p1, v1[:, 0], v1[:, 1], l_star, phi_star)
        use_ll = n_conflict >= 2
        if use_ll.any():
            masked[np.arange(len(rows)), first] = np.inf
            second = np.argmin(masked, axis=-1)
            p2, v2 = robots[env, second], vel[env, second]
            v_ll, w_ll, singular = self.l_l(me, p1, v1[:, 0], p2, v2[:, 0], l_star, l_star)
            # Guard of the l-l singularity: l-phi about the nearer robot instead.
            use_ll &= ~singular
            if self.detour:
                across = use_ll & _segments_cross(me[:, :2], g, p1[:, :2], p2[:, :2])
                if across.any():
                    self._detour(np.flatnonzero(across), me, p1, v1, p2, l_star, phi_star, v_new, w_new)
                    self.state.detouring.reshape(-1)[rows[across]] = True
                    use_ll &= ~across
            if squeezing is not None:
                # A squeezing robot has waited on l-l's goal-free hold long enough: it steers
                # round the nearer robot toward its goal (l-phi at the squeezed l*, the one
                # computed first), the brake keeping it off the other.
                use_ll &= ~squeezing
            v_new = np.where(use_ll, v_ll, v_new)
            w_new = np.where(use_ll, w_ll, w_new)
        v[rows], w[rows] = v_new, w_new
        mode[rows] = np.where(use_ll, Mode.L_L, Mode.L_PHI)

    def _squeeze(self, rows: np.ndarray, n_conflict: np.ndarray, l_star: float) -> tuple[np.ndarray, np.ndarray]:
        """The squeeze: the separation ``l*`` each of ``rows`` holds, and whether it squeezes.

        A follower held off for long (boxed in among robots that hold their slots, their
        gaps narrower than ``2 l*``) holds them closer, down to ``squeeze_separation_m``
        over ``squeeze_ramp_steps``, and slips through a gap wider than its body needs.
        Only between two robots: round a single one the robot keeps ``l*``, which puts it
        outside detection, so that its avoidance ends.
        """
        held_for = self.state.avoiding_steps.reshape(-1)[rows] - self.squeeze_after_steps
        share = np.clip(held_for / self.squeeze_ramp_steps, 0.0, 1.0) * (n_conflict >= 2)
        squeezing = share > 0.0
        self.state.squeezing.reshape(-1)[rows] = squeezing
        return l_star - share * (l_star - self.squeeze_separation_m), squeezing

    def _detour(self, at: np.ndarray, me: np.ndarray, p1: np.ndarray, v1: np.ndarray, p2: np.ndarray,
                l_star: np.ndarray | float, phi_star: np.ndarray, v_new: np.ndarray, w_new: np.ndarray) -> None:
        """The detour, for entries ``at`` whose goal lies beyond the pair ``p1``, ``p2``: l-phi round ``p1`` (in place).

        l-l holds two separations and has no goal: with the goal beyond the pair it holds
        the follower in front of them for ever. There it goes round the nearer robot on the
        side away from the other instead, the bearing stepped at most 90 degrees at a time
        the long way round; between the pair where the gap leaves ``l*`` to each side (a
        squeezing robot's ``l*``).
        """
        _, phi = self.l_phi.separation_bearing(me[at], p1[at])
        other = wrap_angle(np.arctan2(p2[at, 1] - p1[at, 1], p2[at, 0] - p1[at, 0]) - p1[at, 2] - phi)
        to_goal = wrap_angle(phi_star[at] - phi)
        through = (np.sign(other) == np.sign(to_goal)) & (np.abs(other) < np.abs(to_goal))
        l_at = np.broadcast_to(l_star, phi_star.shape)[at]
        gap = np.hypot(p2[at, 0] - p1[at, 0], p2[at, 1] - p1[at, 1])
        through &= gap < 2.0 * l_at
        to_goal = np.where(through, to_goal - 2.0 * np.pi * np.sign(to_goal), to_goal)
        step = phi + np.clip(to_goal, -0.5 * np.pi, 0.5 * np.pi)
        v_new[at], w_new[at] = self.l_phi(me[at], p1[at], v1[at, 0], v1[at, 1], l_at, step)


def _segments_cross(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Whether segments ``a0 a1`` and ``b0 b1`` (rows of ``(k, 2)``) cross (strict orientation test)."""
    def side(p, q, r):
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    return ((side(a0, a1, b0) * side(a0, a1, b1) < 0.0) & (side(b0, b1, a0) * side(b0, b1, a1) < 0.0))

