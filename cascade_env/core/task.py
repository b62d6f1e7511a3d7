"""The formation task on the batched core: observations, rewards, episode ends.

:class:`FormationTask` is the one implementation behind every env of this
project: the PettingZoo parallel env and the Gymnasium env are views of a batch
of one, the vector envs views of a batch of many. Actions are normalized,
``a in [-1, 1]^2`` per follower, scaled to ``(v, omega) = a * (v_max, omega_max)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._numpy import clip
from .config import CascadeFormationConfig
from .fleet import Fleet, Scenario
from .kinematics import heading_difference, into_frame, wrap_angle
from .planning import PopPlan

__all__ = ["FormationTask", "OBS_CLIP", "NEIGHBOUR_FEATURES", "PLAN_FEATURES", "PLAN_ERROR_FEATURES",
           "plan_features", "SLOT_MOTION_FEATURES",
           "ROBOT_STATE_FEATURES", "observation_layout", "state_layout"]

OBS_CLIP = 10.0
NEIGHBOUR_FEATURES = ("present", "dx", "dy", "sin_dtheta", "cos_dtheta", "vx", "vy", "omega", "contact",
                      "gap_ahead")
_NEIGHBOUR_FEATURE = {name: i for i, name in enumerate(NEIGHBOUR_FEATURES)}
SLOT_MOTION_FEATURES = ("slot_v", "slot_omega")
#: Each robot's entries of the global state (:meth:`FormationTask.state`), the leader first.
ROBOT_STATE_FEATURES = ("x", "y", "sin_dtheta", "cos_dtheta", "v", "omega")
#: The last two entries of the plan block, by the config's ``plan_error`` (``config.PLAN_ERRORS``
#: says what each holds).
PLAN_ERROR_FEATURES = {"vr": ("vr_x_fine", "vr_y_fine"), "slot": ("slot_error_rel_pred_x_fine",
                                                                  "slot_error_rel_pred_y_fine")}
# The plan block's entries before its error's, the same under every ``plan_error``.
_PLAN_FIRST = ("pop_dx", "pop_dy", "is_sub_leader", "pred_dx", "pred_dy", "pred_sin_dtheta", "pred_cos_dtheta",
               "pred_vx", "pred_vy", "pred_slot_dx", "pred_slot_dy")
#: The plan block (``observe_plan``) under the default ``plan_error``; :func:`plan_features` gives any config's.
PLAN_FEATURES = _PLAN_FIRST + PLAN_ERROR_FEATURES["vr"]


def plan_features(config: CascadeFormationConfig) -> tuple[str, ...]:
    """The names of the plan block of ``config``'s observation (``observe_plan``), in order."""
    return _PLAN_FIRST + PLAN_ERROR_FEATURES[config.plan_error]


def observation_layout(config: CascadeFormationConfig) -> list[str]:
    """Name of every entry of one agent's observation, in order."""
    names = ["slot_x_e", "slot_y_e", "slot_x_fine", "slot_y_fine", "slot_sin_theta_e", "slot_cos_theta_e",
             "leader_v", "leader_omega"]
    if config.observe_last_action:
        names += ["last_action_v", "last_action_omega"]
    # Neighbours past the fleet's N others are padding, always zero (present = 0).
    for k in range(config.n_neighbours):
        names += [f"neighbour{k}_{f}" for f in NEIGHBOUR_FEATURES]
    if config.observe_plan:
        names += list(plan_features(config))
    if config.observe_slot_motion:
        names += list(SLOT_MOTION_FEATURES)
    return names


def state_layout(config: CascadeFormationConfig) -> list[str]:
    """Name of every entry of the global state (:meth:`FormationTask.state`), in order."""
    names = [f"robot{r}_{f}" for r in range(config.n_robots) for f in ROBOT_STATE_FEATURES]
    return names + ["leader_v", "leader_omega", "time_fraction"]


