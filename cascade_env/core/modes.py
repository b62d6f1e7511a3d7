"""What a follower is doing at a step: the cascade's phases, the avoidance manoeuvres, and their sub-states.

The core records and counts modes (avoidance switches, the renderer's colours),
the experts in :mod:`baselines` set them, so the enum and its named sets live here.

A strategy keeps two modes per follower (``baselines.state.FollowerState``):

* ``mode``, the law that made this step's command: a phase of
  :data:`PHASES` or a manoeuvre of :data:`RECORDED_MODES`' avoidance part.
  Recordings keep it and the metrics count its avoidance switches;
* ``display_mode``, the same refined by the sub-state that law was in
  (:data:`SUB_MODES`: turning round, the short-lever approach, the detour, the
  squeeze), what the renderer colours and a policy's ``info`` names.

Membership is tested by the named sets (:class:`ModeSet`), never by the order of
the enum's values. :data:`TRANSITIONS` is the state machine's table (also in
``docs/control.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

__all__ = ["Mode", "ModeSet", "ON_THE_WAY", "HOLDING_SLOT", "PHASES", "HELD_OFF", "AVOIDANCE_MODES",
           "RECORDED_MODES", "SUB_MODES", "REFINES", "Transition", "TRANSITIONS", "is_avoiding", "mode_name"]


class Mode(IntEnum):
    """A follower's mode: a phase of the cascade, an avoidance manoeuvre, or a sub-state of one."""

    TURN_TO_POP = 0  #: turning in place toward its P.O.P (feed-forward)
    GO_TO_POP = 1  #: Kanayama tracking of the straight line to its P.O.P
    FOLLOW_PREDECESSOR = 2  #: VR-following the robot ahead in its platoon, toward its slot's reference
    FOLLOW_LEADER = 3  #: VR tracking of its slot's reference, anchored on the leader (holding the slot)
    L_PHI = 4  #: avoiding one higher-priority robot (separation-bearing)
    L_L = 5  #: avoiding two higher-priority robots (separation-separation)
    YIELD = 6  #: backing out of the way of a higher-priority robot it blocks (the deadlock breaker)
    TURN_AROUND = 7  #: holding its slot, ahead of its VR target and facing away: turning round in place first
    APPROACH = 8  #: holding its slot from far away: tracking it with the short VR lever
    DETOUR = 9  #: l-phi round the nearer of two robots whose pair stands between it and its goal
    SQUEEZE = 10  #: boxed in between robots for long: l-phi at a separation shrinking toward the body's


class ModeSet(tuple):
    """A named set of modes: a tuple of :class:`Mode`, with a vectorized membership test.

    :meth:`of` looks each value up in a boolean table (one entry per mode, and a last
    ``False`` that the "no mode" value ``-1`` indexes): one gather, whatever the set.
    """

    def __new__(cls, *modes: Mode) -> ModeSet:
        self = super().__new__(cls, modes)
        table = np.zeros(len(Mode) + 1, dtype=bool)
        table[list(modes)] = True
        self._table = table
        return self

    def of(self, mode: np.ndarray) -> np.ndarray:
        """Whether each entry of ``mode`` (an int array of :class:`Mode` values, ``-1`` for none) is in the set."""
        return self._table[mode]

    def __add__(self, other: tuple) -> ModeSet:
        return ModeSet(*tuple.__add__(self, other))

    def __getnewargs__(self) -> tuple[Mode, ...]:  # pickling: the modes, not one tuple of them
        return tuple(self)


#: Phases on the way to the P.O.P: the cascade re-aims these after an avoidance.
ON_THE_WAY = ModeSet(Mode.TURN_TO_POP, Mode.GO_TO_POP)
#: Phases that hold the slot by VR tracking of its reference (the hybrid's and VR-only's one phase among them).
HOLDING_SLOT = ModeSet(Mode.FOLLOW_PREDECESSOR, Mode.FOLLOW_LEADER)
#: Every nominal law's phase, the value a follower's ``phase`` holds.
PHASES = ON_THE_WAY + HOLDING_SLOT
#: The paper's avoidance laws, which hold separations: their hysteresis and the squeeze's clock run on them.
HELD_OFF = ModeSet(Mode.L_PHI, Mode.L_L)
#: The collision-avoidance manoeuvres: the paper's two, yielding, and l-phi's detour and squeeze.
AVOIDANCE_MODES = HELD_OFF + (Mode.YIELD, Mode.DETOUR, Mode.SQUEEZE)
#: What ``mode`` holds (and recordings keep): the phases and the three manoeuvres.
RECORDED_MODES = PHASES + (Mode.L_PHI, Mode.L_L, Mode.YIELD)
#: The sub-states ``display_mode`` shows in place of the recorded mode they refine.
SUB_MODES = ModeSet(Mode.TURN_AROUND, Mode.APPROACH, Mode.DETOUR, Mode.SQUEEZE)
#: Which recorded modes each sub-state refines.
REFINES: dict[Mode, ModeSet] = {Mode.TURN_AROUND: HOLDING_SLOT, Mode.APPROACH: HOLDING_SLOT,
                                Mode.DETOUR: ModeSet(Mode.L_PHI), Mode.SQUEEZE: ModeSet(Mode.L_PHI)}


