"""Each formation slot as a moving reference robot (docs/control.md, "The slot reference").

A slot ``s = (s_x, s_y)`` is fixed in the leader's frame, so its point
``p_s = p_L + R(theta_L) s`` moves with the leader as a point of one rigid body:

    p_s' = v_L e(theta_L) + omega_L R(theta_L) (-s_y, s_x)
         = R(theta_L) (v_L - omega_L s_y, omega_L s_x).

The unicycle that holds the slot exactly (its *reference robot*) drives along
that velocity: heading ``theta_s = theta_L + alpha`` with
``alpha = atan2(omega_L s_x, v_L - omega_L s_y)``, speed
``v_s = |p_s'|`` and turn rate ``omega_s = omega_L + alpha'``. On a straight
path (``omega_L = 0``) ``alpha = 0`` and the reference heading is the leader's;
on a curve it is not, which is why a follower holding the leader's heading at
its slot cannot stay there.

Under the zero-order hold every robot's command is constant over a step, so
the leader drives an arc and the slot point an arc of the same turn: ``alpha``
and ``v_s`` are constant over the step, and ``omega_s`` is ``omega_L`` plus the
step-to-step change of ``alpha`` over ``dt``.

The tables here are per slot and step, ``(S, T)``, shared by every env of a
batch that drives the same variant (formation and path), and grow with the
leader's table.
"""

from __future__ import annotations

import numpy as np

from .kinematics import wrap_angle

__all__ = ["slot_motion", "SlotReference", "vr_offsets", "slot_feasibility_error"]