class FormationTask:
    """A batch of ``batch_size`` formation episodes sharing one config.

    Per-follower figures are computed follower-major, ``(N, B)`` (the ``*_nb``
    arrays, batch innermost, like the fleet's); the attributes below are
    ``(B, N)`` views of them, updated in place every step.

    Attributes:
        fleet: the batched state (poses, commands, steps, slot assignment).
        last_action: ``(B, N, 2)`` the normalized actions applied last step.
        collided: ``(B,)`` whether two bodies overlapped in this episode so far.
        formed_since: ``(B,)`` step from which every follower has stayed in formation, -1 if not now.
        pop_xy: ``(B, N, 2)`` the cascade plan's P.O.P spots, planned at each reset
            (:class:`~cascade_env.core.planning.PopPlan`) with ``observe_plan`` (or after
            :meth:`enable_plan`): what the observation shows. :meth:`plan` gives the same
            plan to whoever asks (the expert follows it), without the task keeping it.
        display_mode: ``(B, N)`` modes the renderer colours by, ``-1`` when unknown; set by a
            driving policy through :meth:`show`, read by nothing but the renderer.
        display_pop_xy: ``(B, N, 2)`` the P.O.P spots the renderer draws, NaN when none (:meth:`show`).
        slot_error: ``(B, N, 2)`` slot minus robot in the robot's frame, m.
        slot_heading_error: ``(B, N)`` the slot reference's heading minus the robot's, wrapped, rad
            (the leader's heading on a straight path; see :mod:`~cascade_env.core.slot_reference`).
        pos_err_m, head_err_rad: ``(B, N)`` distance to the slot and ``|slot_heading_error|``.
        min_dist_m: ``(B, N)`` distance from each follower to the nearest other robot (leader included).
        intrusion: ``(B, N)`` summed depth of clearance-circle overlaps, each in ``[0, 1]``.
        clearance_contacts, body_contact: ``(B, N)`` robots within ``2 clearance_radius_m``; body overlap.
        in_formation: ``(B, N)`` within both formation tolerances.
        pop_released: ``(B, N)`` whether the follower has come within ``obs_fine_scale_m`` of its
            slot in this episode so far; with ``pop_observed="until_slot"`` its P.O.P entries read 0
            from then on. Kept under either setting.
    """

    def __init__(self, config: CascadeFormationConfig, batch_size: int = 1) -> None:
        self.config = config
        self.scenario = Scenario(config)
        self.fleet = Fleet(self.scenario, batch_size)
        b, n = self.fleet.batch_size, config.n_followers
        self.batch_size = b
        self.dtype = f = config.float_dtype
        self.last_action = np.zeros((b, n, 2), dtype=f)
        self.collided = np.zeros(b, dtype=bool)
        self.formed_since = np.full(b, -1, dtype=np.int64)
        self.pop_xy = np.zeros((b, n, 2), dtype=f)
        self.display_mode = np.full((b, n), -1, dtype=np.int8)
        self.display_pop_xy = np.full((b, n, 2), np.nan, dtype=f)
        # Each episode's initial follower poses as given (float64): the plan's input, kept
        # so that the plan can be made for whoever asks (plan()) without planning at reset.
        self._start_pose = np.zeros((b, n, 3))
        self._rngs: list[np.random.Generator | None] = [None] * b
        self._limit = np.array([config.v_max_m_s, config.omega_max_rad_s], dtype=f)
        self._pop_plan = PopPlan(self.scenario)
        # The P.O.P plan is made at each reset where the observation reads it (observe_plan,
        # or a client's enable_plan); anyone else asks plan() for it.
        self.plans_pops = bool(config.observe_plan)
        self.obs_dim = len(observation_layout(config))
        self.state_dim = len(state_layout(config))
        self._k = min(config.n_neighbours, n)
        self.slot_error_nb = np.zeros((2, n, b), dtype=f)
        self.slot_heading_error_nb = np.zeros((n, b), dtype=f)
        self.sin_head_nb, self.cos_head_nb = np.zeros((n, b), dtype=f), np.ones((n, b), dtype=f)
        self.pos_err_nb = np.zeros((n, b), dtype=f)
        self.head_err_nb = np.zeros((n, b), dtype=f)
        self.min_dist_nb = np.full((n, b), np.inf, dtype=f)
        self.intrusion_nb = np.zeros((n, b), dtype=f)
        self.clearance_contacts_nb = np.zeros((n, b), dtype=np.int64)
        self.body_contact_nb = np.zeros((n, b), dtype=bool)
        self.in_formation_nb = np.zeros((n, b), dtype=bool)
        self.pop_released_nb = np.zeros((n, b), dtype=bool)
        self._make_views()
        self._neighbour_key_bits = max(int(config.n_robots - 1).bit_length(), 1)
        # Buffers of the per-step path. Fresh arrays of this size cost as much in page
        # faults as the arithmetic on them (glibc returns freed blocks to the system).
        r, k = config.n_robots, self._k
        # The staging rows are padded to 8 floats past a multiple of 16: with B a power
        # of two, the transposing copy's feature-to-feature stride would map every
        # element of an output row to one cache set.
        row = -(-b // 16) * 16 + 8
        self._obs_columns = np.empty((self.obs_dim, n, row), dtype=np.float32)[:, :, :b]
        self._state_rows = np.empty((self.state_dim, b), dtype=np.float32)
        # Rows that never change, written once: each observed neighbour's "present" = 1,
        # the padding past the fleet's N others (the leader and N - 1 followers) 0.
        names = observation_layout(config)
        self._column = {name: i for i, name in enumerate(names)}
        for k_pad in range(config.n_neighbours):
            first = names.index(f"neighbour{k_pad}_present")
            if k_pad < self._k:
                self._obs_columns[first] = 1.0
            else:
                self._obs_columns[first:first + len(NEIGHBOUR_FEATURES)] = 0.0
        # Overlap depth of every pair's clearance circles, 0 apart to 1 at body contact:
        # summed into the reward's intrusion, and each neighbour's "contact" feature.
        self.pair_contact_rnb = np.zeros((r, n, b), dtype=f)
        # The nearest-neighbour keys are float64 bit patterns whatever the dtype: a float32
        # distance widens exactly, and the index bits then move it by a few float64 ulp.
        self._key = np.empty((r, n, b), dtype=np.int64)
        self._key_spare = np.empty((n, b), dtype=np.int64)
        self._robot_id = np.arange(r).reshape(r, 1, 1)
        self._near = np.empty((k, n, b), dtype=np.int64)
        self._pair_index, self._robot_index = np.empty((k, n, b), dtype=np.int64), np.empty((k, n, b), dtype=np.int64)
        self._pair_base, self._robot_base = np.arange(n * b).reshape(n, b), np.arange(b)
        self._neighbour_work = np.empty((9, k, n, b), dtype=f)
        self._ahead = np.empty((k, n, b), dtype=bool)

    #: The ``(B, N)`` views of the follower-major ``(N, B)`` buffers, by the buffer they show.
    _VIEWS = {"slot_heading_error": "slot_heading_error_nb", "pos_err_m": "pos_err_nb", "head_err_rad": "head_err_nb",
              "min_dist_m": "min_dist_nb", "intrusion": "intrusion_nb", "clearance_contacts": "clearance_contacts_nb",
              "body_contact": "body_contact_nb", "in_formation": "in_formation_nb",
              "pop_released": "pop_released_nb"}

    def _make_views(self) -> None:
        self.slot_error = self.slot_error_nb.transpose(2, 1, 0)
        for view, buffer in self._VIEWS.items():
            setattr(self, view, getattr(self, buffer).T)

    def __getstate__(self) -> dict:
        # A pickled or deep-copied view is an array of its own, which the step (writing the
        # buffers) would leave behind: the copy makes them views of its buffers again.
        state = self.__dict__.copy()
        for view in ("slot_error", *self._VIEWS):
            del state[view]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_views()

    # -- episodes -------------------------------------------------------------------
    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None, seeds: Sequence[int | None] | None = None,
              initial_poses: np.ndarray | None = None, variants: Sequence[int] | np.ndarray | None = None) -> None:
        """Start new episodes in ``env_ids`` (all when ``None``).

        ``seeds[i]`` re-seeds env ``env_ids[i]``'s generator (``None`` keeps it going).
        ``initial_poses`` ``(k, N, 3)`` world poses replace the random draw. With variants
        (the config's ``formation_variants``, ``path_variants``) each env draws its
        episode's variant first, from its generator, unless ``variants`` ``(k,)`` gives them.
        """
        ids = np.arange(self.batch_size) if env_ids is None else np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if len(ids) == 0:
            return
        n_variants = self.scenario.n_variants
        if variants is not None:
            variants = self._check_variants(variants, len(ids))
        if initial_poses is None or (variants is None and n_variants > 1):
            for i, e in enumerate(ids):  # per env: each has its own seeded generator
                seed = None if seeds is None else seeds[i]
                if seed is not None or self._rngs[e] is None:
                    self._rngs[e] = np.random.default_rng(seed)
        if variants is None:
            variants = (np.array([self._rngs[e].integers(n_variants) for e in ids], dtype=np.int64)
                        if n_variants > 1 else np.zeros(len(ids), dtype=np.int64))
        if initial_poses is None:
            poses = self.scenario.sample_initial_poses([self._rngs[e] for e in ids], variant=variants)
        else:
            poses = self.scenario.check_initial_poses(initial_poses)
            if len(poses) != len(ids):
                raise ValueError(f"initial_poses: expected {len(ids)} fleets of poses, got {len(poses)}")
        self.fleet.reset(poses, ids, variant=variants)
        self.last_action[ids] = 0.0
        self.collided[ids] = False
        self.formed_since[ids] = -1
        self.display_mode[ids] = -1
        self.display_pop_xy[ids] = np.nan
        self._start_pose[ids] = poses
        if self.plans_pops:
            self.pop_xy[ids] = self._pop_plan(poses, self.fleet.slot_of[ids], variants)
        self.pop_released_nb[:, ids] = False
        self._update_status(ids)

    def _check_variants(self, variants, count: int) -> np.ndarray:
        n_variants = self.scenario.n_variants
        try:
            values = np.asarray(variants)
        except (TypeError, ValueError):
            values = None
        if (values is None or values.dtype.kind not in "iu" or values.shape != (count,)
                or not np.all((values >= 0) & (values < n_variants))):
            raise ValueError(f"variants: expected {count} integer(s) in [0, {n_variants - 1}] (the config's "
                             f"{n_variants} formation-and-path variants), got {variants!r}")
        return values.astype(np.int64)

    def enable_plan(self) -> None:
        """Plan the P.O.P's into :attr:`pop_xy` at every reset from now on, and now from where the fleets stand.

        For a client that reads :attr:`pop_xy` itself; a policy that follows the plan asks :meth:`plan`.
        """
        if not self.plans_pops:
            self.plans_pops = True
            self.pop_xy[:] = self._pop_plan(self.fleet.follower_pose, self.fleet.slot_of, self.fleet.variant)

    def plan(self, env_ids: np.ndarray | None = None) -> np.ndarray:
        """The P.O.P plan ``(k, N, 2)`` of envs ``env_ids`` (indices or a mask; all when ``None``), world m.

        What :attr:`pop_xy` holds where the task plans (``observe_plan``): the same
        :class:`~cascade_env.core.planning.PopPlan` of each episode's initial poses.
        Elsewhere it is made on demand, from those poses as they were given at reset,
        and written nowhere: the plan a learner would see, handed to whoever follows it.
        """
        ids = slice(None) if env_ids is None else np.asarray(env_ids)
        if self.plans_pops:
            return self.pop_xy[ids].copy()
        fleet = self.fleet
        return self._pop_plan(self._start_pose[ids], fleet.slot_of[ids], fleet.variant[ids])

    def show(self, mode: np.ndarray, pop_xy: np.ndarray | None = None) -> None:
        """What a driving policy shows in the renderer: the followers' modes ``(B, N)`` and P.O.P spots ``(B, N, 2)``.

        For display alone (:attr:`display_mode`, :attr:`display_pop_xy`): nothing the task
        computes, observes or rewards reads them. ``pop_xy`` ``None`` leaves no spots drawn.
        """
        self.display_mode[:] = mode
        self.display_pop_xy[:] = np.nan if pop_xy is None else pop_xy

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply normalized actions ``(B, N, 2)`` (clipped to ``[-1, 1]``).

        Returns ``reward (B, N)`` (of the config's dtype), ``terminated (B,)``, ``truncated (B,)``.
        """
        # Clipped in the input's float type, then cast: a float64 action past float32's range
        # is +-1, not an overflow.
        action = clip(action, -1.0, 1.0).astype(self.dtype, copy=False)
        previous = self.last_action
        cfg = self.config
        if cfg.reward_progress:
            err_before = self.pos_err_nb.copy()
        self.fleet.step(action * self._limit)
        self.last_action = action
        self._update_status()
        a_v, a_w = action[..., 0].T, action[..., 1].T
        reward = np.multiply(self.in_formation_nb, cfg.reward_in_formation, dtype=self.dtype)
        reward -= np.multiply(self.body_contact_nb, cfg.reward_collision, dtype=self.dtype)
        reward -= cfg.reward_clearance * self.intrusion_nb
        if cfg.reward_progress:
            # Closing speed on the slot as a fraction of v_max: its sum over an episode
            # telescopes to the distance closed, so it pays for arriving, not for the path.
            err_before -= self.pos_err_nb
            reward += (cfg.reward_progress / (cfg.v_max_m_s * cfg.dt_s)) * err_before
        if cfg.reward_proximity:
            near = self.pos_err_nb * (-1.0 / cfg.reward_proximity_scale_m)
            near -= self.head_err_nb * (1.0 / cfg.reward_proximity_scale_rad)
            reward += cfg.reward_proximity * np.exp(near, out=near)
        if cfg.reward_tolerance_margin:
            margin = np.maximum(1.0 - self.pos_err_nb * (1.0 / cfg.formation_tolerance_m), 0.0)
            margin *= np.maximum(1.0 - self.head_err_nb * (1.0 / cfg.formation_tolerance_rad), 0.0)
            reward += cfg.reward_tolerance_margin * margin
        if cfg.reward_formation_per_m:
            reward -= cfg.reward_formation_per_m * self.pos_err_nb
        if cfg.reward_heading_per_rad:
            reward -= cfg.reward_heading_per_rad * self.head_err_nb
        if cfg.reward_effort:
            reward -= cfg.reward_effort * (a_v * a_v + a_w * a_w)
        if cfg.reward_smoothness:
            d_v, d_w = a_v - previous[..., 0].T, a_w - previous[..., 1].T
            reward -= cfg.reward_smoothness * (d_v * d_v + d_w * d_w)
        if cfg.team_reward:
            reward = np.broadcast_to(reward.mean(axis=0), reward.shape)
        terminated = self.collided & cfg.terminate_on_collision
        truncated = (self.fleet.step_count >= cfg.max_steps) & ~terminated
        return np.ascontiguousarray(reward.T), terminated, truncated

    def _update_status(self, ids: np.ndarray | None = None) -> None:
        """Per-step figures every consumer reads: errors, contacts, formation.

        With ``ids`` only those envs are recomputed (after a partial reset), so an
        autoreset of a few envs costs a few envs' work.
        """
        cfg, fleet = self.config, self.fleet
        sel = slice(None) if ids is None else ids
        x, y, theta = fleet.pose_rb[0][:, sel], fleet.pose_rb[1][:, sel], fleet.pose_rb[2][:, sel]
        cos, sin = fleet.cos_rb[:, sel], fleet.sin_rb[:, sel]
        cl, sl, c, s = cos[0], sin[0], cos[1:], sin[1:]
        ox, oy = fleet.slot_x_nb[:, sel], fleet.slot_y_nb[:, sel]
        dist = fleet.dist_rnb[..., sel]
        # Slot minus robot, in world then in the robot's frame (paper eq. 5).
        ex = x[0] + cl * ox - sl * oy - x[1:]
        ey = y[0] + sl * ox + cl * oy - y[1:]
        self.slot_error_nb[0][:, sel] = c * ex + s * ey
        self.slot_error_nb[1][:, sel] = c * ey - s * ex
        reference = self.scenario.slot_reference
        if reference.curved:
            # The slot's reference heading theta_L + alpha (core.slot_reference), not the leader's.
            alpha, cos_a, sin_a = reference.rows(self.dtype)[:3]
            at = reference.flat_index(fleet.slot_key[sel].T, fleet.step_count[sel])
            cos_a, sin_a = cos_a.take(at), sin_a.take(at)
            head = wrap_angle(theta[0] + alpha.take(at) - theta[1:])
            cl, sl = cl * cos_a - sl * sin_a, sl * cos_a + cl * sin_a
        else:  # the reference heading is the leader's
            head = wrap_angle(theta[0] - theta[1:])
        self.slot_heading_error_nb[:, sel] = head
        self.sin_head_nb[:, sel], self.cos_head_nb[:, sel] = heading_difference(cl, sl, c, s)  # of theta_ref - theta
        pos_err = np.sqrt(ex * ex + ey * ey)
        abs_head = np.abs(head)
        self.pos_err_nb[:, sel] = pos_err
        self.head_err_nb[:, sel] = abs_head
        if ids is None:
            np.logical_or(self.pop_released_nb, pos_err < cfg.obs_fine_scale_m, out=self.pop_released_nb)
        else:
            self.pop_released_nb[:, sel] |= pos_err < cfg.obs_fine_scale_m
        r_c, r_b = cfg.clearance_radius_m, cfg.body_radius_m
        # Reductions over the other robot run along the geometry's leading axis: row operations.
        min_dist = dist.min(axis=0)
        self.min_dist_nb[:, sel] = min_dist
        depth = np.subtract(2.0 * r_c, dist, out=self.pair_contact_rnb if ids is None else None)
        depth *= 1.0 / (2.0 * (r_c - r_b))
        clip(depth, 0.0, 1.0, out=depth)
        if ids is not None:
            self.pair_contact_rnb[..., sel] = depth
        self.intrusion_nb[:, sel] = depth.sum(axis=0)
        self.clearance_contacts_nb[:, sel] = (dist < 2.0 * r_c).sum(axis=0)
        body = min_dist < 2.0 * r_b
        self.body_contact_nb[:, sel] = body
        in_form = (pos_err < cfg.formation_tolerance_m) & (abs_head < cfg.formation_tolerance_rad)
        self.in_formation_nb[:, sel] = in_form
        self.collided[sel] |= body.any(axis=0)
        since = self.formed_since[sel]
        self.formed_since[sel] = np.where(in_form.all(axis=0), np.where(since < 0, fleet.step_count[sel], since), -1)

    def _nearest(self) -> np.ndarray:
        """Robot index ``(K, N, B)`` of each follower's ``K`` nearest other robots, nearest first.

        A partial sorting network over the robots (the geometry's leading axis):
        each pass bubbles the next smallest distance forward with whole-batch
        ``minimum``/``maximum``. The robot's index rides in the low bits of the
        distance's IEEE-754 pattern (which orders like the distance for
        non-negative floats), so the swaps need no index bookkeeping; the change
        to the distance is a few ulp, and ties go to the lower index. Past ~64
        comparators ``np.partition`` along the leading axis is cheaper; up to 128
        envs one ``np.sort`` of the keys is (the network's calls cost a fixed
        overhead each, whatever the batch). The keys are distinct, so all three
        give the same robots in the same order.
        """
        dist = self.fleet.dist_rnb
        r, k = dist.shape[0], self._k
        low = (1 << self._neighbour_key_bits) - 1
        key = self._key
        # Finite first: an inf bit pattern with index bits set would read as NaN.
        # A float64 bound (a Python float would take a float32 dist's type, and overflow).
        np.minimum(dist, np.float64(1e300), out=key.view(np.float64))
        key &= ~low
        key |= self._robot_id
        if self.batch_size <= 128:
            first = np.sort(key, axis=0)[:k]
        elif k * (r - 1) <= 64:
            rows, spare = list(key), self._key_spare
            for p in range(k):
                for i in range(r - 1, p, -1):
                    low_row = np.minimum(rows[i - 1], rows[i], out=spare)
                    np.maximum(rows[i - 1], rows[i], out=rows[i])
                    rows[i - 1], spare = low_row, rows[i - 1]
            first = np.stack(rows[:k], out=self._near)
        else:
            first = np.partition(key, np.arange(k), axis=0)[:k]
        first &= low
        return first

    # -- what agents see --------------------------------------------------------------
    def observe(self) -> np.ndarray:
        """Observations ``(B, N, obs_dim)`` float32; see :func:`observation_layout`."""
        cfg, fleet = self.config, self.fleet
        b, n = self.batch_size, cfg.n_followers
        scale = 1.0 / cfg.obs_distance_scale_m
        # Built feature-major, (obs_dim, N, B): every write is one contiguous row, and the
        # layout change is a single transposing copy at the end. The buffer is kept:
        # fresh megabytes every step cost as much again in page faults.
        cols = self._obs_columns
        # Only distances can leave [-OBS_CLIP, OBS_CLIP]; they are clipped where written.
        at = self._column  # each feature's row, by its name in observation_layout
        x_e = at["slot_x_e"]  # x_e, y_e (and their fine copies) are adjacent rows
        clip(self.slot_error_nb * scale, -OBS_CLIP, OBS_CLIP, out=cols[x_e:x_e + 2])
        x_fine = at["slot_x_fine"]
        np.tanh(self.slot_error_nb * (1.0 / cfg.obs_fine_scale_m), out=cols[x_fine:x_fine + 2])
        cols[at["slot_sin_theta_e"]] = self.sin_head_nb
        cols[at["slot_cos_theta_e"]] = self.cos_head_nb
        paths = self.scenario.paths
        leader_v, leader_omega = paths.rows(fleet.dtype)[1]
        now = paths.flat_index(fleet.path_of, fleet.step_count)
        np.multiply(leader_v.take(now, mode="clip"), 1.0 / cfg.v_max_m_s, out=cols[at["leader_v"]])
        np.multiply(leader_omega.take(now, mode="clip"), 1.0 / cfg.omega_max_rad_s, out=cols[at["leader_omega"]])
        if cfg.observe_last_action:
            cols[at["last_action_v"]] = self.last_action[..., 0].T
            cols[at["last_action_omega"]] = self.last_action[..., 1].T
        k, f = self._k, len(NEIGHBOUR_FEATURES)
        feature = _NEIGHBOUR_FEATURE
        if k > 0:
            near = self._nearest()  # (K, N, B) robot indices
            pair = np.multiply(near, n * b, out=self._pair_index)
            pair += self._pair_base
            robot = np.multiply(near, b, out=self._robot_index)
            robot += self._robot_base
            gdx, gdy, ck, sk, vk, wk, t1, t2, dk = self._neighbour_work
            # mode="clip": the indices are in range, and "raise" would buffer the output.
            fleet.rel_x_rnb.reshape(-1).take(pair, out=gdx, mode="clip")
            fleet.rel_y_rnb.reshape(-1).take(pair, out=gdy, mode="clip")
            fleet.cos_rb.reshape(-1).take(robot, out=ck, mode="clip")
            fleet.sin_rb.reshape(-1).take(robot, out=sk, mode="clip")
            fleet.command_rb[0].reshape(-1).take(robot, out=vk, mode="clip")
            fleet.command_rb[1].reshape(-1).take(robot, out=wk, mode="clip")
            c, s = fleet.cos_rb[1:], fleet.sin_rb[1:]
            cs, ss = c * scale, s * scale
            first = at["neighbour0_present"]
            nb = cols[first:first + f * k].reshape(k, f, n, b)  # per neighbour, its f features
            np.multiply(cs, gdx, out=t1)
            t1 += np.multiply(ss, gdy, out=t2)
            # gap_ahead (below) is 1 but for a neighbour ahead inside clearance contact, a
            # rare case: its arithmetic runs on those alone.
            dist = fleet.dist_rnb.reshape(-1).take(pair, out=dk, mode="clip")
            ahead = np.less(dist, 2.0 * cfg.clearance_radius_m, out=self._ahead)
            ahead &= t1 > 0.0
            ahead_fwd, ahead_dist = t1[ahead], dist[ahead]
            clip(t1, -OBS_CLIP, OBS_CLIP, out=nb[:, feature["dx"]])
            np.multiply(cs, gdy, out=t1)
            t1 -= np.multiply(ss, gdx, out=t2)
            clip(t1, -OBS_CLIP, OBS_CLIP, out=nb[:, feature["dy"]])
            # Relative heading from the headings' own sines and cosines: heading_difference's
            # arithmetic, written into kept buffers.
            sin_rel, cos_rel = gdx, gdy  # reused: the offsets are written already
            np.multiply(sk, c, out=sin_rel)
            sin_rel -= np.multiply(ck, s, out=t2)
            np.multiply(ck, c, out=cos_rel)
            cos_rel += np.multiply(sk, s, out=t2)
            nb[:, feature["sin_dtheta"]] = sin_rel
            nb[:, feature["cos_dtheta"]] = cos_rel
            # The other's velocity v_k (cos, sin)(theta_k - theta_j) in one's frame, and its
            # turn rate: what the l-phi and l-l laws take of the robot avoided. Not relative
            # to one's own velocity, which the observation may leave out.
            vk *= 1.0 / cfg.v_max_m_s
            nb[:, feature["vx"]] = np.multiply(vk, cos_rel, out=t1)
            nb[:, feature["vy"]] = np.multiply(vk, sin_rel, out=t1)
            nb[:, feature["omega"]] = np.multiply(wk, 1.0 / cfg.omega_max_rad_s, out=t1)
            # The clearance overlap: the brake and the avoidance act over these 0.4 m,
            # 0.08 of the scaled offsets. Taken in float64, then assigned: take's own cast
            # to float32 now and then raised a spurious "invalid value encountered in
            # cast" on finite values (numpy 2.4, seen in long evaluations).
            nb[:, feature["contact"]] = self.pair_contact_rnb.reshape(-1).take(pair, out=t1, mode="clip")
            # The body gap along one's heading to a neighbour ahead inside clearance contact,
            # (d - 2 r_body) / cos(bearing), over the 0.4 m band; 1 otherwise. A brake that
            # caps one's closing speed by the gap (the expert's) is a function of it and one's
            # own speed; from the offsets alone (0.08 of their scale) its learnt fit was too
            # flat for the rare states where it acts.
            nb[:, feature["gap_ahead"]] = 1.0
            if len(ahead_dist):
                # ahead_fwd is d cos(bearing) * scale.
                gap = (ahead_dist - 2.0 * cfg.body_radius_m) * ahead_dist
                gap *= scale / (2.0 * (cfg.clearance_radius_m - cfg.body_radius_m))
                gap /= ahead_fwd
                nb[:, feature["gap_ahead"]][ahead] = clip(gap, -1.0, 1.0, out=gap)
        if cfg.observe_plan:
            # Robot-major (N, B) rows like the rest, in the frames of the headings' carried
            # cos and sin (the fleet's, as the neighbours'): no new trigonometry.
            x, y = fleet.pose_rb[0, 1:], fleet.pose_rb[1, 1:]
            c, s = fleet.cos_rb[1:], fleet.sin_rb[1:]
            pop_x, pop_y = into_frame(self.pop_xy[..., 0].T - x, self.pop_xy[..., 1].T - y, c, s)
            clip(pop_x * scale, -OBS_CLIP, OBS_CLIP, out=cols[at["pop_dx"]])
            clip(pop_y * scale, -OBS_CLIP, OBS_CLIP, out=cols[at["pop_dy"]])
            if cfg.pop_observed == "until_slot":  # the P.O.P passed once the slot is near (config.POP_OBSERVATIONS)
                np.copyto(cols[at["pop_dx"]], 0.0, where=self.pop_released_nb)
                np.copyto(cols[at["pop_dy"]], 0.0, where=self.pop_released_nb)
            cols[at["is_sub_leader"]] = fleet.is_head.T
            # The predecessor (robot pred of env e) is entry pred * B + e of a robot-major row.
            pred = fleet.pred_robot.T * b
            pred += self._robot_base
            rel_x, rel_y = into_frame(fleet.pose_rb[0].reshape(-1).take(pred) - x,
                                      fleet.pose_rb[1].reshape(-1).take(pred) - y, c, s)
            clip(rel_x * scale, -OBS_CLIP, OBS_CLIP, out=cols[at["pred_dx"]])
            clip(rel_y * scale, -OBS_CLIP, OBS_CLIP, out=cols[at["pred_dy"]])
            # The relative heading's sine and cosine by angle subtraction, as the neighbours'.
            sin_p, cos_p = heading_difference(fleet.cos_rb.reshape(-1).take(pred), fleet.sin_rb.reshape(-1).take(pred),
                                              c, s)
            cols[at["pred_sin_dtheta"]], cols[at["pred_cos_dtheta"]] = sin_p, cos_p
            # The predecessor's velocity in one's frame, over v_max: the VR law's feed-forward
            # (communicated velocities, assumption V). Not relative to one's own: without
            # one's last action observed, a relative velocity would hide it.
            v_p = fleet.command_rb[0].reshape(-1).take(pred) / cfg.v_max_m_s
            cols[at["pred_vx"]] = v_p * cos_p
            cols[at["pred_vy"]] = v_p * sin_p
            # The slot offset to the predecessor, constant over an episode: the VR law's
            # gains are 1 / l and r / l of it, so without it its actions are not a
            # function of the observation.
            off_x, off_y = fleet.pred_offset[..., 0].T, fleet.pred_offset[..., 1].T
            clip(off_x * scale, -OBS_CLIP, OBS_CLIP, out=cols[at["pred_slot_dx"]])
            clip(off_y * scale, -OBS_CLIP, OBS_CLIP, out=cols[at["pred_slot_dy"]])
            if cfg.plan_error == "vr":
                # What the VR law drives to zero: the predecessor minus one's virtual point
                # p + R(theta) (l, r), (l, r) = -offset, in one's frame: rel + offset. It
                # equals the error to the slot behind the predecessor only once the headings agree.
                rel_x += off_x
                rel_y += off_y
            else:
                # One's slot error minus the predecessor's: the slots are the leader's pose plus
                # R(theta_L) offset, so in one's frame it is rel + R(theta_L - theta) offset.
                cl, sl = fleet.cos_rb[0], fleet.sin_rb[0]
                cos_d, sin_d = cl * c + sl * s, sl * c - cl * s
                rel_x += cos_d * off_x - sin_d * off_y
                rel_y += sin_d * off_x + cos_d * off_y
            rel_x *= 1.0 / cfg.obs_fine_scale_m
            rel_y *= 1.0 / cfg.obs_fine_scale_m
            error_x, error_y = PLAN_ERROR_FEATURES[cfg.plan_error]
            np.tanh(rel_x, out=cols[at[error_x]])
            np.tanh(rel_y, out=cols[at[error_y]])
        if cfg.observe_slot_motion:
            # The held slot's reference robot's command this step (core.slot_reference): its
            # speed and turn rate, the leader's own on a straight path.
            reference = self.scenario.slot_reference
            speed, turn = reference.rows(self.dtype)[3:]
            now = reference.flat_index(fleet.slot_key.T, fleet.step_count)
            np.multiply(speed.take(now), 1.0 / cfg.v_max_m_s, out=cols[at["slot_v"]])
            clip(turn.take(now) * (1.0 / cfg.omega_max_rad_s), -OBS_CLIP, OBS_CLIP, out=cols[at["slot_omega"]])
        return np.ascontiguousarray(cols.transpose(2, 1, 0))

    def state(self) -> np.ndarray:
        """Global state ``(B, state_dim)`` float32 for centralized critics; see :func:`state_layout`.

        Per robot (leader first, :data:`ROBOT_STATE_FEATURES`): position in the leader's
        frame (scaled), sin and cos of heading relative to the leader, last command over
        the limits; then the leader's command over the limits and the elapsed fraction of
        the episode.
        """
        cfg, fleet = self.config, self.fleet
        # Built feature-major, (state_dim, B), in a kept buffer, from the fleet's robot-major rows
        # (every write one contiguous row); one transposing copy gives each call a fresh array.
        rows = self._state_rows
        r = cfg.n_robots
        per_robot = rows[:len(ROBOT_STATE_FEATURES) * r].reshape(r, len(ROBOT_STATE_FEATURES), -1)
        x, y, theta = fleet.pose_rb
        rel_x, rel_y = into_frame(x - x[0], y - y[0], np.cos(theta[0]), np.sin(theta[0]))
        per_robot[:, 0] = rel_x / cfg.obs_distance_scale_m
        per_robot[:, 1] = rel_y / cfg.obs_distance_scale_m
        dth = theta - theta[0]
        per_robot[:, 2] = np.sin(dth)
        per_robot[:, 3] = np.cos(dth)
        per_robot[:, 4:6] = (fleet.command_rb / self._limit[:, None, None]).transpose(1, 0, 2)
        leader_cmd = self.scenario.paths.command_at(fleet.path_of, fleet.step_count) / self._limit
        rows[-3:-1] = leader_cmd.T
        rows[-1] = fleet.step_count / cfg.max_steps
        clip(rows, -OBS_CLIP, OBS_CLIP, out=rows)
        return rows.T.copy()  # C order, and a copy even where B = 1 makes the transpose contiguous

    def step_info(self, b: int | slice | np.ndarray) -> dict[str, np.ndarray]:
        """The core's per-follower metrics of env ``b`` now: arrays ``(N,)``, or ``(k, N)`` for a slice or index array.

        Every value is a numpy array (floats of the config's dtype, ``int64``
        counts, bools), finite, under the same keys at every step: what replay
        buffers and dataset writers (TorchRL, Minari, Tianshou) store without
        conversion.
        """
        return {
            "formation_error_m": self.pos_err_m[b].copy(),
            "heading_error_rad": self.head_err_rad[b].copy(),
            "in_formation": self.in_formation[b].copy(),
            "clearance_contacts": self.clearance_contacts[b].copy(),
            "body_collision": self.body_contact[b].copy(),
        }

    def episode_info(self, b: int | slice | np.ndarray) -> dict[str, np.generic | np.ndarray]:
        """Fleet-wide figures of env ``b`` now: numpy scalars for an int ``b``, arrays ``(k,)`` for a slice or indices.

        ``time_s``, ``mean_formation_error_m``, ``min_pair_distance_m`` and
        ``time_to_formation_s`` are ``float64``; ``collided``, ``success`` and
        ``formation_reached`` bools. ``formation_reached`` is True while every
        follower is in formation, as it has been without a break since
        ``time_to_formation_s``; until then ``time_to_formation_s`` is ``-1.0``,
        a finite sentinel (not ``None`` or NaN, which buffers and datasets
        refuse). ``success`` is meaningful at the episode's end. A config with
        variants adds ``variant`` (``int64``): the episode's formation-and-path
        variant (``config.variant_name(v)`` names its cell). One code path
        for one env and for many, so a vector env's figures are the single env's.
        """
        one = isinstance(b, (int, np.integer))
        sel = [b] if one else b  # an int as a batch of one: the same arithmetic either way
        since = self.formed_since[sel]
        reached = since >= 0
        collided = self.collided[sel]
        dt = np.float64(self.config.dt_s)
        info = {
            "time_s": self.fleet.step_count[sel] * dt,
            "mean_formation_error_m": self.pos_err_nb[:, sel].mean(axis=0, dtype=np.float64),
            "min_pair_distance_m": self.min_dist_nb[:, sel].min(axis=0).astype(np.float64),
            "collided": collided.copy(),
            "success": self.in_formation_nb[:, sel].all(axis=0) & ~collided,
            "formation_reached": reached,
            "time_to_formation_s": np.where(reached, since * dt, -1.0),
        }
        if self.scenario.n_variants > 1:
            info["variant"] = self.fleet.variant[sel].copy()
        return {k: v[0] for k, v in info.items()} if one else info
