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
        r = config.n_robots
        self.slot_error = np.zeros((b, n, 2))
        self.slot_heading_error = np.zeros((b, n))
        self.pos_err_m = np.zeros((b, n))
        self.head_err_rad = np.zeros((b, n))
        self.dx, self.dy = np.zeros((b, n, r)), np.zeros((b, n, r))
        self.dist = np.full((b, n, r), np.inf)  # follower j to robot i (leader 0); inf for itself
        self.intrusion = np.zeros((b, n))
        self.clearance_contacts = np.zeros((b, n), dtype=np.int64)
        self.body_contact = np.zeros((b, n), dtype=bool)
        self.in_formation = np.zeros((b, n), dtype=bool)
        self._cos, self._sin = np.ones((b, r)), np.zeros((b, r))
        self._sin_head, self._cos_head = np.zeros((b, n)), np.ones((b, n))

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
        action = np.minimum(np.maximum(action, -1.0), 1.0)
        previous = self.last_action
        self.fleet.step(action * self._limit)
        self.last_action = action
        self._update_status()
        cfg = self.config
        reward = (
            -cfg.reward_formation_per_m * self.pos_err_m
            - cfg.reward_heading_per_rad * self.head_err_rad
            - cfg.reward_clearance * self.intrusion
            - cfg.reward_collision * self.body_contact
            - cfg.reward_effort * np.sum(action * action, axis=-1)
            - cfg.reward_smoothness * np.sum((action - previous) ** 2, axis=-1)
            + cfg.reward_in_formation * self.in_formation
        )
        if cfg.team_reward:
            reward = np.broadcast_to(reward.mean(axis=1, keepdims=True), reward.shape).copy()
        terminated = self.collided & cfg.terminate_on_collision
        truncated = (self.fleet.step_count >= cfg.max_steps) & ~terminated
        return reward, terminated, truncated

    def _update_status(self, ids: np.ndarray | None = None) -> None:
        """Per-step geometry every consumer reads: errors, contacts, formation.

        With ``ids`` only those envs are recomputed (after a partial reset), so an
        autoreset of a few envs costs a few envs' work.
        """
        cfg, fleet = self.config, self.fleet
        if ids is None:
            sel = slice(None)
            pose, slot_of = fleet.pose, fleet.slot_of
            dx, dy, dist = (g[:, 1:] for g in fleet.pair_geometry())
        else:
            sel = ids
            pose, slot_of = fleet.pose[ids], fleet.slot_of[ids]
            x, y = pose[..., 0], pose[..., 1]
            dx = x[:, None, :] - x[:, 1:, None]
            dy = y[:, None, :] - y[:, 1:, None]
            dist = np.sqrt(dx * dx + dy * dy)
            n = cfg.n_followers
            dist[:, np.arange(n), np.arange(1, n + 1)] = np.inf
        me, leader = pose[:, 1:], pose[:, 0]
        offsets = self.scenario.slots[slot_of]
        cl, sl = np.cos(leader[:, 2:3]), np.sin(leader[:, 2:3])
        # Slot minus robot, in world then in the robot's frame (paper eq. 5).
        ex = leader[:, 0:1] + cl * offsets[..., 0] - sl * offsets[..., 1] - me[..., 0]
        ey = leader[:, 1:2] + sl * offsets[..., 0] + cl * offsets[..., 1] - me[..., 1]
        c_all, s_all = np.cos(pose[..., 2]), np.sin(pose[..., 2])  # (b, R), reused by observe()
        self._cos[sel], self._sin[sel] = c_all, s_all
        c, s = c_all[:, 1:], s_all[:, 1:]
        self.slot_error[sel, :, 0] = c * ex + s * ey
        self.slot_error[sel, :, 1] = c * ey - s * ex
        head = wrap_angle(leader[:, 2:3] - me[..., 2])
        self.slot_heading_error[sel] = head
        self._sin_head[sel] = s_all[:, :1] * c - c_all[:, :1] * s  # sin(theta_L - theta)
        self._cos_head[sel] = c_all[:, :1] * c + s_all[:, :1] * s
        pos_err = np.sqrt(ex * ex + ey * ey)
        self.pos_err_m[sel] = pos_err
        self.head_err_rad[sel] = np.abs(head)
        self.dx[sel], self.dy[sel], self.dist[sel] = dx, dy, dist
        r_c, r_b = cfg.clearance_radius_m, cfg.body_radius_m
        self.intrusion[sel] = np.clip((2.0 * r_c - dist) * (1.0 / (2.0 * (r_c - r_b))), 0.0, 1.0).sum(axis=-1)
        self.clearance_contacts[sel] = (dist < 2.0 * r_c).sum(axis=-1)
        body = self.intrusion[sel] > 0.0
        if body.any():  # bodies can only touch inside clearance contact, which is rare
            body &= (dist < 2.0 * r_b).any(axis=-1)
        self.body_contact[sel] = body
        in_form = (pos_err < cfg.formation_tolerance_m) & (np.abs(head) < cfg.formation_tolerance_rad)
        self.in_formation[sel] = in_form
        self.collided[sel] |= body.any(axis=1)
        since = self.formed_since[sel]
        self.formed_since[sel] = np.where(in_form.all(axis=1), np.where(since < 0, fleet.step_count[sel], since), -1)

    # -- what agents see --------------------------------------------------------------
    def observe(self) -> np.ndarray:
        """Observations ``(B, N, obs_dim)`` float32; see :func:`observation_layout`."""
        cfg, fleet = self.config, self.fleet
        b, n = self.batch_size, cfg.n_followers
        scale = 1.0 / cfg.obs_distance_scale_m
        obs = np.zeros((b, n, self.obs_dim), dtype=np.float32)
        obs[..., 0:2] = self.slot_error * scale
        obs[..., 2] = self._sin_head
        obs[..., 3] = self._cos_head
        obs[..., 4:6] = (self.scenario.leader.command[fleet.step_count] / self._limit)[:, None, :]
        obs[..., 6:8] = self.last_action
        k = self._k
        if k > 0:
            r = cfg.n_robots
            order = np.argsort(self.dist, axis=-1)[..., :k]  # (B, N, K), nearest first
            pair = (order + (np.arange(b * n) * r).reshape(b, n, 1)).reshape(-1)
            robot = (order + (np.arange(b) * r).reshape(b, 1, 1)).reshape(-1)
            gdx = self.dx.reshape(-1)[pair].reshape(b, n, k)
            gdy = self.dy.reshape(-1)[pair].reshape(b, n, k)
            c_all, s_all = self._cos, self._sin  # (B, R) of every robot's heading
            v = fleet.command[..., 0]
            vx_all, vy_all = v * c_all, v * s_all
            vx = vx_all.reshape(-1)[robot].reshape(b, n, k) - vx_all[:, 1:, None]
            vy = vy_all.reshape(-1)[robot].reshape(b, n, k) - vy_all[:, 1:, None]
            ck = c_all.reshape(-1)[robot].reshape(b, n, k)
            sk = s_all.reshape(-1)[robot].reshape(b, n, k)
            c3, s3 = c_all[:, 1:, None], s_all[:, 1:, None]
            nb = obs[..., 8:8 + 7 * k].reshape(b, n, k, 7)  # a view into obs
            nb[..., 0] = 1.0
            nb[..., 1] = (c3 * gdx + s3 * gdy) * scale
            nb[..., 2] = (c3 * gdy - s3 * gdx) * scale
            # sin and cos of theta_k - theta_j from the headings' own, without new trigonometry.
            nb[..., 3] = sk * c3 - ck * s3
            nb[..., 4] = ck * c3 + sk * s3
            inv_v = 1.0 / cfg.v_max_m_s
            nb[..., 5] = (c3 * vx + s3 * vy) * inv_v
            nb[..., 6] = (c3 * vy - s3 * vx) * inv_v
        if cfg.observe_plan:
            start = 8 + 7 * cfg.n_neighbours
            me = fleet.follower_pose
            obs[..., start:start + 2] = to_local(self.pop_xy, me) * scale
            parent_slot = self.scenario.platoons.parent[fleet.slot_of]
            robot_of_slot = np.argsort(fleet.slot_of, axis=1)
            pred = np.where(parent_slot >= 0, np.take_along_axis(robot_of_slot, np.maximum(parent_slot, 0), 1) + 1, 0)
            obs[..., start + 2] = parent_slot < 0
            p = fleet.pose[np.arange(b)[:, None], pred]
            obs[..., start + 3:start + 5] = to_local(p[..., :2], me) * scale
            obs[..., start + 5] = np.sin(p[..., 2] - me[..., 2])
            obs[..., start + 6] = np.cos(p[..., 2] - me[..., 2])
        return np.clip(obs, -OBS_CLIP, OBS_CLIP, out=obs)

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
            "min_pair_distance_m": float(self.dist[b].min()),
            "collided": bool(self.collided[b]),
            "success": bool(all_in and not self.collided[b]),
            "time_to_formation_s": since * self.config.dt_s if since >= 0 else None,
        }
