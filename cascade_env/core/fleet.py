"""The batched simulation core: one array layout for one fleet or thousands.

State arrays are shaped ``(batch, robots, ...)`` with robot 0 the leader and
robots ``1..N`` the followers. The single envs, the vector env and the
vectorized experts all read and write these same arrays, so there is one copy
of the physics.
"""

from __future__ import annotations

import numpy as np

from .config import CascadeFormationConfig
from .formations import Platoons, decompose_platoons
from .geometry import pairwise_distances
from .kinematics import compose, unicycle_step, wrap_angle
from .trajectories import LeaderPlan, make_trajectory

__all__ = ["Scenario", "Fleet", "assign_slots"]


def assign_slots(scenario: "Scenario", follower_pose: np.ndarray, rule: str) -> np.ndarray:
    """Slot held by each follower, ``(B, N)`` ints, for initial poses ``(B, N, 3)``.

    ``"index"``: follower j holds slot j. ``"optimal"``: the assignment of least
    total squared distance from the initial positions to the slots at ``t = 0``
    (``scipy.optimize.linear_sum_assignment``), then within each platoon the
    followers are re-ordered so that priority (lower index) goes with the front:
    the paper's sub-leader is its platoon's highest-priority member.
    """
    b, n = follower_pose.shape[:2]
    if rule == "index":
        return np.broadcast_to(np.arange(n), (b, n)).copy()
    from scipy.optimize import linear_sum_assignment

    slot_xy = scenario.slot_positions(scenario.leader.pose[0])
    cost = np.sum((follower_pose[:, :, None, :2] - slot_xy[None, None]) ** 2, axis=-1)
    slot_of = np.empty((b, n), dtype=np.int64)
    platoons = scenario.platoons
    # Rank of each slot inside its platoon, and the platoon's slots front to back.
    for e in range(b):  # once per reset of env e; linear_sum_assignment has no batched form
        _, cols = linear_sum_assignment(cost[e])
        slot_of[e] = cols
    for head in platoons.heads:
        members = platoons.members(head)
        if len(members) < 2:
            continue
        holds = np.isin(slot_of, members)  # (B, N): followers in this platoon
        # Followers in the platoon, in index order, take its slots front to back.
        ranks = np.cumsum(holds, axis=1) - 1
        slot_of = np.where(holds, members[np.clip(ranks, 0, len(members) - 1)], slot_of)
    return slot_of


