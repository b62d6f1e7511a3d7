"""A strategy's per-follower state: every decision it carries from step to step, as one object.

Each field is one array ``(B, N)`` (or ``(B, N, 2)``) over the batch's envs and
their followers, allocated together for a batch size (:meth:`FollowerState.allocate`)
and set to its episode-start value together for the envs that start an episode
(:meth:`FollowerState.reset`). A field whose start value is ``None`` is set by
the strategy's plan instead (the cascade's P.O.P lines and platoons).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from cascade_env.core.fleet import Fleet
from cascade_env.core.modes import Mode

__all__ = ["Field", "FollowerState", "CascadeState", "Step", "state_field"]


@dataclass(frozen=True)
class Field:
    """One per-follower array: its type, trailing shape, value when allocated, and value at an episode's start.

    ``dtype`` ``None``: the core's float type. ``start`` ``None``: set by the plan, not by :meth:`FollowerState.reset`.
    """

    dtype: type | None
    shape: tuple[int, ...] = ()
    fill: float | int | bool = 0
    start: float | int | bool | None = None


def state_field(name: str, doc: str) -> property:
    """A read-only property of a strategy that is field ``name`` of its :class:`FollowerState` (``self.state``)."""
    return property(lambda self: getattr(self.state, name), doc=doc)


class FollowerState:
    """The base strategy's per-follower state (the hybrid's and VR-only's whole state).

    Attributes:
        phase: the nominal law each follower is in (a :data:`~cascade_env.core.modes.PHASES` mode).
        mode: the law that made this step's command (the phase, or the safety layer's manoeuvre).
        display_mode: ``mode`` refined by its sub-state (:data:`~cascade_env.core.modes.SUB_MODES`).
        blocked_steps: steps in a row the brake has held the follower below ``yield_below`` of its speed.
        asked_by: the robot a wedged yielder asked it to make way for, -1 for none.
        turning: turning round toward its slot reference (the hysteresis of the turn-around).
        approaching: tracking its slot with the short lever (the hysteresis of the approach).
        avoiding_steps: steps of l-phi or l-l without a break (the squeeze's clock).
        detouring, squeezing: this step's detour and squeeze (shown in ``display_mode``).
    """

    FIELDS: ClassVar[dict[str, Field]] = {
        "phase": Field(np.int8, start=Mode.FOLLOW_LEADER),
        "mode": Field(np.int8, start=Mode.FOLLOW_LEADER),
        "display_mode": Field(np.int8, start=Mode.FOLLOW_LEADER),
        "blocked_steps": Field(np.int64, start=0),
        "asked_by": Field(np.int64, start=-1),
        "turning": Field(bool, fill=False, start=False),
        "approaching": Field(bool, fill=False, start=False),
        "avoiding_steps": Field(np.int64, start=0),
        "detouring": Field(bool, fill=False, start=False),
        "squeezing": Field(bool, fill=False, start=False),
    }

    phase: np.ndarray
    mode: np.ndarray
    display_mode: np.ndarray
    blocked_steps: np.ndarray
    asked_by: np.ndarray
    turning: np.ndarray
    approaching: np.ndarray
    avoiding_steps: np.ndarray
    detouring: np.ndarray
    squeezing: np.ndarray

    def __init__(self, n_followers: int, float_dtype: np.dtype) -> None:
        self.n_followers = int(n_followers)
        self.float_dtype = np.dtype(float_dtype)
        self.allocate(0)

    @property
    def batch_size(self) -> int:
        return self.phase.shape[0]

    def allocate(self, b: int) -> None:
        """Every field for ``b`` envs, at its allocation value (the previous batch's are dropped)."""
        for name, spec in self.FIELDS.items():
            dtype = self.float_dtype if spec.dtype is None else spec.dtype
            setattr(self, name, np.full((b, self.n_followers) + spec.shape, spec.fill, dtype=dtype))

    def reset(self, rows: np.ndarray | slice) -> None:
        """Set every field with a start value to it for envs ``rows`` (indices, a mask or a slice)."""
        for name, spec in self.FIELDS.items():
            if spec.start is not None:
                getattr(self, name)[rows] = spec.start


class CascadeState(FollowerState):
    """The cascade's per-follower state: the base's, and each follower's plan and its way to the P.O.P.

    Attributes:
        pop_xy: ``(B, N, 2)`` its spot at its platoon's P.O.P, world m.
        line_start, line_heading, line_cos, line_sin, line_length: the straight line it drives to its
            spot (m, rad; cos and sin of the heading, read every step, kept with it).
        ref_progress: how far along that line its Kanayama reference has gone, m.
        turn_origin: ``(B, N, 2)`` where its turn toward the spot began (the turn's drift test).
        pred_robot: the follower ahead in its platoon (follower index; unused for a sub-leader).
        pred_offset: ``(B, N, 2)`` the slot offset to it, in the leader's frame, m.
        join_radius: the radius of the predecessor's platoon circle (slot distance + clearance radius), m.
        is_head: whether it is its platoon's sub-leader.
    """

    FIELDS: ClassVar[dict[str, Field]] = {
        **FollowerState.FIELDS,
        "phase": Field(np.int8, start=Mode.TURN_TO_POP),
        "mode": Field(np.int8, start=Mode.TURN_TO_POP),
        "display_mode": Field(np.int8, start=Mode.TURN_TO_POP),
        "pop_xy": Field(None, (2,)),
        "line_start": Field(None, (2,)),
        "line_heading": Field(None),
        "line_cos": Field(None, fill=1.0),
        "line_sin": Field(None),
        "line_length": Field(None),
        "ref_progress": Field(None),
        "turn_origin": Field(None, (2,)),
        "pred_robot": Field(np.int64),
        "pred_offset": Field(None, (2,)),
        "join_radius": Field(None),
        "is_head": Field(bool, fill=True),
    }

    pop_xy: np.ndarray
    line_start: np.ndarray
    line_heading: np.ndarray
    line_cos: np.ndarray
    line_sin: np.ndarray
    line_length: np.ndarray
    ref_progress: np.ndarray
    turn_origin: np.ndarray
    pred_robot: np.ndarray
    pred_offset: np.ndarray
    join_radius: np.ndarray
    is_head: np.ndarray


@dataclass
class Step:
    """One :meth:`~baselines.formation.FormationStrategy.act` call's working arrays, handed from phase to phase.

    Flat over the ``B N`` followers, env-major, like the rows every law takes.

    Attributes:
        fleet: the fleet acted on.
        vel: ``(B, R, 2)`` the robots' communicated velocities.
        pose: ``(B N, 3)`` every follower's pose (one copy of the fleet's strided view, made once a step).
        v, w, goal: ``(B N,)``, ``(B N,)``, ``(B N, 2)`` the nominal law's commands and goals; the safety
            layer overwrites the commands of the followers it acts on.
        mode: ``(B N,)`` each follower's phase, overwritten by the manoeuvre that replaces its law.
        held, asked_by: the yielding counters carried over from the last step (``None`` without yielding).
        rows, near_dist: the followers within reach of another robot and their ``(rows, R)`` distances
            (set by the safety layer; empty and ``None`` where nobody is near).
        scale, limiter: the brake's speed factor per row and the robot that limits it (``None`` without it).
    """

    fleet: Fleet
    vel: np.ndarray
    pose: np.ndarray
    v: np.ndarray
    w: np.ndarray
    goal: np.ndarray
    mode: np.ndarray
    held: np.ndarray | None = None
    asked_by: np.ndarray | None = None
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    near_dist: np.ndarray | None = None
    scale: np.ndarray | None = None
    limiter: np.ndarray | None = None
