"""What a follower is doing at a step: the phases of the cascade and the avoidance modes.

The core records and counts modes (avoidance switches, the renderer's colours),
the experts in :mod:`baselines` set them, so the enum lives here.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Mode", "AVOIDANCE_MODES", "is_avoiding"]


class Mode(IntEnum):
    """A follower's mode, recorded at every step."""

    TURN_TO_POP = 0  #: turning in place toward its P.O.P (feed-forward)
    GO_TO_POP = 1  #: Kanayama tracking of the straight line to its P.O.P
    FOLLOW_PREDECESSOR = 2  #: VR-following the robot ahead in its platoon, toward its slot's reference
    FOLLOW_LEADER = 3  #: VR tracking of its slot's reference, anchored on the leader (holding the slot)
    L_PHI = 4  #: avoiding one higher-priority robot (separation-bearing)
    L_L = 5  #: avoiding two higher-priority robots (separation-separation)
    YIELD = 6  #: backing out of the way of a higher-priority robot it blocks (the deadlock breaker)


#: The collision-avoidance manoeuvres: the paper's two, and yielding.
AVOIDANCE_MODES = (Mode.L_PHI, Mode.L_L, Mode.YIELD)


def is_avoiding(mode):
    """Whether ``mode`` (an int array of :class:`Mode` values) is an avoidance manoeuvre."""
    return mode >= Mode.L_PHI