class Scenario:
    """What every episode of a config shares: slots, platoons and the leader's motion."""

    def __init__(self, config: CascadeFormationConfig) -> None:
        self.config = config
        self.slots = config.slots
        self.platoons: Platoons = decompose_platoons(self.slots)
        self.leader = LeaderPlan(make_trajectory(config.trajectory, config.leader_speed_m_s),
                                 config.dt_s, config.max_steps)

    @property
    def n_followers(self) -> int:
        return self.config.n_followers

    def slot_positions(self, leader_pose: np.ndarray, slot_of: np.ndarray | None = None) -> np.ndarray:
        """World positions ``(..., N, 2)`` of the slots, for leader poses ``(..., 3)``.

        With ``slot_of`` ``(..., N)`` (the slot each follower holds), entry ``j`` is follower ``j``'s slot.
        """
        offsets = self.slots if slot_of is None else self.slots[slot_of]
        return compose(leader_pose[..., None, :], offsets)

    def sample_initial_poses(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """Follower poses ``(batch, N, 3)`` drawn from the config's initial distribution.

        Positions are uniform in the spawn rectangle of the leader's initial frame,
        no two robots (leader included) closer than ``min_spawn_separation_m``;
        headings are uniform. Robots that conflict with a lower-indexed one are
        redrawn together until none does.
        """
        cfg = self.config
        n = cfg.n_followers
        lo = np.array([cfg.spawn_x_range_m[0], cfg.spawn_y_range_m[0]])
        hi = np.array([cfg.spawn_x_range_m[1], cfg.spawn_y_range_m[1]])
        sep = cfg.min_spawn_separation_m
        pts = np.zeros((batch_size, n + 1, 2))  # index 0: the leader at the origin
        pts[:, 1:] = rng.uniform(lo, hi, size=(batch_size, n, 2))
        earlier = np.tril(np.ones((n + 1, n + 1), dtype=bool), k=-1)
        for _ in range(10_000):
            dist = pairwise_distances(pts)
            bad = ((dist < sep) & earlier).any(axis=-1)
            if not bad.any():
                break
            pts[bad] = rng.uniform(lo, hi, size=(int(bad.sum()), 2))
        else:  # pragma: no cover - the config's area check prevents this
            raise RuntimeError("could not draw a non-overlapping initial distribution")
        heading = rng.uniform(-np.pi, np.pi, size=(batch_size, n))
        local = np.concatenate((pts[:, 1:], heading[..., None]), axis=-1)
        return self.to_world(local)

    def to_world(self, local_pose: np.ndarray) -> np.ndarray:
        """Poses given in the leader's initial frame, in the world frame."""
        start = self.leader.pose[0]
        out = np.empty_like(local_pose, dtype=float)
        out[..., :2] = compose(np.broadcast_to(start, local_pose.shape), local_pose[..., :2])
        out[..., 2] = wrap_angle(local_pose[..., 2] + start[2])
        return out

    def check_initial_poses(self, follower_pose: np.ndarray) -> np.ndarray:
        """Validate follower poses ``(batch, N, 3)``: shape, finite, bodies apart (leader included)."""
        follower_pose = np.asarray(follower_pose, dtype=float)
        n = self.n_followers
        if follower_pose.ndim == 2:
            follower_pose = follower_pose[None]
        if follower_pose.shape[1:] != (n, 3):
            raise ValueError(f"initial poses must have shape (batch, {n}, 3) or ({n}, 3), got {follower_pose.shape}")
        if not np.all(np.isfinite(follower_pose)):
            raise ValueError("initial poses must be finite")
        pos = np.concatenate((np.broadcast_to(self.leader.pose[0, :2], (len(follower_pose), 1, 2)),
                              follower_pose[..., :2]), axis=1)
        dist = pairwise_distances(pos)
        limit = 2.0 * self.config.body_radius_m
        if np.any(dist <= limit):
            b, i, j = np.unravel_index(np.argmin(dist), dist.shape)
            who = lambda m: "the leader" if m == 0 else f"follower {m - 1}"  # noqa: E731
            raise ValueError(
                f"initial poses overlap: {who(min(i, j))} and {who(max(i, j))} are {dist[b, i, j]:.3g} m apart; "
                f"bodies need more than 2 * body_radius_m = {limit:.3g} m"
            )
        return follower_pose


class Fleet:
    """Batched fleet state and the geometry every consumer reads, kept current on every change.

    State, ``(batch, robots, ...)``: ``pose (B, R, 3)``, last applied
    ``command (B, R, 2)``, ``step_count (B,)``, ``slot_of (B, N)``.

    Derived, refreshed by :meth:`reset` and :meth:`step` (treat as read-only):

    * ``heading_cos``, ``heading_sin`` ``(B, R)``: of every robot's heading, and
      contiguous copies of the followers' part, ``follower_cos``, ``follower_sin``
      ``(B, N)`` (numpy broadcasts a strided operand several times slower);
    * ``slot_x_m``, ``slot_y_m`` ``(B, N)``: the offset of the slot each follower
      holds, in the leader's frame;
    * ``rel_x_m``, ``rel_y_m``, ``dist_m`` ``(R, B, N)``: robot ``i`` relative to
      follower ``j`` (robot ``j + 1``) in the world frame, ``x_i - x_{j+1}``, and the
      distance, ``inf`` for the follower itself. This is robot-major so that
      reductions over the other robot are whole-batch row operations.
    """

    def __init__(self, scenario: Scenario, batch_size: int) -> None:
        if not isinstance(batch_size, (int, np.integer)) or isinstance(batch_size, bool) or batch_size < 1:
            raise ValueError(f"batch_size (num_envs) must be an integer >= 1, got {batch_size!r}")
        self.scenario = scenario
        self.batch_size = b = int(batch_size)
        n = scenario.n_followers
        r = n + 1
        self.pose = np.zeros((b, r, 3))
        self.command = np.zeros((b, r, 2))
        self.step_count = np.zeros(b, dtype=np.int64)
        # Counts the episodes each env has started; a policy with per-episode plans
        # (the cascade expert) re-plans where it changed.
        self.episode_id = np.zeros(b, dtype=np.int64)
        self.slot_of = np.broadcast_to(np.arange(n), (b, n)).copy()
        self.slot_x_m = np.broadcast_to(scenario.slots[:, 0], (b, n)).copy()
        self.slot_y_m = np.broadcast_to(scenario.slots[:, 1], (b, n)).copy()
        self.heading_cos, self.heading_sin = np.ones((b, r)), np.zeros((b, r))
        self.follower_cos, self.follower_sin = np.ones((b, n)), np.zeros((b, n))
        self.rel_x_m, self.rel_y_m = np.zeros((r, b, n)), np.zeros((r, b, n))
        self.dist_m = np.full((r, b, n), np.inf)
        self._self_robot, self._self_follower = np.arange(1, r), np.arange(n)
        cfg = scenario.config
        self._limit = np.array([cfg.v_max_m_s, cfg.omega_max_rad_s])

    @property
    def follower_pose(self) -> np.ndarray:
        return self.pose[:, 1:]

    @property
    def leader_pose(self) -> np.ndarray:
        return self.pose[:, 0]

    @property
    def time_s(self) -> np.ndarray:
        return self.step_count * self.scenario.config.dt_s

    def reset(self, follower_pose: np.ndarray, env_mask: np.ndarray | None = None,
              slot_of: np.ndarray | None = None) -> None:
        """Start episodes: leader at its trajectory's start, followers at ``follower_pose``.

        ``follower_pose`` is ``(k, N, 3)`` for the ``k`` envs selected by ``env_mask``
        (indices or a boolean mask; all envs when ``None``). Headings are wrapped to
        ``(-pi, pi]``. Slots are assigned by the config's ``slot_assignment`` unless
        ``slot_of`` ``(k, N)`` is given.
        """
        idx = np.arange(self.batch_size) if env_mask is None else np.asarray(env_mask)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        follower_pose = np.asarray(follower_pose, dtype=float)
        if slot_of is None:
            slot_of = assign_slots(self.scenario, follower_pose, self.scenario.config.slot_assignment)
        self.slot_of[idx] = slot_of
        offset = self.scenario.slots[self.slot_of[idx]]
        self.slot_x_m[idx], self.slot_y_m[idx] = offset[..., 0], offset[..., 1]
        leader_pose, leader_cmd = self.scenario.leader.at(np.zeros((), dtype=int))
        self.pose[idx, 0] = leader_pose
        self.pose[idx, 1:, :2] = follower_pose[..., :2]
        self.pose[idx, 1:, 2] = wrap_angle(follower_pose[..., 2])
        self.command[idx, 0] = leader_cmd
        self.command[idx, 1:] = 0.0
        self.step_count[idx] = 0
        self.episode_id[idx] += 1
        theta = self.pose[idx, :, 2]
        self.heading_cos[idx], self.heading_sin[idx] = np.cos(theta), np.sin(theta)
        self.follower_cos[idx], self.follower_sin[idx] = self.heading_cos[idx, 1:], self.heading_sin[idx, 1:]
        rel_x, rel_y, dist = self._pair_geometry(self.pose[idx])
        self.rel_x_m[:, idx], self.rel_y_m[:, idx], self.dist_m[:, idx] = rel_x, rel_y, dist

    def clip_command(self, follower_command: np.ndarray) -> np.ndarray:
        """Clip each component to the robot limits ``|v| <= v_max``, ``|omega| <= omega_max``."""
        return np.clip(follower_command, -self._limit, self._limit)

    def step(self, follower_command: np.ndarray) -> np.ndarray:
        """Hold ``follower_command`` ``(B, N, 2)`` (clipped to the limits) and the leader's for one ``dt``.

        Returns the clipped follower commands that were applied.
        """
        cmd = self.clip_command(follower_command)
        dt = self.scenario.config.dt_s
        self.command[:, 1:] = cmd
        leader = self.scenario.leader
        leader.ensure(int(self.step_count.max()) + 1)
        self.command[:, 0] = leader.command[self.step_count]
        follower = unicycle_step(self.pose[:, 1:], cmd, dt, self.follower_cos, self.follower_sin)
        self.pose[:, 1:] = follower
        self.step_count += 1
        # The leader comes from its table, integrated once with the same arc step.
        self.pose[:, 0] = leader.pose[self.step_count]
        self.heading_cos[:, 0] = leader.heading_cos[self.step_count]
        self.heading_sin[:, 0] = leader.heading_sin[self.step_count]
        self.follower_cos, self.follower_sin = np.cos(follower[..., 2]), np.sin(follower[..., 2])
        self.heading_cos[:, 1:], self.heading_sin[:, 1:] = self.follower_cos, self.follower_sin
        self._pair_geometry(self.pose, out=(self.rel_x_m, self.rel_y_m, self.dist_m))
        return cmd

    def _pair_geometry(self, pose: np.ndarray, out: tuple[np.ndarray, ...] | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rel_x, rel_y, dist)`` ``(R, k, N)`` of poses ``(k, R, 3)``; see the class docstring.

        With ``out`` the three arrays are written in place: the per-step path reuses
        its buffers, since fresh ones cost as much in page faults as the arithmetic.
        """
        x, y = pose[..., 0], pose[..., 1]
        shape = (x.shape[1], x.shape[0], x.shape[1] - 1)
        rel_x, rel_y, dist = out if out is not None else (np.empty(shape), np.empty(shape), np.empty(shape))
        np.subtract(x.T[:, :, None], x[None, :, 1:], out=rel_x)
        np.subtract(y.T[:, :, None], y[None, :, 1:], out=rel_y)
        np.multiply(rel_x, rel_x, out=dist)
        dist += rel_y * rel_y
        np.sqrt(dist, out=dist)
        dist[self._self_robot, :, self._self_follower] = np.inf
        return rel_x, rel_y, dist
