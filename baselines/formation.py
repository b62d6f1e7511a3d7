"""The base of the batched strategies: a per-follower state, and ``act()`` as a sequence of named phases.

Each strategy holds its per-follower decisions in one
:class:`~baselines.state.FollowerState` and maps the fleet's state to commands
``(B, N, 2)`` ``(v_m_s, omega_rad_s)`` for all envs at once. One code path serves
one env (B = 1) or thousands. :meth:`FormationStrategy.act` runs, in order:

1. the nominal law (:meth:`FormationStrategy.nominal`): each follower's phase's law
   (:mod:`baselines.tracking` for the slot; the cascade's way to the P.O.P);
2. the safety layer (:mod:`baselines.safety`): detection and avoidance, the brake;
3. the deadlock breakers: yielding and its requests (the squeeze and the detour are
   sub-states of avoidance, in 2);
4. the step's transitions: the squeeze's clock, the phases an avoidance changes, and
   the modes (``mode``, ``display_mode``) recorded for the step.

Priority (paper assumption IV): the leader first, then the followers in the rank
of ``Fleet.priority`` (follower 0, 1, ... under the default slot assignment; in
general, each platoon's front before its back). A follower whose clearance circle
touches that of a higher-priority robot (the paper's detection) avoids: l-phi about
one conflicting robot, l-l about two.
"""

from __future__ import annotations

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.fleet import Fleet
from cascade_env.core.modes import HELD_OFF, HOLDING_SLOT, Mode

from .controllers import (
    KanayamaTracking,
    SeparationBearingControl,
    SeparationSeparationControl,
    VirtualRobotTracking,
)
from .safety import SafetyLayer
from .state import FollowerState, Step, state_field
from .tracking import SlotTracking

__all__ = ["FormationStrategy"]


class FormationStrategy(SlotTracking, SafetyLayer):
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
        # Floats in the core's dtype: a float32 fleet is then driven in float32.
        self.dtype = config.float_dtype
        self.state = self._new_state()

    def _new_state(self) -> FollowerState:
        """The per-follower state this strategy carries (the cascade's adds its plan)."""
        return FollowerState(self.config.n_followers, self.dtype)

    # -- the state, by name -----------------------------------------------------------
    mode = state_field("mode", "``(B, N)`` the law that made each follower's last command (``modes.RECORDED_MODES``).")
    display_mode = state_field("display_mode", "``(B, N)`` ``mode`` refined by its sub-state (``modes.SUB_MODES``): "
                               "what the renderer and ``info`` show.")
    phase = state_field("phase", "``(B, N)`` each follower's nominal law (``modes.PHASES``).")

    # -- episode start --------------------------------------------------------------
    def reset(self, fleet: Fleet, env_mask: np.ndarray | None = None) -> None:
        """Start the envs in ``env_mask`` (all when ``None``) from the fleet's current state."""
        if self.state.batch_size != fleet.batch_size:
            self.state.allocate(fleet.batch_size)
        self.state.reset(slice(None) if env_mask is None else np.asarray(env_mask))

    # -- act() and its phases -------------------------------------------------------------
    def act(self, fleet: Fleet) -> np.ndarray:
        """Commands ``(B, N, 2)`` for every follower of every env; updates the state (``mode``, ``display_mode``)."""
        step = self._nominal_phase(fleet)
        self._safety_layer(step)
        self._break_deadlocks(step)
        self._transitions(step)
        b, n = fleet.batch_size, self.config.n_followers
        return np.stack((step.v, step.w), axis=-1).reshape(b, n, 2)

    def _nominal_phase(self, fleet: Fleet) -> Step:
        """Phase 1: every follower's nominal law; the yielding counters of the last step taken over."""
        vel = self.velocities(fleet)
        # Flat, env-major (B N, 3), like the rows every law takes: follower_pose is a strided
        # view of the robot-major state, so each reshape of it is a copy. Made once a step.
        pose = fleet.follower_pose.reshape(-1, 3)
        v, w, goal = self.nominal(fleet, vel, pose)
        step = Step(fleet, vel, pose, v, w, goal, self.state.phase.reshape(-1).copy())
        state = self.state
        if self.yield_speed_m_s is not None:
            step.held = state.blocked_steps.copy()  # steps each follower has been blocked, counted on in _yield
            state.blocked_steps[:] = 0
            step.asked_by = state.asked_by.reshape(-1).copy()  # who asked each follower to make way last step
            state.asked_by[:] = -1
        if self.detour:
            state.detouring[:] = False
        if self.squeeze_after_steps is not None:
            state.squeezing[:] = False
        return step

    def nominal(self, fleet: Fleet, vel: np.ndarray, pose: np.ndarray | None = None):
        """``(v, omega, goal_xy)`` flat ``(B N,)``, ``(B N, 2)``: every follower's nominal law and goal.

        ``pose`` as in :meth:`follow_leader`.
        """
        return self.follow_leader(fleet, vel, pose=pose)

    def _transitions(self, step: Step) -> None:
        """Phase 4: the squeeze's clock, the phase changes an avoidance makes, and the step's modes."""
        b, n = step.fleet.batch_size, self.config.n_followers
        state = self.state
        mode = step.mode.reshape(b, n)
        if self.squeeze_after_steps is not None:  # unbroken l-phi / l-l, for the squeeze
            state.avoiding_steps = np.where(HELD_OFF.of(mode), state.avoiding_steps + 1, 0)
        self._after_avoidance(step.fleet, mode)
        state.mode = mode
        state.display_mode = self._refine(mode)

    def _refine(self, mode: np.ndarray) -> np.ndarray:
        """``mode`` with each follower's sub-state in place of the mode it refines (``REFINES``)."""
        state, shown = self.state, mode.copy()
        holding = HOLDING_SLOT.of(mode)
        shown[holding & state.approaching] = Mode.APPROACH
        shown[holding & state.turning] = Mode.TURN_AROUND  # it overrides the approach's command
        l_phi = mode == Mode.L_PHI
        shown[l_phi & state.detouring] = Mode.DETOUR
        shown[l_phi & state.squeezing] = Mode.SQUEEZE  # a squeezing detour goes through the gap
        return shown

    def _after_avoidance(self, fleet: Fleet, mode: np.ndarray) -> None:
        """Hook for strategies whose phase depends on having avoided."""
