"""Formation strategies, batched over ``(envs, followers)``: VR-only, hybrid, cascade.

Each strategy holds its per-follower decisions as arrays (modes, plans) and
maps the fleet's state to commands ``(B, N, 2)`` ``(v_m_s, omega_rad_s)`` for
all envs at once. One code path serves one env (B = 1) or thousands.

Priority (paper assumption IV): the leader first, then follower 0, 1, ... A
follower whose clearance circle touches that of a higher-priority robot (the
paper's detection) avoids: l-phi about one conflicting robot, l-l about two.
"""

from __future__ import annotations

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.fleet import Fleet, Scenario
from cascade_env.core.kinematics import compose, wrap_angle
from cascade_env.core.modes import AVOIDANCE_MODES, Mode
from cascade_env.core.planning import PopPlan

from .controllers import (
    KanayamaTracking,
    SeparationBearingControl,
    SeparationSeparationControl,
    VirtualRobotTracking,
)

__all__ = ["Mode", "AVOIDANCE_MODES", "FormationStrategy", "VROnlyStrategy", "HybridStrategy", "CascadeStrategy",
           "STRATEGIES", "make_strategy"]




# Rows of a 2-D array, by flat follower indices: ``a.take(rows, axis=0)`` gathers them
# ~7 times faster than ``a[rows]`` at B N = 16k (numpy's fancy indexing copies each
# row as a subspace); writes go column by column (3 times faster than ``a[rows] = x``).
def _set_rows(a: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """``a[rows] = values`` for a 2-D ``a``, one 1-D assignment per column."""
    for c in range(a.shape[1]):  # the coordinates (2), not the followers
        a[:, c][rows] = values[:, c]


class FormationStrategy:
    """Base of the batched strategies: a nominal law per phase, under an optional safety layer.

    Each law is evaluated only on the followers that use it this step (flat
    indices into the ``B N`` followers), so the cost follows what the fleet is
    doing: avoidance, rare, costs little.

    Args:
        config: the scenario config (limits, radii, time step).
        avoidance: whether the detection/avoidance safety layer runs.
        vr_gain_per_s: gain ``K`` of VR tracking.
        avoid_hysteresis_m: a follower in avoidance goes back to its nominal law
            only once the circles are this far apart; l-phi and l-l hold a
            separation of ``2 clearance_radius_m + 2 avoid_hysteresis_m``.
        brake_gain_per_s: gain of the closing-speed brake (see :meth:`_brake`);
            ``None`` turns it off.
        brake_margin_m: the brake stops closing in this far from body contact
            (the cascade's default is 0.15 m: see :class:`CascadeStrategy`).
        yield_speed_m_s: speed of a robot yielding to a higher-priority one it blocks
            (see :meth:`_yield`); ``None`` (the base's and the hybrid's default) turns
            yielding off. Needs the brake.
        yield_below: a follower counts as blocked while the brake leaves it less than
            this fraction of its own law's speed.
        yield_after_s: how long a block must last before the blocker yields.
        detour: run l-phi round the nearer robot, not l-l, when the goal lies beyond
            the pair, and hold the avoided robots' separation at the robot, not at its
            off-axle point (see :meth:`_avoid`).
        turn_around: a robot holding its slot that is ahead of its VR target and faces more
            than 90 degrees away from the slot reference turns round in place first (see
            :meth:`_turn_around`).
        squeeze_after_s: a follower that has avoided without a break for this long starts to
            hold the avoided robots closer, down to ``squeeze_separation_m`` over
            ``squeeze_ramp_s`` (see :meth:`_avoid`); ``None`` (the base's and the hybrid's
            default) turns squeezing off.
        squeeze_ramp_s: how long the separation takes to shrink from the detection
            distance to ``squeeze_separation_m``.
        squeeze_separation_m: the least centre distance a squeezing robot holds, in
            ``(2 body_radius_m + brake_margin_m, 2 clearance_radius_m)``.
        approach_radius_m: a robot holding its slot that is farther than this from it, on a
            slot whose VR lever is longer than this, tracks the slot with the short lever
            ``approach_lever_m`` instead (see :meth:`_approach`); ``None`` (the base's and the
            hybrid's default) keeps the paper's lever throughout.
        approach_lever_m: the short lever ``l`` (``r = 0``) of that approach.
    """

    name = "strategy"

    def __init__(self, config: CascadeFormationConfig, *, avoidance: bool = True, vr_gain_per_s: float = 1.0,
                 avoid_hysteresis_m: float = 0.05, brake_gain_per_s: float | None = 2.0,
                 brake_margin_m: float = 0.05, yield_speed_m_s: float | None = None,
                 yield_below: float = 0.9, yield_after_s: float = 1.0, detour: bool = False,
                 turn_around: bool = False, squeeze_after_s: float | None = None, squeeze_ramp_s: float = 5.0,
                 squeeze_separation_m: float | None = None, approach_radius_m: float | None = None,
                 approach_lever_m: float = 0.3) -> None:
        if not avoid_hysteresis_m >= 0:
            raise ValueError(f"avoid_hysteresis_m must be >= 0, got {avoid_hysteresis_m!r}")
        if not 0.0 <= brake_margin_m < 2.0 * (config.clearance_radius_m - config.body_radius_m):
            raise ValueError(f"brake_margin_m must be >= 0 and < 2 (clearance_radius_m - body_radius_m) = "
                             f"{2.0 * (config.clearance_radius_m - config.body_radius_m):.3g}, got {brake_margin_m!r}")
        self.brake_margin_m = float(brake_margin_m)
        if brake_gain_per_s is not None and not brake_gain_per_s > 0:
            raise ValueError(f"brake_gain_per_s must be > 0 or None (no brake), got {brake_gain_per_s!r}")
        self.brake_gain_per_s = brake_gain_per_s
        if yield_speed_m_s is not None and not 0.0 < yield_speed_m_s <= config.v_max_m_s:
            raise ValueError(f"yield_speed_m_s must be in (0, v_max_m_s = {config.v_max_m_s:g}] or None "
                             f"(no yielding), got {yield_speed_m_s!r}")
        if not 0.0 < yield_below <= 1.0:
            raise ValueError(f"yield_below must be in (0, 1], got {yield_below!r}")
        self.yield_speed_m_s = None if yield_speed_m_s is None else float(yield_speed_m_s)
        # Turning at the speed's share of the limits: the way out is as fast in both.
        self.yield_turn_rad_s = (None if yield_speed_m_s is None
                                 else float(yield_speed_m_s) / config.v_max_m_s * config.omega_max_rad_s)
        self.yield_below = float(yield_below)
        if not yield_after_s >= 0.0:
            raise ValueError(f"yield_after_s must be >= 0, got {yield_after_s!r}")
        self._yield_after_steps = max(1, int(round(yield_after_s / config.dt_s)))
        self.detour = bool(detour)
        self.turn_around = bool(turn_around)
        if squeeze_after_s is not None and not squeeze_after_s >= 0.0:
            raise ValueError(f"squeeze_after_s must be >= 0 or None (no squeezing), got {squeeze_after_s!r}")
        if not squeeze_ramp_s > 0.0:
            raise ValueError(f"squeeze_ramp_s must be > 0, got {squeeze_ramp_s!r}")
        floor_m = 2.0 * config.body_radius_m + self.brake_margin_m
        if squeeze_separation_m is None:
            squeeze_separation_m = floor_m + 0.1
        if not floor_m < squeeze_separation_m < 2.0 * config.clearance_radius_m:
            raise ValueError(f"squeeze_separation_m must be in (2 body_radius_m + brake_margin_m = {floor_m:.3g}, "
                             f"2 clearance_radius_m = {2.0 * config.clearance_radius_m:.3g}), "
                             f"got {squeeze_separation_m!r}")
        self.squeeze_after_steps = None if squeeze_after_s is None else int(round(squeeze_after_s / config.dt_s))
        self.squeeze_ramp_steps = max(1, int(round(squeeze_ramp_s / config.dt_s)))
        self.squeeze_separation_m = float(squeeze_separation_m)
        if approach_radius_m is not None and not approach_radius_m > 0.0:
            raise ValueError(f"approach_radius_m must be > 0 or None (no approach law), got {approach_radius_m!r}")
        if not approach_lever_m > 0.0:
            raise ValueError(f"approach_lever_m must be > 0, got {approach_lever_m!r}")
        self.approach_radius_m = None if approach_radius_m is None else float(approach_radius_m)
        self.approach_lever_m = float(approach_lever_m)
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
        self._blocked_steps = np.zeros((0, n), dtype=np.int64)
        self._asked_by = np.zeros((0, n), dtype=np.int64)
        self._turning = np.zeros((0, n), dtype=bool)
        self._approaching = np.zeros((0, n), dtype=bool)
        self._avoiding_steps = np.zeros((0, n), dtype=np.int64)
        # Floats in the core's dtype: a float32 fleet is then driven in float32.
        self.dtype = config.float_dtype

    # -- episode start --------------------------------------------------------------
    def reset(self, fleet: Fleet, env_mask: np.ndarray | None = None) -> None:
        """Plan for the envs in ``env_mask`` (all when ``None``) from the fleet's current state."""
        b, n = fleet.batch_size, self.config.n_followers
        if self.mode.shape != (b, n):
            self.mode = np.zeros((b, n), dtype=np.int8)
            self.phase = np.zeros((b, n), dtype=np.int8)
            self._blocked_steps = np.zeros((b, n), dtype=np.int64)
            self._asked_by = np.zeros((b, n), dtype=np.int64)
            self._turning = np.zeros((b, n), dtype=bool)
            self._approaching = np.zeros((b, n), dtype=bool)
            self._avoiding_steps = np.zeros((b, n), dtype=np.int64)
        idx = slice(None) if env_mask is None else np.asarray(env_mask)
        self.phase[idx] = Mode.FOLLOW_LEADER
        self.mode[idx] = Mode.FOLLOW_LEADER
        self._blocked_steps[idx] = 0
        self._asked_by[idx] = -1
        self._turning[idx] = False
        self._approaching[idx] = False
        self._avoiding_steps[idx] = 0

    # -- shared pieces --------------------------------------------------------------
    @staticmethod
    def velocities(fleet: Fleet) -> np.ndarray:
        """``(B, R, 2)`` velocities as the robots communicate them (assumption V).

        Followers report the command they last applied; the leader its trajectory's
        command for the step about to be taken.
        """
        vel = fleet.command.copy()
        vel[:, 0] = fleet.scenario.paths.command_at(fleet.path_of, fleet.step_count)
        return vel

    def follow_leader(self, fleet: Fleet, vel: np.ndarray, rows: np.ndarray | None = None,
                      pose: np.ndarray | None = None):
        """VR tracking of the slot's reference, anchored on the leader, for followers ``rows`` (flat; all when None).

        ``pose``: every follower's pose, flat ``(B N, 3)``, if the caller has it (see :meth:`act`).
        Returns ``(v, omega, slot_xy)`` for those followers.
        """
        n = self.config.n_followers
        pose = fleet.follower_pose.reshape(-1, 3) if pose is None else pose
        if rows is None:
            rows = np.arange(fleet.batch_size * n)
        else:
            pose = pose.take(rows, axis=0)
        env = rows // n
        slot_key = fleet.slot_key.reshape(-1).take(rows)  # the slot's row of the scenario's tables
        slot = fleet.scenario.slot_table.take(slot_key, axis=0).astype(self.dtype, copy=False)
        leader = fleet.leader_pose.take(env, axis=0)
        # The leader's heading cos/sin are the fleet's, from its table: np.cos of the same
        # headings, so the same numbers as taking them here, without the trigonometry.
        cos, sin = fleet.cos_rb[0].take(env), fleet.sin_rb[0].take(env)
        speed = vel[:, 0, 0].take(env)
        target_vel = np.stack((speed * cos, speed * sin), axis=-1)
        vr_offset = fleet.scenario.leader_vr_offset.take(slot_key, axis=0).astype(self.dtype, copy=False)
        v, w = self._track_slot(fleet, vel, env, slot_key, pose, leader[:, :2], target_vel, slot, vr_offset, rows)
        return v, w, compose(leader, slot, cos, sin)

    def _track_slot(self, fleet: Fleet, vel: np.ndarray, env: np.ndarray, slot_key: np.ndarray, pose: np.ndarray,
                    anchor_xy: np.ndarray, anchor_vel: np.ndarray, anchor_offset: np.ndarray,
                    vr_offset: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """VR tracking of each slot's reference robot from an anchor robot (docs/control.md).

        The anchor (the leader, or the predecessor in the platoon) is at slot offset
        ``anchor_offset`` ``o`` ahead, in the leader's frame; the VR point ``(l, r)`` =
        ``vr_offset`` tracks the target ``p_a + R(theta_L) o + R(theta_s) (l, r)``, moving
        at ``p_a' + omega_L R(theta_L) J o + omega_s R(theta_s) J (l, r)``, with
        ``theta_s``, ``omega_s`` the slot reference's heading and turn rate. With the anchor
        on its own slot the target is the point ``(l, r)`` off the slot's reference robot, so
        the slot is an equilibrium with the reference's heading and the feed-forward is
        the reference's own command: no steady-state error on curves. On a straight path
        ``theta_s = theta_L``, ``omega = 0`` and ``(l, r) = -o``: the target is the anchor
        itself, the paper's VR tracking, computed as such.
        """
        l_m, r_m = vr_offset[:, 0], vr_offset[:, 1]
        reference = fleet.scenario.slot_reference
        cl, sl = fleet.cos_rb[0].take(env), fleet.sin_rb[0].take(env)
        ox, oy = anchor_offset[:, 0], anchor_offset[:, 1]
        lead_x, lead_y = cl * ox - sl * oy, sl * ox + cl * oy  # R(theta_L) o: the slot, from the anchor
        near_lever = None
        if self.approach_radius_m is not None:
            near_lever = self._approach(rows, pose, anchor_xy, lead_x, lead_y, l_m, r_m)
            if near_lever is not None:
                l_m, r_m = l_m.copy(), r_m.copy()
                l_m[near_lever], r_m[near_lever] = self.approach_lever_m, 0.0
        if not reference.curved:
            target = anchor_xy
            if near_lever is not None:  # anchor + R(theta_L) (o + (l, r)), which is the anchor itself elsewhere
                target = anchor_xy.copy()
                fx, fy = ox[near_lever] + l_m[near_lever], oy[near_lever] + r_m[near_lever]
                c, s = cl[near_lever], sl[near_lever]
                target[near_lever, 0] += c * fx - s * fy
                target[near_lever, 1] += s * fx + c * fy
            v, w = self.vr(pose, target, anchor_vel, l_m, r_m)
            if self.turn_around:
                self._turn_around(rows, pose, target, cl, sl, v, w)
            return v, w
        _, cos_a, sin_a, _, turn = reference.rows(self.dtype)
        at = reference.flat_index(slot_key, fleet.step_count.take(env))
        cos_a, sin_a, turn_s = cos_a.take(at), sin_a.take(at), turn.take(at)
        cs, ss = cl * cos_a - sl * sin_a, sl * cos_a + cl * sin_a  # of theta_s = theta_L + alpha
        turn_l = vel[:, 0, 1].take(env)
        # R(theta_L) o + R(theta_s) (l, r); its rate uses R J x = (-c x_y - s x_x, c x_x - s x_y).
        vr_x, vr_y = cs * l_m - ss * r_m, ss * l_m + cs * r_m
        target = np.stack((anchor_xy[:, 0] + lead_x + vr_x, anchor_xy[:, 1] + lead_y + vr_y), axis=-1)
        target_vel = np.stack((anchor_vel[:, 0] - turn_l * lead_y - turn_s * vr_y,
                               anchor_vel[:, 1] + turn_l * lead_x + turn_s * vr_x), axis=-1)
        v, w = self.vr(pose, target, target_vel, l_m, r_m)
        if self.turn_around:
            self._turn_around(rows, pose, target, cs, ss, v, w)
        return v, w

    def _approach(self, rows: np.ndarray, pose: np.ndarray, anchor_xy: np.ndarray, lead_x: np.ndarray,
                  lead_y: np.ndarray, l_m: np.ndarray, r_m: np.ndarray) -> np.ndarray | None:
        """Which of ``rows`` track their slot with the short lever ``(approach_lever_m, 0)`` (``None``: none).

        Far from its slot, a long VR lever (a slot abreast of its anchor has ``|r|`` up
        to half the formation's width) turns heading errors into large errors of the VR
        point, and the law then drives the robot backwards or sideways away from its
        slot. A robot more than ``approach_radius_m`` from its slot tracks the slot's
        reference robot with a short lever instead (the VR point just ahead of it); it
        goes back to the slot's own lever within half that radius (hysteresis), where
        both laws hold the same equilibrium. Slots whose lever is no longer than the
        radius keep it throughout.
        """
        approaching = self._approaching.reshape(-1)
        dist = np.hypot(anchor_xy[:, 0] + lead_x - pose[:, 0], anchor_xy[:, 1] + lead_y - pose[:, 1])
        long_lever = np.hypot(l_m, r_m) > self.approach_radius_m
        was = approaching[rows]
        now = long_lever & ((dist > self.approach_radius_m) | (was & (dist > 0.5 * self.approach_radius_m)))
        approaching[rows] = now
        return now if now.any() else None

    def _turn_around(self, rows: np.ndarray, pose: np.ndarray, target_xy: np.ndarray, cos_ref: np.ndarray,
                     sin_ref: np.ndarray, v: np.ndarray, w: np.ndarray) -> None:
        """A robot ahead of its VR target and facing away from its slot reference turns round first (in place).

        That is VR tracking's second equilibrium: facing backwards, driving in reverse ahead
        of its target. It is unstable, but avoidance can hold a robot near it for good.
        Turning in place toward the reference heading, at the turn rate limit, leaves it. A
        robot behind its target (arriving from its P.O.P) is left to the VR law. A turn, once
        begun, goes on until the robot faces within 45 degrees of the reference (hysteresis:
        handing back at 90 degrees, the VR law would turn it away again).
        """
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        facing = c * cos_ref + s * sin_ref  # cos of the heading error
        ahead = (target_xy[:, 0] - pose[:, 0]) * cos_ref + (target_xy[:, 1] - pose[:, 1]) * sin_ref < 0.0
        turning = self._turning.reshape(-1)
        back = ((facing < 0.0) & ahead) | (turning[rows] & (facing < np.cos(np.pi / 4)))
        turning[rows] = back
        if back.any():
            v[back] = 0.0
            left = c * sin_ref - s * cos_ref >= 0.0  # sin(theta_ref - theta)
            w[back] = np.where(left[back], self.config.omega_max_rad_s, -self.config.omega_max_rad_s)

    def nominal(self, fleet: Fleet, vel: np.ndarray, pose: np.ndarray | None = None):
        """``(v, omega, goal_xy)`` flat ``(B N,)``, ``(B N, 2)``: every follower's nominal law and goal.

        ``pose`` as in :meth:`follow_leader`.
        """
        return self.follow_leader(fleet, vel, pose=pose)

    def act(self, fleet: Fleet) -> np.ndarray:
        """Commands ``(B, N, 2)`` for every follower of every env, and update ``mode``."""
        vel = self.velocities(fleet)
        # Flat, env-major (B N, 3), like the rows every law takes: follower_pose is a strided
        # view of the robot-major state, so each reshape of it is a copy. Made once a step.
        pose = fleet.follower_pose.reshape(-1, 3)
        v, w, goal = self.nominal(fleet, vel, pose)
        mode = self.phase.reshape(-1).copy()
        yielding = self.yield_speed_m_s is not None
        if yielding:
            held = self._blocked_steps.copy()  # steps each follower has been blocked, counted on in _yield
            self._blocked_steps[:] = 0
            asked_by = self._asked_by.reshape(-1).copy()  # who asked each follower to make way last step
            self._asked_by[:] = -1
        if self.avoidance:
            cfg = self.config
            # (B N,) in env-major order, like the flat rows below.
            near = fleet.dist_rnb.min(axis=0).T.reshape(-1) < 2.0 * cfg.clearance_radius_m + self.avoid_hysteresis_m
            rows = np.flatnonzero(near)
            if len(rows):
                near_dist = fleet.dist_rnb[:, rows % cfg.n_followers, rows // cfg.n_followers].T  # (rows, R)
                self._avoid(fleet, pose, rows, near_dist, vel, v, w, goal, mode)
                if self.brake_gain_per_s is not None:
                    scale, limiter = self._brake(fleet, pose, rows, near_dist, v)
                    if yielding:
                        yielder, root = self._yield(fleet, pose, rows, scale, limiter, v, w, mode, held, asked_by)
                        if len(yielder):  # the brake again, on the way out, toward the others
                            at = np.searchsorted(rows, yielder)
                            out_scale, out_limiter = self._brake(fleet, pose, yielder, near_dist[at], v)
                            # A yielder wedged in (its way out held by a follower of lower priority
                            # than the robot it makes way for) asks that one to make way for the same
                            # robot at the next step: a knot unwinds from its inside out.
                            wedged = (out_scale < self.yield_below) & (out_limiter > root)
                            if wedged.any():
                                n = self.config.n_followers
                                asked = (yielder[wedged] // n) * n + out_limiter[wedged] - 1
                                self._asked_by.reshape(-1)[asked] = root[wedged]
        b, n = fleet.batch_size, self.config.n_followers
        mode = mode.reshape(b, n)
        if self.squeeze_after_steps is not None:  # unbroken l-phi / l-l, for the squeeze
            held_off = (mode == Mode.L_PHI) | (mode == Mode.L_L)
            self._avoiding_steps = np.where(held_off, self._avoiding_steps + 1, 0)
        self._after_avoidance(fleet, mode)
        self.mode = mode
        return np.stack((v, w), axis=-1).reshape(b, n, 2)

    def _after_avoidance(self, fleet: Fleet, mode: np.ndarray) -> None:
        """Hook for strategies whose phase depends on having avoided."""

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
        limited = (scale < self.yield_below) & (limiter > j + 1)  # by a lower-priority robot
        # Only a block that lasts is a deadlock: ``yield_after_s`` of it, in a row.
        held = held.reshape(-1)[rows] + 1
        self._blocked_steps.reshape(-1)[rows[limited]] = held[limited]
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
        order = np.lexsort((blocker, yielder))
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
        previous = self.mode.reshape(-1)[rows]
        avoiding = (previous == Mode.L_PHI) | (previous == Mode.L_L)
        threshold = 2.0 * cfg.clearance_radius_m + np.where(avoiding, self.avoid_hysteresis_m, 0.0)
        conflict = (dist < threshold[:, None]) & self._higher[rows % n] & self._conflict_mask(fleet, rows)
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
            # The squeeze: a follower held off for long (boxed in among robots that hold their
            # slots, their gaps narrower than 2 l*) holds them closer, down to the squeeze
            # separation, and slips through a gap wider than its body needs.
            held_for = self._avoiding_steps.reshape(-1)[rows] - self.squeeze_after_steps
            # Only between two robots: round a single one the robot keeps l*, which puts it
            # outside detection, so that its avoidance ends.
            share = np.clip(held_for / self.squeeze_ramp_steps, 0.0, 1.0) * (n_conflict >= 2)
            squeezing = share > 0.0
            l_star = l_star - share * (l_star - self.squeeze_separation_m)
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
                # l-l holds two separations and has no goal: with the goal beyond the pair it holds
                # the follower in front of them for ever. There it goes round the nearer robot
                # on the side away from the other instead (l-phi, bearing stepped the long way).
                across = use_ll & _segments_cross(me[:, :2], g, p1[:, :2], p2[:, :2])
                if across.any():
                    at = np.flatnonzero(across)
                    _, phi = self.l_phi.separation_bearing(me[at], p1[at])
                    other = wrap_angle(np.arctan2(p2[at, 1] - p1[at, 1], p2[at, 0] - p1[at, 0]) - p1[at, 2] - phi)
                    to_goal = wrap_angle(phi_star[at] - phi)
                    through = (np.sign(other) == np.sign(to_goal)) & (np.abs(other) < np.abs(to_goal))
                    # Between the pair where the gap leaves l* to each (a squeezing robot's).
                    l_at = np.broadcast_to(l_star, rows.shape)[at]
                    gap = np.hypot(p2[at, 0] - p1[at, 0], p2[at, 1] - p1[at, 1])
                    through &= gap < 2.0 * l_at
                    to_goal = np.where(through, to_goal - 2.0 * np.pi * np.sign(to_goal), to_goal)
                    step = phi + np.clip(to_goal, -0.5 * np.pi, 0.5 * np.pi)
                    v_new[at], w_new[at] = self.l_phi(me[at], p1[at], v1[at, 0], v1[at, 1], l_at, step)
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


def _segments_cross(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Whether segments ``a0 a1`` and ``b0 b1`` (rows of ``(k, 2)``) cross (strict orientation test)."""
    def side(p, q, r):
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    return ((side(a0, a1, b0) * side(a0, a1, b1) < 0.0) & (side(b0, b1, a0) * side(b0, b1, a1) < 0.0))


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
        PopPlan(Scenario(config), **self._pop_args)  # validate the arguments now
        self._pop_plan: PopPlan | None = None
        self.pop_speed_m_s = 0.7 * config.v_max_m_s if pop_speed_m_s is None else float(pop_speed_m_s)
        self._allocate(0)

    def _allocate(self, b: int) -> None:
        n, f = self.config.n_followers, self.dtype
        self.pop_xy = np.zeros((b, n, 2), dtype=f)
        self.line_start = np.zeros((b, n, 2), dtype=f)
        self.line_heading = np.zeros((b, n), dtype=f)
        # cos and sin of line_heading, kept with it: the line's direction is read every step.
        self.line_cos, self.line_sin = np.ones((b, n), dtype=f), np.zeros((b, n), dtype=f)
        self.line_length = np.zeros((b, n), dtype=f)
        self.ref_progress = np.zeros((b, n), dtype=f)
        self.turn_origin = np.zeros((b, n, 2), dtype=f)
        # Per episode, from the fleet's platoon plan: the follower ahead in the platoon
        # (follower index; unused for a sub-leader), the slot offset to it, the platoon
        # circle's radius, and whether the follower is a sub-leader.
        self._pred_robot = np.zeros((b, n), dtype=np.int64)
        self._pred_offset = np.zeros((b, n, 2), dtype=f)
        self._join_radius = np.zeros((b, n), dtype=f)
        self._is_head = np.ones((b, n), dtype=bool)

    @property
    def plans_as_task(self) -> bool:
        """Whether this strategy's P.O.P's are the task's own plan (default P.O.P settings)."""
        return all(value is None for value in self._pop_args.values())

    def reset(self, fleet: Fleet, env_mask: np.ndarray | None = None, pop_xy: np.ndarray | None = None) -> None:
        """Plan for the envs in ``env_mask`` (all when ``None``).

        ``pop_xy`` ``(k, N, 2)``: the P.O.P spots of those envs if the caller has them
        (the task plans them at reset); otherwise they are planned here from the fleet.
        """
        b = fleet.batch_size
        if self.pop_xy.shape[0] != b:
            self._allocate(b)
        if self._pop_plan is None or self._pop_plan.scenario is not fleet.scenario:
            self._pop_plan = PopPlan(fleet.scenario, **self._pop_args)
        super().reset(fleet, env_mask)
        idx = np.arange(b) if env_mask is None else np.flatnonzero(np.asarray(env_mask))
        self._pred_robot[idx] = np.maximum(fleet.pred_robot[idx] - 1, 0)
        rel = fleet.pred_offset[idx]
        self._pred_offset[idx] = rel
        self._join_radius[idx] = np.linalg.norm(rel, axis=-1) + self.config.clearance_radius_m
        self._is_head[idx] = fleet.is_head[idx]
        self.pop_xy[idx] = (self._pop_plan(fleet.follower_pose[idx], fleet.slot_of[idx], fleet.variant[idx])
                            if pop_xy is None else pop_xy)
        self.phase[idx] = Mode.TURN_TO_POP
        self.mode[idx] = Mode.TURN_TO_POP
        self.turn_origin[idx] = fleet.follower_pose[idx, :, :2]
        self._plan_lines(fleet, idx)

    def _plan_lines(self, fleet: Fleet, idx) -> None:
        """Aim the straight line to the P.O.P from where each selected follower stands now."""
        pos = fleet.follower_pose[..., :2][idx]
        delta = self.pop_xy[idx] - pos
        self.line_start[idx] = pos
        heading = np.arctan2(delta[..., 1], delta[..., 0])
        self.line_heading[idx] = heading
        self.line_cos[idx], self.line_sin[idx] = np.cos(heading), np.sin(heading)
        self.line_length[idx] = np.hypot(delta[..., 0], delta[..., 1])
        self.ref_progress[idx] = 0.0

    def _update_phases(self, fleet: Fleet, pose: np.ndarray) -> None:
        """Phase changes of the followers still on their way (turning or going to the P.O.P)."""
        n = self.config.n_followers
        phase = self.phase.reshape(-1)
        rows = np.flatnonzero(phase <= Mode.GO_TO_POP)
        if not len(rows):
            return
        me = pose.take(rows, axis=0)
        line_heading = self.line_heading.reshape(-1)
        # Turning in place does not move the robot, so aiming every step is aiming once.
        turning = rows[phase[rows] == Mode.TURN_TO_POP]
        if len(turning):
            turner = pose.take(turning, axis=0)
            delta = self.pop_xy.reshape(-1, 2).take(turning, axis=0) - turner[:, :2]
            line_heading[turning] = np.arctan2(delta[:, 1], delta[:, 0])
            # 1 -> 2: the feed-forward turn is complete (it ends exactly on the line's heading),
            # or the robot has left the spot it turns on: another policy drives it (DAgger),
            # and a turn in place would never end; the line is then aimed from where it is.
            origin = self.turn_origin.reshape(-1, 2).take(turning, axis=0)
            moved = np.hypot(*(turner[:, :2] - origin).T) > self.turn_drift_m
            turned = turning[(np.abs(wrap_angle(line_heading[turning] - turner[:, 2])) < self.turn_tolerance_rad)
                             | moved]
            if len(turned):
                b_idx, j_idx = np.divmod(turned, n)
                self._plan_lines(fleet, (b_idx, j_idx))
                phase[turned] = Mode.GO_TO_POP
        # 2 -> 3 / 4: arrival at the spot (the line's end reached or passed).
        start = self.line_start.reshape(-1, 2).take(rows, axis=0)
        cos, sin = self.line_cos.reshape(-1)[rows], self.line_sin.reshape(-1)[rows]
        along = (me[:, 0] - start[:, 0]) * cos + (me[:, 1] - start[:, 1]) * sin
        arrived = (phase[rows] == Mode.GO_TO_POP) & (along >= self.line_length.reshape(-1)[rows])
        # Members join their predecessor on entering its platoon circle.
        is_head = self._is_head.reshape(-1)[rows]
        pred = pose.take((rows // n) * n + self._pred_robot.reshape(-1)[rows], axis=0)
        gap = np.hypot(me[:, 0] - pred[:, 0], me[:, 1] - pred[:, 1])
        joined = ~is_head & (gap < self._join_radius.reshape(-1)[rows])
        new = np.where(arrived & is_head, Mode.FOLLOW_LEADER,
                       np.where((arrived | joined) & ~is_head, Mode.FOLLOW_PREDECESSOR, phase[rows]))
        phase[rows] = new

    def nominal(self, fleet: Fleet, vel: np.ndarray, pose: np.ndarray | None = None):
        """Each follower's law by its phase: one method per :class:`Mode`, on the rows in that phase."""
        pose = fleet.follower_pose.reshape(-1, 3) if pose is None else pose
        self._update_phases(fleet, pose)
        m = fleet.batch_size * self.config.n_followers
        phase = self.phase.reshape(-1)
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
        pred = env * n + self._pred_robot.reshape(-1)[rows]
        p_pose = pose.take(pred, axis=0)
        p_cos, p_sin = np.cos(p_pose[:, 2]), np.sin(p_pose[:, 2])  # once, for its velocity and the goal
        p_speed = vel[:, 1:, 0].reshape(-1).take(pred)
        p_vel = np.stack((p_speed * p_cos, p_speed * p_sin), axis=-1)
        rel = self._pred_offset.reshape(-1, 2).take(rows, axis=0)
        slot_key = fleet.slot_key.reshape(-1).take(rows)
        vr_offset = fleet.scenario.platoon_vr_offset.take(slot_key, axis=0).astype(self.dtype, copy=False)
        v, w = self._track_slot(fleet, vel, env, slot_key, pose.take(rows, axis=0), p_pose[:, :2], p_vel, rel,
                                vr_offset, rows)
        return v, w, compose(p_pose, rel, p_cos, p_sin)

    def _go_to_pop(self, fleet: Fleet, vel: np.ndarray, pose: np.ndarray, rows: np.ndarray):
        """Phase 2: Kanayama tracking of a reference on the straight line to the P.O.P (``omega_r = 0``)."""
        heading = self.line_heading.reshape(-1)[rows]
        cos, sin = self.line_cos.reshape(-1)[rows], self.line_sin.reshape(-1)[rows]
        progress = self.ref_progress.reshape(-1)
        start = self.line_start.reshape(-1, 2).take(rows, axis=0)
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
        return v, w, self.pop_xy.reshape(-1, 2).take(rows, axis=0)

    def _turn_to_pop(self, fleet: Fleet, vel: np.ndarray, pose: np.ndarray, rows: np.ndarray):
        """Phase 1: turning in place, feed-forward by the remaining angle, completed within the limit."""
        cfg = self.config
        turn = wrap_angle(self.line_heading.reshape(-1)[rows] - pose[:, 2].take(rows))
        w = np.clip(turn / cfg.dt_s, -cfg.omega_max_rad_s, cfg.omega_max_rad_s)
        return np.zeros(len(rows), dtype=self.dtype), w, self.pop_xy.reshape(-1, 2).take(rows, axis=0)

    def _conflict_mask(self, fleet: Fleet, rows: np.ndarray) -> np.ndarray | bool:
        # A member VR-following its predecessor keeps its slot distance from it by
        # construction (the paper's Fig. 3 argument), so that contact is no conflict.
        if not self.exempt_predecessor:
            return True
        mask = np.ones((len(rows), self.config.n_robots), dtype=bool)
        follow = self.phase.reshape(-1)[rows] == Mode.FOLLOW_PREDECESSOR
        mask[np.flatnonzero(follow), self._pred_robot.reshape(-1)[rows[follow]] + 1] = False
        return mask

    def _after_avoidance(self, fleet: Fleet, mode: np.ndarray) -> None:
        # A follower that had to avoid on its way to the P.O.P turns toward it again
        # from wherever avoidance left it (TURN_TO_POP re-aims every step).
        avoided = (mode >= Mode.L_PHI) & (self.phase <= Mode.GO_TO_POP)
        if avoided.any():
            self.phase[avoided] = Mode.TURN_TO_POP
            self.turn_origin[avoided] = fleet.follower_pose[..., :2][avoided]


STRATEGIES = {"vr": VROnlyStrategy, "hybrid": HybridStrategy, "cascade": CascadeStrategy}


def make_strategy(name: str, config: CascadeFormationConfig, **kwargs) -> FormationStrategy:
    """A strategy by name: ``vr``, ``hybrid`` or ``cascade``."""
    if name not in STRATEGIES:
        raise ValueError(f"strategy must be one of {sorted(STRATEGIES)}, got {name!r}")
    return STRATEGIES[name](config, **kwargs)
