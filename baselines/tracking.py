"""The nominal law that holds a slot: VR tracking of the slot's reference robot, and its two sub-states.

A mixin of :class:`~baselines.formation.FormationStrategy`: every strategy holds
its slots by this law (docs/control.md, "VR tracking of the slot reference"); the
cascade adds the short-lever approach (``Mode.APPROACH``) and the turn-around
(``Mode.TURN_AROUND``), each kept from step to step by a hysteresis flag of the
strategy's :class:`~baselines.state.FollowerState`.
"""

from __future__ import annotations

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.fleet import Fleet
from cascade_env.core.kinematics import compose

from .controllers import VirtualRobotTracking
from .state import FollowerState

__all__ = ["SlotTracking"]


class SlotTracking:
    """VR tracking of each follower's slot reference, from the leader or from the robot ahead in its platoon.

    Reads of its host (:class:`~baselines.formation.FormationStrategy`): ``config``,
    ``dtype``, ``vr``, ``state``, ``approach_radius_m``, ``approach_lever_m``, ``turn_around``.
    """

    config: CascadeFormationConfig
    dtype: np.dtype
    vr: VirtualRobotTracking
    state: FollowerState
    approach_radius_m: float | None
    approach_lever_m: float
    turn_around: bool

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
        approaching = self.state.approaching.reshape(-1)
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
        turning = self.state.turning.reshape(-1)
        back = ((facing < 0.0) & ahead) | (turning[rows] & (facing < np.cos(np.pi / 4)))
        turning[rows] = back
        if back.any():
            v[back] = 0.0
            left = c * sin_ref - s * cos_ref >= 0.0  # sin(theta_ref - theta)
            w[back] = np.where(left[back], self.config.omega_max_rad_s, -self.config.omega_max_rad_s)
