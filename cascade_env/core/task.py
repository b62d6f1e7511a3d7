"""The formation task on the batched core: observations, rewards, episode ends.

:class:`FormationTask` is the one implementation behind every env of this
project: the PettingZoo parallel env and the Gymnasium env are views of a batch
of one, the vector envs views of a batch of many. Actions are normalized,
``a in [-1, 1]^2`` per follower, scaled to ``(v, omega) = a * (v_max, omega_max)``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .config import CascadeFormationConfig
from .fleet import Fleet, Scenario
from .kinematics import to_local, wrap_angle
from .planning import PopPlan

__all__ = ["FormationTask", "OBS_CLIP", "NEIGHBOUR_FEATURES", "PLAN_FEATURES", "observation_layout"]

OBS_CLIP = 10.0
NEIGHBOUR_FEATURES = ("present", "dx", "dy", "sin_dtheta", "cos_dtheta", "dvx", "dvy")
PLAN_FEATURES = ("pop_dx", "pop_dy", "is_sub_leader", "pred_dx", "pred_dy", "pred_sin_dtheta", "pred_cos_dtheta")


def observation_layout(config: CascadeFormationConfig) -> list[str]:
    """Name of every entry of one agent's observation, in order."""
    names = ["slot_x_e", "slot_y_e", "slot_sin_theta_e", "slot_cos_theta_e", "leader_v", "leader_omega",
             "last_action_v", "last_action_omega"]
    # Neighbours past the fleet's N others are padding, always zero (present = 0).
    for k in range(config.n_neighbours):
        names += [f"neighbour{k}_{f}" for f in NEIGHBOUR_FEATURES]
    if config.observe_plan:
        names += list(PLAN_FEATURES)
    return names