def is_avoiding(mode: np.ndarray) -> np.ndarray:
    """Whether ``mode`` (an int array of :class:`Mode` values, ``-1`` for none) is an avoidance manoeuvre."""
    return AVOIDANCE_MODES.of(mode)


def mode_name(mode: int) -> str:
    """The name a mode is shown by (``"go_to_pop"``, ``"squeeze"``); ``"none"`` for ``-1`` (no expert driving)."""
    return "none" if int(mode) < 0 else Mode(int(mode)).name.lower()


@dataclass(frozen=True)
class Transition:
    """One change of a follower's mode: from any of ``source`` to ``target``, ``when`` the condition holds.

    An empty ``source``: the episode's start. A ``target`` that is a set: back to
    whichever of them the follower's phase is.

    ``kept`` says where the change lives: ``"phase"`` (it lasts until the next
    transition), ``"step"`` (the safety layer's choice, made again at every step
    over the phase) or ``"sub-state"`` (a refinement shown in ``display_mode``,
    with the hysteresis or clock that keeps it). ``by``: the method that makes it.
    """

    source: tuple[Mode, ...]
    target: Mode | ModeSet
    when: str
    kept: str
    by: str


_CASCADE = "baselines.cascade.CascadeStrategy"
_BASE = "baselines.formation.FormationStrategy"
#: The expert's state machine: every change of ``phase``, ``mode`` and ``display_mode`` (docs/control.md).
TRANSITIONS: tuple[Transition, ...] = (
    Transition((), Mode.TURN_TO_POP, "an episode starts (the cascade)", "phase", f"{_CASCADE}.reset"),
    Transition((), Mode.FOLLOW_LEADER, "an episode starts (the hybrid, VR-only)", "phase", f"{_BASE}.reset"),
    Transition((Mode.TURN_TO_POP,), Mode.GO_TO_POP, "the turn is within turn_tolerance_rad of the line to the spot, "
               "or the robot is turn_drift_m from where it began turning", "phase", f"{_CASCADE}._update_phases"),
    Transition((Mode.GO_TO_POP,), Mode.FOLLOW_LEADER, "a sub-leader reaches its spot (the line's end)", "phase",
               f"{_CASCADE}._update_phases"),
    Transition(ON_THE_WAY, Mode.FOLLOW_PREDECESSOR, "a member reaches its spot, or enters its predecessor's "
               "platoon circle", "phase", f"{_CASCADE}._update_phases"),
    Transition(AVOIDANCE_MODES, Mode.TURN_TO_POP, "a follower on its way to the P.O.P (its phase in ON_THE_WAY) "
               "has avoided this step: it re-aims from where it is", "phase", f"{_CASCADE}._after_avoidance"),
    Transition(PHASES + AVOIDANCE_MODES, Mode.L_PHI, "clearance contact with one higher-priority robot (or two, "
               "l-l singular)", "step", "baselines.safety.SafetyLayer._avoid"),
    Transition(PHASES + AVOIDANCE_MODES, Mode.L_L, "clearance contact with two higher-priority robots", "step",
               "baselines.safety.SafetyLayer._avoid"),
    Transition(AVOIDANCE_MODES, PHASES, "no conflict left within avoid_hysteresis_m, no block to yield to: its "
               "phase's law again", "step", f"{_BASE}.act"),
    Transition(PHASES + AVOIDANCE_MODES, Mode.YIELD, "it has blocked a higher-priority follower for yield_after_s, "
               "the leader drives at it, or a wedged yielder asked it", "step", "baselines.safety.SafetyLayer._yield"),
    Transition(HOLDING_SLOT, Mode.TURN_AROUND, "ahead of its VR target, facing more than 90 degrees away from the "
               "slot reference; back within 45 degrees", "sub-state", "baselines.tracking.SlotTracking._turn_around"),
    Transition(HOLDING_SLOT, Mode.APPROACH, "farther than approach_radius_m from a slot with a longer lever; back "
               "within half of it", "sub-state", "baselines.tracking.SlotTracking._approach"),
    Transition((Mode.L_L,), Mode.DETOUR, "l-l would hold it in front of a pair its goal lies beyond", "sub-state",
               "baselines.safety.SafetyLayer._detour"),
    Transition(HELD_OFF, Mode.SQUEEZE, "in l-phi or l-l without a break for squeeze_after_s, between two robots; "
               "over as the avoidance breaks", "sub-state", "baselines.safety.SafetyLayer._squeeze"),
)
