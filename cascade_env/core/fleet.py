"""The batched simulation core: one array layout for one fleet or thousands.

State arrays are shaped ``(batch, robots, ...)`` with robot 0 the leader and
robots ``1..N`` the followers. The single envs, the vector env and the
vectorized experts all read and write these same arrays, so there is one copy
of the physics.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from ._numpy import clip
from .config import LENGTH_MAX_M, CascadeFormationConfig
from .formations import Platoons, decompose_platoons
from .geometry import pairwise_distances
from .kinematics import compose, unicycle_arc, wrap_angle
from .slot_reference import SlotReference, vr_offsets
from .trajectories import LeaderPaths, LeaderPlan, make_trajectory

__all__ = ["Scenario", "Fleet", "assign_slots", "front_by_index", "platoon_priority"]


def assign_slots(scenario: Scenario, follower_pose: np.ndarray, rule: str,
                 variant: np.ndarray | None = None) -> np.ndarray:
    """Slot held by each follower, ``(B, N)`` ints, for initial poses ``(B, N, 3)``.

    ``rule`` is one of :data:`~cascade_env.core.config.SLOT_ASSIGNMENTS`.
    ``"index"``: follower j holds slot j. ``"least_squares"``: the assignment of
    least total squared distance from the initial positions to the slots at
    ``t = 0`` (``scipy.optimize.linear_sum_assignment``). ``"optimal"``: that
    assignment, then within each platoon the followers are re-ordered so that
    the lower index goes with the front (:func:`front_by_index`). ``variant``
    ``(B,)``: each fleet's variant (formation and path; all 0 when ``None``).
    """
    b, n = follower_pose.shape[:2]
    if rule == "index":
        return np.broadcast_to(np.arange(n), (b, n)).copy()
    variant = np.zeros(b, dtype=np.int64) if variant is None else np.asarray(variant, dtype=np.int64)
    slot_xy = scenario.start_slot_xy[variant]  # (B, N, 2)
    diff = follower_pose[:, :, None, :2] - slot_xy[:, None]
    cost = diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]
    perms = scenario.slot_permutations
    if perms is not None:
        # Every assignment at once for small fleets: the same optimum as
        # linear_sum_assignment, whole-batch (ties, of measure zero, may differ).
        total = cost[:, np.arange(n), perms].sum(axis=-1)  # (B, n!)
        slot_of = perms[np.argmin(total, axis=1)]
    else:
        from scipy.optimize import linear_sum_assignment

        slot_of = np.empty((b, n), dtype=np.int64)
        for e in range(b):  # past 5 followers the (B, n!, n) costs outgrow the per-env solver
            _, cols = linear_sum_assignment(cost[e])
            slot_of[e] = cols
    if rule == "least_squares":
        return slot_of
    return front_by_index(scenario, slot_of, variant)


def front_by_index(scenario: Scenario, slot_of: np.ndarray, variant: np.ndarray) -> np.ndarray:
    """``slot_of`` ``(B, N)`` with each platoon's followers re-ordered: the lower index in front.

    Each platoon keeps its members; the lowest index among them takes its front slot,
    the next the slot behind, and so on. ``variant`` ``(B,)``: each fleet's variant.
    """
    slot_of = np.array(slot_of, dtype=np.int64)
    formation = scenario.variant_formation[variant]
    for f, platoons in enumerate(scenario.formation_platoons):  # a few formations, at reset
        mine = formation == f
        if not mine.any():
            continue
        part = slot_of[mine]
        for head, members in scenario.platoon_members[f]:
            holds = platoons.head[part] == head  # (k, N): followers in this platoon
            # Followers in the platoon, in index order, take its slots front to back.
            ranks = np.cumsum(holds, axis=1) - 1
            part = np.where(holds, members[clip(ranks, 0, len(members) - 1)], part)
        slot_of[mine] = part
    return slot_of


def platoon_priority(scenario: Scenario, slot_of: np.ndarray, variant: np.ndarray) -> np.ndarray:
    """Each follower's priority rank ``(B, N)``, 0 first: the front of a platoon goes first.

    The follower that holds the slot :func:`front_by_index` would give to follower k
    gets rank k: each platoon's members share out their own indices, the lowest to the
    front. Under ``"optimal"`` that is the index itself. So a robot never waits behind
    one of its own platoon that gives way to it (the cascade expert's avoidance and
    yielding rank robots by it).
    """
    b, n = slot_of.shape
    ordered = front_by_index(scenario, slot_of, variant)  # ordered[e, k]: the slot rank k holds
    holder = np.argsort(slot_of, axis=1)  # holder[e, s]: the follower holding slot s
    rank = np.empty((b, n), dtype=np.int64)
    np.put_along_axis(rank, np.take_along_axis(holder, ordered, axis=1), np.arange(n)[None].repeat(b, 0), axis=1)
    return rank


class Scenario:
    """What every episode of a config shares: slots, platoons, the leader's motion and the slots' references.

    A config with ``formation_variants`` or ``path_variants`` has several *variants*
    (formation ``v // P``, path ``v % P``; see the config), each fleet of a batch one
    of them (:attr:`Fleet.variant`). Per-slot tables have one row per slot of every
    variant, row ``variant * N + slot`` (a fleet's :attr:`Fleet.slot_key`); with one
    variant that is the slot.

    Attributes:
        slots: ``(N, 2)`` the config's own formation's slots (variant 0's).
        leader: the config's own path's :class:`~cascade_env.core.trajectories.LeaderPlan`.
        paths: every path's plan as one set of tables (:class:`~cascade_env.core.trajectories.LeaderPaths`).
        variant_formation, variant_path: ``(V,)`` each variant's formation and path index.
        slot_table: ``(V N, 2)`` every variant's slot offsets, by slot key.
        formation_platoons: each formation's :class:`~cascade_env.core.formations.Platoons`
            (``platoons``: the config's own formation's).
        slot_parent: ``(V N,)`` each slot's platoon predecessor slot (``-1`` for a head), by slot key.
        start_slot_xy: ``(V, N, 2)`` every variant's slot positions at ``t = 0``.
        slot_reference: each slot's reference robot by step
            (:class:`~cascade_env.core.slot_reference.SlotReference`), by slot key.
        anchor_offset: ``(V N, 2)`` each slot's offset from its platoon predecessor's slot
            (from the leader, ``(0, 0)``, for a platoon head), in the leader's frame.
        leader_vr_offset, platoon_vr_offset: ``(V N, 2)`` the VR offsets ``(l, r)`` with which
            each slot's reference is tracked from the leader, or from its platoon anchor
            (:func:`~cascade_env.core.slot_reference.vr_offsets`).
    """

    def __init__(self, config: CascadeFormationConfig) -> None:
        self.config = config
        n = config.n_followers
        self.slots = config.slots
        self.n_variants = v_count = config.n_variants
        n_paths = len(config.paths)
        self.variant_formation = np.arange(v_count) // n_paths
        self.variant_path = np.arange(v_count) % n_paths
        self.formation_platoons: tuple[Platoons, ...] = tuple(decompose_platoons(s) for s in config.formation_slots)
        self.platoons: Platoons = self.formation_platoons[0]
        # (head slot, its slots front to back) of each platoon of two or more, per formation:
        # what the optimal assignment re-orders at every reset.
        self.platoon_members = [[(int(h), p.members(h)) for h in p.heads if len(p.members(h)) >= 2]
                                for p in self.formation_platoons]
        self.paths = LeaderPaths(tuple(LeaderPlan(make_trajectory(name, config.leader_speed_m_s, mirrored, scale),
                                                  config.dt_s, config.max_steps)
                                       for name, mirrored, scale in config.paths))
        self.leader = self.paths.plans[0]
        variant_slots = config.formation_slots[self.variant_formation]  # (V, N, 2)
        self.slot_table = variant_slots.reshape(-1, 2)
        self.start_slot_xy = compose(self.paths.start_pose[self.variant_path][:, None], variant_slots)  # t = 0
        row_path = np.repeat(self.variant_path, n)
        self.slot_reference = SlotReference(self.paths, self.slot_table, row_path)
        parent = np.stack([self.formation_platoons[f].parent for f in self.variant_formation])  # (V, N)
        parent_slots = np.take_along_axis(variant_slots, np.maximum(parent, 0)[..., None], axis=1)
        self.slot_parent = parent.reshape(-1)
        self.anchor_offset = (variant_slots - np.where(parent[..., None] < 0, 0.0, parent_slots)).reshape(-1, 2)
        self.leader_vr_offset = np.empty((v_count * n, 2))
        self.platoon_vr_offset = np.empty((v_count * n, 2))
        for p, plan in enumerate(self.paths.plans):  # per path: its commands over the episode
            command = plan.command[: config.max_steps + 1]
            rows = np.flatnonzero(row_path == p)
            slots = self.slot_table[rows]
            self.leader_vr_offset[rows] = vr_offsets(slots, slots, command[:, 0], command[:, 1], config.dt_s)
            self.platoon_vr_offset[rows] = vr_offsets(slots, self.anchor_offset[rows], command[:, 0], command[:, 1],
                                                      config.dt_s)
        self._earlier = np.tril(np.ones((n + 1, n + 1), dtype=bool), k=-1)
        self._spawn_lo = np.array([config.spawn_x_range_m[0], config.spawn_y_range_m[0]])
        self._spawn_hi = np.array([config.spawn_x_range_m[1], config.spawn_y_range_m[1]])
        # Every slot assignment, for the whole-batch optimal assignment (n! rows; None past 5).
        self.slot_permutations = (np.array(list(itertools.permutations(range(n))), dtype=np.int64)
                                  if n <= 5 else None)

    @property
    def n_followers(self) -> int:
        return self.config.n_followers

    def slot_positions(self, leader_pose: np.ndarray, slot_of: np.ndarray | None = None,
                       variant: np.ndarray | int | None = None) -> np.ndarray:
        """World positions ``(..., N, 2)`` of the slots, for leader poses ``(..., 3)``.

        With ``slot_of`` ``(..., N)`` (the slot each follower holds), entry ``j`` is follower ``j``'s slot.
        ``variant`` (an int, or ``(...)`` broadcast with the leader poses; 0 when ``None``): whose slots.
        """
        n = self.n_followers
        base = 0 if variant is None else np.asarray(variant, dtype=np.int64)[..., None] * n
        offsets = self.slot_table[base + (np.arange(n) if slot_of is None else slot_of)]
        return compose(leader_pose[..., None, :], offsets)

    def sample_initial_poses(self, rng: np.random.Generator | Sequence[np.random.Generator],
                             batch_size: int | None = None, variant: np.ndarray | None = None,
                             spawn_area_fraction: np.ndarray | float | None = None) -> np.ndarray:
        """Follower poses ``(batch, N, 3)`` drawn from the config's initial distribution.

        Positions are uniform in the spawn rectangle of the leader's initial frame,
        no two robots (leader included) closer than ``min_spawn_separation_m``;
        headings are uniform. Robots that conflict with a lower-indexed one are
        redrawn together until none does.

        ``rng`` is one generator, drawing ``batch_size`` fleets, or a sequence of
        generators, one fleet each (``batch_size`` is then their number): fleet
        ``i`` is then what ``sample_initial_poses(rng[i], 1)`` draws, so envs with
        their own generators reset together, the rejection checks whole-batch.
        ``variant`` ``(batch,)``: each fleet's variant, whose path's start frame the
        spawn rectangle is in (0 when ``None``). ``spawn_area_fraction`` (a number or
        ``(batch,)``; ``None``: 1): each fleet's rectangle shrunk about its centre to that
        fraction of its area, the same separation kept, for starts more crowded than the
        config's (:class:`training.episode_starts.CrowdedStarts`); each fraction in
        ``(0, 1]`` and no smaller than the config's spawn-area rule allows
        (:meth:`least_spawn_area_fraction`), else ``ValueError`` naming it.
        """
        cfg = self.config
        n = cfg.n_followers
        lo, hi, earlier = self._spawn_lo, self._spawn_hi, self._earlier
        sep = cfg.min_spawn_separation_m
        each = not isinstance(rng, np.random.Generator)
        if batch_size is not None and (not isinstance(batch_size, (int, np.integer))
                                       or isinstance(batch_size, (bool, np.bool_)) or batch_size < 0):
            raise ValueError(f"batch_size must be None or an integer >= 0, got {batch_size!r}")
        if each:
            # A seed is not a generator: np.random.default_rng(seed) makes one.
            try:
                rngs = list(rng)
            except TypeError:
                rngs = None
            if rngs is None or not all(isinstance(g, np.random.Generator) for g in rngs):
                raise TypeError(f"rng must be a numpy Generator or a sequence of them (np.random.default_rng), "
                                f"got {type(rng).__name__}")
            if batch_size is not None and batch_size != len(rngs):
                raise ValueError(f"batch_size: {batch_size} given with {len(rngs)} generators")
            batch_size = len(rngs)
        elif batch_size is None:
            raise ValueError("batch_size is required with one generator")
        batch_size = int(batch_size)
        lo, hi = self._spawn_bounds(1.0 if spawn_area_fraction is None else spawn_area_fraction, batch_size)
        pts = np.zeros((batch_size, n + 1, 2))  # index 0: the leader at the origin
        if each:
            for i, g in enumerate(rngs):  # one call per fleet: each env's stream is its own
                pts[i, 1:] = g.uniform(lo[i], hi[i], size=(n, 2))
        else:
            pts[:, 1:] = rng.uniform(lo, hi, size=(batch_size, n, 2))
        for _ in range(10_000):
            dist = pairwise_distances(pts)
            bad = ((dist < sep) & earlier).any(axis=-1)
            if not bad.any():
                break
            if each:
                for i in np.flatnonzero(bad.any(axis=1)):
                    pts[i, bad[i]] = rngs[i].uniform(lo[i], hi[i], size=(int(bad[i].sum()), 2))
            else:
                rows = np.nonzero(bad)[0]
                pts[bad] = rng.uniform(lo[rows, 0], hi[rows, 0], size=(len(rows), 2))
        else:  # pragma: no cover - the config's area check prevents this
            raise RuntimeError("could not draw a non-overlapping initial distribution")
        if each:
            heading = np.stack([g.uniform(-np.pi, np.pi, size=n) for g in rngs])
        else:
            heading = rng.uniform(-np.pi, np.pi, size=(batch_size, n))
        local = np.concatenate((pts[:, 1:], heading[..., None]), axis=-1)
        return self.to_world(local, variant)

    def least_spawn_area_fraction(self) -> float:
        """The smallest ``spawn_area_fraction`` the config's spawn-area rule allows its team (in ``(0, 1]``).

        The rule the config checks its own rectangle by (``min_spawn_area_m2``), so that drawing ends.
        """
        return min(self.config.min_spawn_area_m2 / float(np.prod(self._spawn_hi - self._spawn_lo)), 1.0)

    def _spawn_bounds(self, fraction: np.ndarray | float, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
        """Each fleet's spawn rectangle ``(lo, hi)``, ``(batch, 1, 2)``, shrunk about its centre to ``fraction``."""
        try:
            values = np.broadcast_to(np.asarray(fraction, dtype=float), (batch_size,))
        except (TypeError, ValueError):
            raise ValueError(f"spawn_area_fraction must be a number or one per fleet ({batch_size}), "
                             f"got {fraction!r}") from None
        least = self.least_spawn_area_fraction()
        if not np.all(np.isfinite(values) & (values >= least) & (values <= 1.0)):
            raise ValueError(f"spawn_area_fraction must be in [{least:.3g}, 1] for n_followers="
                             f"{self.config.n_followers} (the config's spawn-area rule), got {fraction!r}")
        centre, half = 0.5 * (self._spawn_lo + self._spawn_hi), 0.5 * (self._spawn_hi - self._spawn_lo)
        half = half * np.sqrt(values)[:, None, None]
        return centre - half, centre + half

    def to_world(self, local_pose: np.ndarray, variant: np.ndarray | int | None = None) -> np.ndarray:
        """Poses ``(..., 3)`` given in the leader's initial frame, in the world frame.

        ``variant``: whose path's start (an int, or ``(k,)`` for poses ``(k, N, 3)``; 0 when ``None``).
        """
        if variant is None:
            start = self.leader.pose[0]
        else:
            start = self.paths.start_pose[self.variant_path[np.asarray(variant, dtype=np.int64)]]
            start = start.reshape(start.shape[:1] + (1,) * (local_pose.ndim - 2) + (3,)) if start.ndim == 2 else start
        out = np.empty_like(local_pose, dtype=float)
        out[..., :2] = compose(np.broadcast_to(start, local_pose.shape), local_pose[..., :2])
        out[..., 2] = wrap_angle(local_pose[..., 2] + np.broadcast_to(start, local_pose.shape)[..., 2])
        return out

    def check_initial_poses(self, follower_pose: np.ndarray) -> np.ndarray:
        """Validate follower poses ``(batch, N, 3)`` or ``(N, 3)``: real numbers, finite, within bounds, bodies apart.

        Positions must lie within ``LENGTH_MAX_M`` (1e6 m) of the origin in each
        coordinate, as the config's spawn area and slots do: farther, the P.O.P plan's
        times and the geometry's squares leave floating point. Headings may be any
        finite angle (they are wrapped). Returns the poses as a float64 ``(batch, N, 3)``
        array; refusals are ``ValueError`` naming ``initial_poses``.
        """
        n = self.n_followers
        try:
            poses = np.asarray(follower_pose)
        except (ValueError, TypeError):  # ragged nesting
            poses = None
        if poses is None or poses.dtype.kind not in "iuf":
            raise ValueError(f"initial_poses: initial poses must be an array of real numbers of shape (batch, {n}, 3) "
                             f"or ({n}, 3), got {type(follower_pose).__name__}"
                             + ("" if poses is None else f" of {poses.dtype}"))
        follower_pose = poses.astype(float, copy=False)
        if follower_pose.ndim == 2:
            follower_pose = follower_pose[None]
        if follower_pose.shape[1:] != (n, 3) or follower_pose.ndim != 3:
            raise ValueError(f"initial_poses: initial poses must have shape (batch, {n}, 3) or ({n}, 3), "
                             f"got {poses.shape}")
        if not np.all(np.isfinite(follower_pose)):
            raise ValueError("initial_poses: initial poses must be finite")
        if follower_pose.size and np.abs(follower_pose[..., :2]).max() > LENGTH_MAX_M:
            raise ValueError(f"initial_poses: initial positions must be within [-{LENGTH_MAX_M:g}, {LENGTH_MAX_M:g}] m "
                             f"in x and y, got {np.abs(follower_pose[..., :2]).max():.3g} m")
        pos = np.concatenate((np.broadcast_to(self.leader.pose[0, :2], (len(follower_pose), 1, 2)),
                              follower_pose[..., :2]), axis=1)
        dist = pairwise_distances(pos)
        limit = 2.0 * self.config.body_radius_m
        if np.any(dist <= limit):
            b, i, j = np.unravel_index(np.argmin(dist), dist.shape)
            who = lambda m: "the leader" if m == 0 else f"follower {m - 1}"  # noqa: E731
            raise ValueError(
                f"initial_poses: initial poses overlap: {who(min(i, j))} and {who(max(i, j))} are "
                f"{dist[b, i, j]:.3g} m apart; bodies need more than 2 * body_radius_m = {limit:.3g} m"
            )
        return follower_pose


#: In float32, each env's followers' heading cosines and sines are taken again from the
#: headings every this many of its steps (a power of two); see Fleet.step.
RESYNC_HEADING_STEPS = 64


class Fleet:
    """Batched fleet state, stored robot-major and batch-minor, with the geometry every consumer reads.

    The arrays are kept as ``(..., robots, batch)``: with the batch innermost every
    numpy loop runs over the B envs, whatever N is, where ``(batch, robots)``
    arrays leave numpy inner loops of N (or R) elements whenever a leader's value
    is broadcast to the followers. The familiar ``(batch, robots, ...)`` arrays
    are views of the same memory:

    * ``pose (B, R, 3)`` of ``pose_rb (3, R, B)`` (x_m, y_m, theta_rad rows);
      ``command (B, R, 2)`` of ``command_rb (2, R, B)``: the last applied
      ``(v_m_s, omega_rad_s)``; robot 0 is the leader;
    * ``step_count (B,)``, ``episode_id (B,)``, ``slot_of (B, N)``;
    * ``variant (B,)``: each env's variant this episode (formation and path; 0 for a config
      without variants), ``path_of (B,)`` its path, and ``slot_key (B, N)`` = ``variant N +
      slot_of``, each follower's row of the scenario's per-slot tables.

    Floating-point arrays are of the config's ``dtype`` (:attr:`dtype`).

    Derived, refreshed by :meth:`reset` and :meth:`step` in place (read-only for others):

    * ``cos_rb``, ``sin_rb`` ``(R, B)``: of every robot's heading;
    * ``slot_x_nb``, ``slot_y_nb`` ``(N, B)``: the held slot's offset in the leader's frame;
    * ``pred_robot``, ``pred_offset``, ``is_head`` ``(B, N)``, ``(B, N, 2)``, ``(B, N)``: each
      follower's predecessor in its platoon (robot index, 0 for a sub-leader, whose
      predecessor is the leader), the slot offset to it in its frame (a sub-leader's
      own slot), and whether it heads its platoon;
    * ``priority`` ``(B, R)``: each robot's priority rank, the leader's 0, lower first
      (:func:`platoon_priority`: the front of a platoon before its back; the index itself
      under the ``"optimal"`` and ``"index"`` assignments of the default formations);
    * ``rel_x_rnb``, ``rel_y_rnb``, ``dist_rnb`` ``(R, N, B)``: robot ``i`` relative
      to follower ``j`` (robot ``j + 1``) in env ``b``, ``x_i - x_{j+1}`` in the world
      frame, and the distance, ``inf`` for the follower itself.
    """

    def __init__(self, scenario: Scenario, batch_size: int) -> None:
        if not isinstance(batch_size, (int, np.integer)) or isinstance(batch_size, bool) or batch_size < 1:
            raise ValueError(f"batch_size (num_envs) must be an integer >= 1, got {batch_size!r}")
        self.scenario = scenario
        self.batch_size = b = int(batch_size)
        self.dtype = f = scenario.config.float_dtype
        n = scenario.n_followers
        r = n + 1
        self.pose_rb = np.zeros((3, r, b), dtype=f)
        self.command_rb = np.zeros((2, r, b), dtype=f)
        self.pose = self.pose_rb.transpose(2, 1, 0)
        self.command = self.command_rb.transpose(2, 1, 0)
        self.step_count = np.zeros(b, dtype=np.int64)
        # Counts the episodes each env has started; a policy with per-episode plans
        # (the cascade expert) re-plans where it changed.
        self.episode_id = np.zeros(b, dtype=np.int64)
        self.slot_of = np.broadcast_to(np.arange(n), (b, n)).copy()
        # Each env's variant (formation and path, Scenario) this episode, its path, and each
        # follower's row in the scenario's per-slot tables (variant * N + slot).
        self.variant = np.zeros(b, dtype=np.int64)
        self.path_of = np.zeros(b, dtype=np.int64)
        self.slot_key = self.slot_of.copy()
        self.slot_x_nb = np.repeat(scenario.slots[:, :1].astype(f), b, axis=1)
        self.slot_y_nb = np.repeat(scenario.slots[:, 1:].astype(f), b, axis=1)
        self.pred_robot = np.zeros((b, n), dtype=np.int64)
        self.pred_offset = np.zeros((b, n, 2), dtype=f)
        self.is_head = np.ones((b, n), dtype=bool)
        self.priority = np.broadcast_to(np.arange(r), (b, r)).copy()
        self.cos_rb, self.sin_rb = np.ones((r, b), dtype=f), np.zeros((r, b), dtype=f)
        self.rel_x_rnb, self.rel_y_rnb = np.zeros((r, n, b), dtype=f), np.zeros((r, n, b), dtype=f)
        self.dist_rnb = np.full((r, n, b), np.inf, dtype=f)
        self._work = np.empty((r, n, b), dtype=f)
        self._self_robot, self._self_follower = np.arange(1, r), np.arange(n)

    def __getstate__(self) -> dict:
        # A copy of a view is an array of its own: ``pose`` and ``command`` are made views again.
        state = self.__dict__.copy()
        del state["pose"], state["command"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.pose = self.pose_rb.transpose(2, 1, 0)
        self.command = self.command_rb.transpose(2, 1, 0)

    @property
    def follower_pose(self) -> np.ndarray:
        """``(B, N, 3)`` view."""
        return self.pose[:, 1:]

    @property
    def leader_pose(self) -> np.ndarray:
        """``(B, 3)`` view."""
        return self.pose[:, 0]

    @property
    def time_s(self) -> np.ndarray:
        return self.step_count * self.scenario.config.dt_s

    def reset(self, follower_pose: np.ndarray, env_mask: np.ndarray | None = None,
              slot_of: np.ndarray | None = None, variant: np.ndarray | None = None) -> None:
        """Start episodes: leader at its trajectory's start, followers at ``follower_pose``.

        ``follower_pose`` is ``(k, N, 3)`` for the ``k`` envs selected by ``env_mask``
        (indices or a boolean mask; all envs when ``None``). Headings are wrapped to
        ``(-pi, pi]``. Slots are assigned by the config's ``slot_assignment`` unless
        ``slot_of`` ``(k, N)`` is given. ``variant`` ``(k,)``: each env's variant this
        episode (0 when ``None``).
        """
        scenario = self.scenario
        idx = np.arange(self.batch_size) if env_mask is None else np.asarray(env_mask)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        n = scenario.n_followers
        if variant is None:
            variant = np.zeros(len(idx), dtype=np.int64)
        else:
            given = np.asarray(variant)
            if given.shape != (len(idx),) or given.dtype.kind not in "iu" \
                    or not np.all((given >= 0) & (given < scenario.n_variants)):
                raise ValueError(f"variant: expected {len(idx)} integer(s) in [0, {scenario.n_variants - 1}] (the "
                                 f"config's formation-and-path variants), got {variant!r}")
            variant = given.astype(np.int64)
        follower_pose = np.asarray(follower_pose, dtype=float)
        if slot_of is None:
            slot_of = assign_slots(scenario, follower_pose, scenario.config.slot_assignment, variant)
        self.slot_of[idx] = slot_of
        self.variant[idx] = variant
        path = scenario.variant_path[variant]
        self.path_of[idx] = path
        held = self.slot_of[idx]
        key = variant[:, None] * n + held
        self.slot_key[idx] = key
        table = scenario.slot_table
        offset = table[key]  # (k, N, 2)
        self.slot_x_nb[:, idx], self.slot_y_nb[:, idx] = offset[..., 0].T, offset[..., 1].T
        parent = scenario.slot_parent[key]
        head = parent < 0
        follower_of_slot = np.argsort(held, axis=1)
        self.pred_robot[idx] = np.where(head, 0, np.take_along_axis(follower_of_slot, np.maximum(parent, 0), 1) + 1)
        parent_offset = table[variant[:, None] * n + np.maximum(parent, 0)]
        self.pred_offset[idx] = offset - np.where(head[..., None], 0.0, parent_offset)
        self.is_head[idx] = head
        self.priority[idx, 1:] = platoon_priority(scenario, held, variant) + 1
        leader_pose, leader_cmd = scenario.paths.at(path, np.zeros(len(idx), dtype=int))
        x, y, theta = self.pose_rb
        x[0, idx], y[0, idx], theta[0, idx] = leader_pose.T
        x[1:, idx], y[1:, idx] = follower_pose[..., 0].T, follower_pose[..., 1].T
        theta[1:, idx] = wrap_angle(follower_pose[..., 2]).T
        v, omega = self.command_rb
        v[0, idx], omega[0, idx] = leader_cmd.T
        v[1:, idx], omega[1:, idx] = 0.0, 0.0
        self.step_count[idx] = 0
        self.episode_id[idx] += 1
        self.cos_rb[:, idx], self.sin_rb[:, idx] = np.cos(theta[:, idx]), np.sin(theta[:, idx])
        rel_x, rel_y, dist = self._pair_geometry(x[:, idx], y[:, idx])
        self.rel_x_rnb[..., idx], self.rel_y_rnb[..., idx], self.dist_rnb[..., idx] = rel_x, rel_y, dist

    def step(self, follower_command: np.ndarray) -> np.ndarray:
        """Hold ``follower_command`` ``(B, N, 2)`` (clipped to the limits) and the leader's for one ``dt``.

        Each component is clipped to ``|v| <= v_max``, ``|omega| <= omega_max``.
        Returns the applied follower commands, a ``(B, N, 2)`` view of ``command``.
        """
        cfg = self.scenario.config
        leader = self.scenario.paths
        leader.ensure(int(self.step_count.max()) + 1)
        command, pose = self.command_rb, self.pose_rb
        v, omega = command[0, 1:], command[1, 1:]
        clip(follower_command[..., 0].T, -cfg.v_max_m_s, cfg.v_max_m_s, out=v)
        clip(follower_command[..., 1].T, -cfg.omega_max_rad_s, cfg.omega_max_rad_s, out=omega)
        # The leader's rows of B, each one 1-D take from its table (mode="clip": the steps
        # are in the table, ensured above, and "raise" would buffer the output).
        pose_rows, command_rows, cos_rows, sin_rows = leader.rows(self.dtype)
        at = leader.flat_index(self.path_of, self.step_count)
        for table, row in ((command_rows[0], command[0, 0]), (command_rows[1], command[1, 0])):
            table.take(at, out=row, mode="clip")
        # The headings' cosines and sines are carried by rotation (see unicycle_arc):
        # trigonometry of whole angles would cost more than the rest of the step.
        x, y, theta, cos, sin = unicycle_arc(pose[0, 1:], pose[1, 1:], pose[2, 1:], v, omega, cfg.dt_s,
                                             self.cos_rb[1:], self.sin_rb[1:])
        pose[0, 1:], pose[1, 1:], pose[2, 1:] = x, y, theta
        self.cos_rb[1:], self.sin_rb[1:] = cos, sin
        self.step_count += 1
        at = leader.flat_index(self.path_of, self.step_count)
        if self.dtype == np.float32:
            # In float32 the rotations' rounding walks the carried cosine and sine off the
            # unit circle (and off the heading) over long episodes, so every
            # RESYNC_HEADING_STEPS steps of an env's own count they are taken again from its
            # headings. In float64 the walk stays far below what anything reads: the carried
            # values are left alone, and float64 results are those of the carrying alone.
            due = np.flatnonzero((self.step_count & (RESYNC_HEADING_STEPS - 1)) == 0)
            if len(due):
                theta = pose[2, 1:][:, due]
                self.cos_rb[1:, due], self.sin_rb[1:, due] = np.cos(theta), np.sin(theta)
        # The leader comes from its table, integrated once with the same arc step.
        for table, row in ((pose_rows[0], pose[0, 0]), (pose_rows[1], pose[1, 0]), (pose_rows[2], pose[2, 0]),
                           (cos_rows, self.cos_rb[0]), (sin_rows, self.sin_rb[0])):
            table.take(at, out=row, mode="clip")
        self._pair_geometry(pose[0], pose[1], out=(self.rel_x_rnb, self.rel_y_rnb, self.dist_rnb))
        return self.command[:, 1:]

    def _pair_geometry(self, x_rb: np.ndarray, y_rb: np.ndarray, out: tuple[np.ndarray, ...] | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rel_x, rel_y, dist)`` ``(R, N, k)`` of positions ``(R, k)``; see the class docstring.

        With ``out`` the three arrays are written in place: the per-step path reuses
        its buffers, since fresh ones cost as much in page faults as the arithmetic.
        """
        r, k = x_rb.shape
        shape = (r, r - 1, k)
        fresh = out is None
        rel_x, rel_y, dist = tuple(np.empty(shape, dtype=self.dtype) for _ in range(3)) if fresh else out
        np.subtract(x_rb[:, None, :], x_rb[None, 1:, :], out=rel_x)
        np.subtract(y_rb[:, None, :], y_rb[None, 1:, :], out=rel_y)
        np.multiply(rel_x, rel_x, out=dist)
        dist += np.multiply(rel_y, rel_y, out=None if fresh else self._work)
        np.sqrt(dist, out=dist)
        dist[self._self_robot, self._self_follower] = np.inf
        return rel_x, rel_y, dist