class FormationTask:
    """A batch of ``batch_size`` formation episodes sharing one config.

    Attributes:
        fleet: the batched state (poses, commands, steps, slot assignment).
        last_action: ``(B, N, 2)`` the normalized actions applied last step.
        collided: ``(B,)`` whether two bodies overlapped in this episode so far.
        formed_since: ``(B,)`` step from which every follower has stayed in formation, -1 if not now.
        pop_xy: ``(B, N, 2)`` the cascade plan's P.O.P spots (with ``observe_plan``, or set by the expert).
        display_mode: ``(B, N)`` modes the renderer colours by, ``-1`` when unknown (the expert sets them).
    """

    def __init__(self, config: CascadeFormationConfig, batch_size: int = 1) -> None:
        self.config = config
        self.scenario = Scenario(config)
        self.fleet = Fleet(self.scenario, batch_size)
        b, n = self.fleet.batch_size, config.n_followers
        self.batch_size = b
        self.last_action = np.zeros((b, n, 2))
        self.collided = np.zeros(b, dtype=bool)
        self.formed_since = np.full(b, -1, dtype=np.int64)
        self.pop_xy = np.zeros((b, n, 2))
        self.display_mode = np.full((b, n), -1, dtype=np.int8)
        self._rngs: list[np.random.Generator | None] = [None] * b
        self._limit = np.array([config.v_max_m_s, config.omega_max_rad_s])
        self._pop_plan = PopPlan(self.scenario)
        self.obs_dim = len(observation_layout(config))
        self.state_dim = 6 * config.n_robots + 3
        self._k = min(config.n_neighbours, n)
        self.slot_error = np.zeros((b, n, 2))
        self.slot_heading_error = np.zeros((b, n))
        self._sin_head, self._cos_head = np.zeros((b, n)), np.ones((b, n))
        self.pos_err_m = np.zeros((b, n))
        self.head_err_rad = np.zeros((b, n))
        self.min_dist_m = np.full((b, n), np.inf)
        self.intrusion = np.zeros((b, n))
        self.clearance_contacts = np.zeros((b, n), dtype=np.int64)
        self.body_contact = np.zeros((b, n), dtype=bool)
        self.in_formation = np.zeros((b, n), dtype=bool)
        self._neighbour_key_bits = max(int(config.n_robots - 1).bit_length(), 1)
        self._obs_columns = np.empty((self.obs_dim, b, n), dtype=np.float32)

    # -- episodes -------------------------------------------------------------------
    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None, seeds: Sequence[int | None] | None = None,
              initial_poses: np.ndarray | None = None) -> None:
        """Start new episodes in ``env_ids`` (all when ``None``).

        ``seeds[i]`` re-seeds env ``env_ids[i]``'s generator (``None`` keeps it going).
        ``initial_poses`` ``(k, N, 3)`` world poses replace the random draw.
        """
        ids = np.arange(self.batch_size) if env_ids is None else np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if len(ids) == 0:
            return
        if initial_poses is None:
            poses = np.empty((len(ids), self.config.n_followers, 3))
            for i, e in enumerate(ids):  # per env: each has its own seeded generator
                seed = None if seeds is None else seeds[i]
                if seed is not None or self._rngs[e] is None:
                    self._rngs[e] = np.random.default_rng(seed)
                poses[i] = self.scenario.sample_initial_poses(self._rngs[e], 1)[0]
        else:
            poses = self.scenario.check_initial_poses(initial_poses)
            if len(poses) != len(ids):
                raise ValueError(f"initial_poses: expected {len(ids)} fleets of poses, got {len(poses)}")
        self.fleet.reset(poses, ids)
        self.last_action[ids] = 0.0
        self.collided[ids] = False
        self.formed_since[ids] = -1
        self.display_mode[ids] = -1
        if self.config.observe_plan:
            self.pop_xy[ids] = self._pop_plan(poses, self.fleet.slot_of[ids])
        self._update_status(ids)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply normalized actions ``(B, N, 2)`` (clipped to ``[-1, 1]``).

        Returns ``reward (B, N)``, ``terminated (B,)``, ``truncated (B,)``.
        """
        action = np.clip(action, -1.0, 1.0)
        previous = self.last_action
        self.fleet.step(action * self._limit)
        self.last_action = action
        self._update_status()
        cfg = self.config
        change = action - previous
        # Sums over the two action components written out: an axis of length 2 is slow to reduce.
        effort = action[..., 0] * action[..., 0] + action[..., 1] * action[..., 1]
        smoothness = change[..., 0] * change[..., 0] + change[..., 1] * change[..., 1]
        reward = (
            -cfg.reward_formation_per_m * self.pos_err_m
            - cfg.reward_heading_per_rad * self.head_err_rad
            - cfg.reward_clearance * self.intrusion
            - cfg.reward_collision * self.body_contact
            - cfg.reward_effort * effort
            - cfg.reward_smoothness * smoothness
            + cfg.reward_in_formation * self.in_formation
        )
        if cfg.team_reward:
            reward = np.broadcast_to(reward.mean(axis=1, keepdims=True), reward.shape).copy()
        terminated = self.collided & cfg.terminate_on_collision
        truncated = (self.fleet.step_count >= cfg.max_steps) & ~terminated
        return reward, terminated, truncated

    def _update_status(self, ids: np.ndarray | None = None) -> None:
        """Per-step figures every consumer reads: errors, contacts, formation.

        With ``ids`` only those envs are recomputed (after a partial reset), so an
        autoreset of a few envs costs a few envs' work.
        """
        cfg, fleet = self.config, self.fleet
        sel = slice(None) if ids is None else ids
        pose, dist = fleet.pose[sel], fleet.dist_m[:, sel]
        cl, sl = fleet.heading_cos[sel, :1], fleet.heading_sin[sel, :1]
        c, s = fleet.follower_cos[sel], fleet.follower_sin[sel]
        ox, oy = fleet.slot_x_m[sel], fleet.slot_y_m[sel]
        # Slot minus robot, in world then in the robot's frame (paper eq. 5).
        ex = pose[:, :1, 0] + cl * ox - sl * oy - pose[:, 1:, 0]
        ey = pose[:, :1, 1] + sl * ox + cl * oy - pose[:, 1:, 1]
        self.slot_error[sel, :, 0] = c * ex + s * ey
        self.slot_error[sel, :, 1] = c * ey - s * ex
        head = wrap_angle(pose[:, :1, 2] - pose[:, 1:, 2])
        self.slot_heading_error[sel] = head
        self._sin_head[sel] = sl * c - cl * s  # sin(theta_L - theta), without new trigonometry
        self._cos_head[sel] = cl * c + sl * s
        pos_err = np.sqrt(ex * ex + ey * ey)
        abs_head = np.abs(head)
        self.pos_err_m[sel] = pos_err
        self.head_err_rad[sel] = abs_head
        r_c, r_b = cfg.clearance_radius_m, cfg.body_radius_m
        # Reductions over the other robot run along the geometry's leading axis: row operations.
        self.min_dist_m[sel] = dist.min(axis=0)
        self.intrusion[sel] = np.clip((2.0 * r_c - dist) * (1.0 / (2.0 * (r_c - r_b))), 0.0, 1.0).sum(axis=0)
        self.clearance_contacts[sel] = (dist < 2.0 * r_c).sum(axis=0)
        body = self.min_dist_m[sel] < 2.0 * r_b
        self.body_contact[sel] = body
        in_form = (pos_err < cfg.formation_tolerance_m) & (abs_head < cfg.formation_tolerance_rad)
        self.in_formation[sel] = in_form
        self.collided[sel] |= body.any(axis=1)
        since = self.formed_since[sel]
        self.formed_since[sel] = np.where(in_form.all(axis=1), np.where(since < 0, fleet.step_count[sel], since), -1)

    def _nearest(self) -> np.ndarray:
        """Robot index ``(K, B, N)`` of each follower's ``K`` nearest other robots, nearest first.

        A partial sorting network over the robots (the geometry's leading axis):
        each pass bubbles the next smallest distance forward with whole-batch
        ``minimum``/``maximum``. The robot's index rides in the low bits of the
        distance's IEEE-754 pattern (which orders like the distance for
        non-negative floats), so the swaps need no index bookkeeping; the change
        to the distance is a few ulp, and ties go to the lower index. Past ~64
        comparators ``np.partition`` along the leading axis is cheaper.
        """
        dist = self.fleet.dist_m
        r, k = dist.shape[0], self._k
        bits = self._neighbour_key_bits
        low = (1 << bits) - 1
        key = np.minimum(dist, 1e300).view(np.int64) & ~low  # finite: an inf pattern with index bits would be NaN
        key |= np.arange(r).reshape(r, 1, 1)
        if k * (r - 1) <= 64:
            rows = list(key)
            for p in range(k):
                for i in range(r - 1, p, -1):
                    rows[i - 1], rows[i] = np.minimum(rows[i - 1], rows[i]), np.maximum(rows[i - 1], rows[i])
            first = np.stack(rows[:k])
        else:
            first = np.partition(key, np.arange(k), axis=0)[:k]
        return first & low

    # -- what agents see --------------------------------------------------------------
    def observe(self) -> np.ndarray:
        """Observations ``(B, N, obs_dim)`` float32; see :func:`observation_layout`."""
        cfg, fleet = self.config, self.fleet
        b, n = self.batch_size, cfg.n_followers
        scale = 1.0 / cfg.obs_distance_scale_m
        # Built feature-major, (obs_dim, B, N): every write is one contiguous row and the
        # layout change is a single transposing copy at the end; writing columns of
        # (B, N, obs_dim) directly costs several times more. The buffer is kept: fresh
        # megabytes per step cost as much again in page faults.
        cols = self._obs_columns
        # Only distances can leave [-OBS_CLIP, OBS_CLIP]; they are clipped where written.
        np.clip(self.slot_error[..., 0] * scale, -OBS_CLIP, OBS_CLIP, out=cols[0])
        np.clip(self.slot_error[..., 1] * scale, -OBS_CLIP, OBS_CLIP, out=cols[1])
        cols[2] = self._sin_head
        cols[3] = self._cos_head
        leader_cmd = self.scenario.leader.command[fleet.step_count]
        cols[4] = (leader_cmd[:, 0] * (1.0 / cfg.v_max_m_s))[:, None]
        cols[5] = (leader_cmd[:, 1] * (1.0 / cfg.omega_max_rad_s))[:, None]
        cols[6] = self.last_action[..., 0]
        cols[7] = self.last_action[..., 1]
        k = self._k
        if k > 0:
            r = cfg.n_robots
            near = self._nearest()  # (K, B, N) robot indices
            pair = near * (b * n) + np.arange(b * n).reshape(b, n)
            robot = near + np.arange(0, b * r, r).reshape(b, 1)
            gdx, gdy = fleet.rel_x_m.reshape(-1).take(pair), fleet.rel_y_m.reshape(-1).take(pair)
            c_all, s_all = fleet.heading_cos, fleet.heading_sin
            ck, sk = c_all.reshape(-1).take(robot), s_all.reshape(-1).take(robot)
            inv_v = 1.0 / cfg.v_max_m_s
            vk = fleet.command[..., 0].reshape(-1).take(robot) * inv_v
            c, s = fleet.follower_cos, fleet.follower_sin
            cs, ss = c * scale, s * scale
            nb = cols[8:8 + 7 * k].reshape(k, 7, b, n)  # per neighbour, its 7 features
            nb[:, 0] = 1.0
            np.clip(cs * gdx + ss * gdy, -OBS_CLIP, OBS_CLIP, out=nb[:, 1])
            np.clip(cs * gdy - ss * gdx, -OBS_CLIP, OBS_CLIP, out=nb[:, 2])
            # Relative heading from the headings' own sines and cosines: no new trigonometry.
            sin_rel = sk * c - ck * s
            cos_rel = ck * c + sk * s
            nb[:, 3] = sin_rel
            nb[:, 4] = cos_rel
            # The other's velocity v_k (cos, sin)(theta_k - theta_j) minus one's own (v_j, 0), over v_max.
            nb[:, 5] = vk * cos_rel - fleet.command[:, 1:, 0] * inv_v
            nb[:, 6] = vk * sin_rel
        cols[8 + 7 * k:8 + 7 * cfg.n_neighbours] = 0.0  # absent neighbours
        if cfg.observe_plan:
            start = 8 + 7 * cfg.n_neighbours
            me = fleet.follower_pose
            pop = to_local(self.pop_xy, me) * scale
            np.clip(pop[..., 0], -OBS_CLIP, OBS_CLIP, out=cols[start])
            np.clip(pop[..., 1], -OBS_CLIP, OBS_CLIP, out=cols[start + 1])
            parent_slot = self.scenario.platoons.parent[fleet.slot_of]
            robot_of_slot = np.argsort(fleet.slot_of, axis=1)
            pred = np.where(parent_slot >= 0, np.take_along_axis(robot_of_slot, np.maximum(parent_slot, 0), 1) + 1, 0)
            cols[start + 2] = parent_slot < 0
            p = fleet.pose[np.arange(b)[:, None], pred]
            rel = to_local(p[..., :2], me) * scale
            np.clip(rel[..., 0], -OBS_CLIP, OBS_CLIP, out=cols[start + 3])
            np.clip(rel[..., 1], -OBS_CLIP, OBS_CLIP, out=cols[start + 4])
            cols[start + 5] = np.sin(p[..., 2] - me[..., 2])
            cols[start + 6] = np.cos(p[..., 2] - me[..., 2])
        return np.ascontiguousarray(cols.reshape(self.obs_dim, b * n).T).reshape(b, n, self.obs_dim)

    def state(self) -> np.ndarray:
        """Global state ``(B, 6 R + 3)`` float32 for centralized critics.

        Per robot (leader first): position in the leader's frame (scaled), sin and
        cos of heading relative to the leader, last command over the limits; then
        the leader's command over the limits and the elapsed fraction of the episode.
        """
        cfg, fleet = self.config, self.fleet
        leader = fleet.leader_pose
        rel = to_local(fleet.pose[..., :2], leader[:, None, :]) / cfg.obs_distance_scale_m
        dth = fleet.pose[..., 2] - leader[:, None, 2]
        per_robot = np.concatenate((rel, np.sin(dth)[..., None], np.cos(dth)[..., None], fleet.command / self._limit),
                                   axis=-1)
        leader_cmd = self.scenario.leader.command[fleet.step_count] / self._limit
        frac = (fleet.step_count / cfg.max_steps)[:, None]
        out = np.concatenate((per_robot.reshape(self.batch_size, -1), leader_cmd, frac), axis=-1)
        return np.clip(out, -OBS_CLIP, OBS_CLIP).astype(np.float32)

    def step_info(self, b: int) -> dict:
        """The core's per-step metrics of env ``b`` (per-follower arrays, and fleet-wide figures)."""
        return {
            "formation_error_m": self.pos_err_m[b].copy(),
            "heading_error_rad": self.head_err_rad[b].copy(),
            "in_formation": self.in_formation[b].copy(),
            "clearance_contacts": self.clearance_contacts[b].copy(),
            "body_collision": self.body_contact[b].copy(),
        }

    def episode_info(self, b: int) -> dict:
        """Fleet-wide figures of env ``b`` now; ``success`` is meaningful at the episode's end."""
        all_in = bool(self.in_formation[b].all())
        since = int(self.formed_since[b])
        return {
            "time_s": float(self.fleet.time_s[b]),
            "mean_formation_error_m": float(self.pos_err_m[b].mean()),
            "min_pair_distance_m": float(self.min_dist_m[b].min()),
            "collided": bool(self.collided[b]),
            "success": bool(all_in and not self.collided[b]),
            "time_to_formation_s": since * self.config.dt_s if since >= 0 else None,
        }