def slot_motion(leader_v_m_s: np.ndarray, leader_omega_rad_s: np.ndarray, slots: np.ndarray, dt_s: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(alpha_rad, speed_m_s, turn_rate_rad_s)``, each ``(S, T)``, of slots ``(S, 2)`` under leader commands ``(T,)``.

    ``alpha`` is the reference heading minus the leader's. The turn rate at the last
    step takes the last change of ``alpha`` as zero.
    """
    v = np.asarray(leader_v_m_s, dtype=float)[None, :]
    w = np.asarray(leader_omega_rad_s, dtype=float)[None, :]
    sx, sy = slots[:, :1], slots[:, 1:]
    along = v - w * sy
    across = w * sx
    alpha = np.arctan2(across, along)
    speed = np.hypot(along, across)
    change = np.zeros_like(alpha)
    change[:, :-1] = wrap_angle(alpha[:, 1:] - alpha[:, :-1])
    return alpha, speed, w + change / dt_s


class SlotReference:
    """Per-slot reference robots of a scenario, as tables by step (see the module docstring).

    Args:
        paths: the leader's paths (:class:`~cascade_env.core.trajectories.LeaderPaths`).
        slots: ``(K, 2)`` the table rows' slot offsets: every slot of every variant of the
            scenario, ``variant * N + slot`` (:attr:`~cascade_env.core.fleet.Fleet.slot_key`).
        row_path: ``(K,)`` the path each row's slot moves with (all 0 for one path).

    Attributes:
        curved: whether any row's leader ever turns; if not, every reference heading is the
            leader's and consumers may skip the tables.
    """

    def __init__(self, paths, slots: np.ndarray, row_path: np.ndarray | None = None) -> None:
        self.paths = paths
        self.slots = np.asarray(slots, dtype=float)
        self.row_path = np.zeros(len(self.slots), dtype=np.int64) if row_path is None else np.asarray(row_path)
        self._length = -1
        self._rows: dict[np.dtype, tuple[np.ndarray, ...]] = {}
        self._refresh()

    def _refresh(self) -> None:
        length = self.paths.n_steps
        if length == self._length:
            return
        shape = (len(self.slots), length)
        alpha, speed, turn = np.empty(shape), np.empty(shape), np.empty(shape)
        curved = False
        for p, plan in enumerate(self.paths.plans):
            rows = np.flatnonzero(self.row_path == p)
            if len(rows):
                command = plan.command
                alpha[rows], speed[rows], turn[rows] = slot_motion(command[:, 0], command[:, 1], self.slots[rows],
                                                                   self.paths.dt_s)
                curved = curved or bool(np.any(command[:, 1] != 0.0))
        self.alpha_rad, self.speed_m_s, self.turn_rate_rad_s = alpha, speed, turn
        self.curved = curved
        self._length = length
        self._rows = {}

    @property
    def n_steps(self) -> int:
        """Steps the tables cover (the leader's command table)."""
        self._refresh()
        return self._length

    def rows(self, dtype: np.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(alpha_rad, cos alpha, sin alpha, speed_m_s, turn_rate_rad_s)`` as flat ``(K T,)`` arrays of ``dtype``.

        Entry ``row * T + step`` (``T`` = :attr:`n_steps`) is table row ``row`` at ``step``:
        one 1-D ``take`` gathers a batch's rows.
        """
        self._refresh()
        rows = self._rows.get(dtype)
        if rows is None:
            rows = tuple(np.ascontiguousarray(table, dtype=dtype).reshape(-1) for table in
                         (self.alpha_rad, np.cos(self.alpha_rad), np.sin(self.alpha_rad), self.speed_m_s,
                          self.turn_rate_rad_s))
            self._rows[dtype] = rows
        return rows

    def flat_index(self, row: np.ndarray, step: np.ndarray) -> np.ndarray:
        """Flat table indices of rows ``row`` (slot keys) at steps ``step`` (broadcast together)."""
        self.paths.ensure(int(np.max(step, initial=0)))
        self._refresh()
        return row * self._length + np.minimum(step, self._length - 1)


def vr_offsets(slots: np.ndarray, anchor_offset: np.ndarray, leader_v_m_s: np.ndarray,
               leader_omega_rad_s: np.ndarray, dt_s: float) -> np.ndarray:
    """The VR offsets ``(l, r)`` ``(S, 2)`` with which each slot's reference is tracked from its anchor.

    The anchor is the leader, or the predecessor in the platoon, at slot offset
    ``anchor_offset`` ``o``. The VR point ``l`` ahead and ``r`` to the left tracks the
    point at the same offset from the slot's reference robot; with it on target the
    heading error's zero dynamics settle at rate ``(v_s - omega_s r) / l``. The
    paper's offsets ``(l, r) = -o`` (which on a straight path put the VR point on the
    anchor itself) are used wherever that rate stays positive over the episode;
    elsewhere ``r = 0``, whose rate ``v_s / l`` is positive wherever the slot can be held.
    """
    _, speed, turn = slot_motion(leader_v_m_s, leader_omega_rad_s, slots, dt_s)
    offsets = -np.asarray(anchor_offset, dtype=float)
    settles = np.all(speed - turn * offsets[:, 1:] > 0.0, axis=1)
    offsets[~settles, 1] = 0.0
    return offsets


def slot_feasibility_error(slots: np.ndarray, leader_v_m_s: np.ndarray, leader_omega_rad_s: np.ndarray,
                           dt_s: float, v_max_m_s: float, omega_max_rad_s: float) -> str | None:
    """Why a unicycle cannot hold some slot within the limits, or ``None`` if every slot can be held.

    A slot is refused where its reference speed is above ``v_max_m_s`` or not
    positive (it sits at the leader's centre of turn), or where its reference
    turn rate is above ``omega_max_rad_s``, at any of the steps given. The first
    of these found names the slot (the lowest-numbered, at its earliest step).

    The slots are taken a few at a time, so that the check's temporaries stay
    small whatever the number of slots and steps.
    """
    slots = np.asarray(slots, dtype=float)
    n_steps = max(len(np.atleast_1d(leader_v_m_s)), 1)
    per_chunk = max(1, _CHECK_ENTRIES // n_steps)
    found: list[tuple[int, int, float] | None] = [None, None, None]
    for first in range(0, len(slots), per_chunk):
        _, speed, turn = slot_motion(leader_v_m_s, leader_omega_rad_s, slots[first:first + per_chunk], dt_s)
        for i, (bad, values) in enumerate(((speed > v_max_m_s, speed), (speed <= 1e-9 * v_max_m_s, speed),
                                           (np.abs(turn) > omega_max_rad_s, turn))):
            if found[i] is None and bad.any():
                slot, step = np.unravel_index(np.argmax(bad), bad.shape)
                found[i] = (first + int(slot), int(step), float(values[slot, step]))
        if found[0] is not None:  # nothing later can come before it
            break
    limits = (("speed", f"above v_max_m_s = {v_max_m_s:g} m/s"),
              ("speed", "not positive (the slot sits at the leader's centre of turn)"),
              ("turn rate", f"above omega_max_rad_s = {omega_max_rad_s:g} rad/s"))
    for (what, limit), hit in zip(limits, found):
        if hit is not None:
            slot, step, value = hit
            return (f"slot {slot} at ({slots[slot, 0]:.3g}, {slots[slot, 1]:.3g}) m: its reference {what} is "
                    f"{value:.4g} at t = {step * dt_s:.2f} s, {limit}")
    return None


#: Entries (slots times steps) of the feasibility check's tables at a time.
_CHECK_ENTRIES = 1 << 20
