"""Formation slots in the leader frame, and their decomposition into platoons.

A slot is an offset ``(s_x, s_y)`` in the leader's frame: ``s_x < 0`` is behind
the leader, ``s_y > 0`` to its left. VR tracking holds a slot only when it is
behind the robot it is tracked from (docs/control.md: ``l = -s_x > 0``), so every
slot here lies behind the leader, and each platoon member's slot lies behind
its predecessor's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["FORMATIONS", "formation_slots", "validate_slots", "Platoons", "decompose_platoons"]

FORMATIONS = ("paper", "wedge", "column", "echelon", "line", "diamond", "grid")


def formation_slots(name: str, n_followers: int, spacing_m: float = 1.0) -> np.ndarray:
    """Slot offsets ``(n_followers, 2)`` in metres for a named formation.

    ``spacing_m`` is the distance between rows (longitudinal) and between
    neighbours in a row (lateral).

    ============  ==================================================================
    ``paper``     the paper's Figs. 1-2: two columns of two behind the leader (N = 4)
    ``wedge``     a V: slot k in row k//2 + 1, alternately left and right, half a spacing out per row
    ``column``    single file straight behind the leader
    ``echelon``   a diagonal line back and to the right
    ``line``      a line abreast one spacing behind the leader, centred
    ``diamond``   a rotated square lattice behind the leader, filled row by row
    ``grid``      ceil(sqrt(N)) columns, filled row by row, centred
    ============  ==================================================================
    """
    n, d = int(n_followers), float(spacing_m)
    if name == "paper":
        if n != 4:
            raise ValueError(f"formation 'paper' has 4 followers, got n_followers={n}; use 'grid' for others")
        name = "grid"
    k = np.arange(n)
    if name == "wedge":
        row = k // 2 + 1
        side = np.where(k % 2 == 0, 1.0, -1.0)
        return np.stack((-row * d, side * row * 0.5 * d), axis=-1)
    if name == "column":
        return np.stack((-(k + 1) * d, np.zeros(n)), axis=-1)
    if name == "echelon":
        return np.stack((-(k + 1) * d, -(k + 1) * 0.5 * d), axis=-1)
    if name == "line":
        return np.stack((np.full(n, -d), (k - (n - 1) / 2.0) * d), axis=-1)
    if name == "diamond":
        side = math.ceil(math.sqrt(n + 1))
        cells = sorted((a + b, b - a, a, b) for a in range(side) for b in range(side) if a + b > 0)
        pts = [(-row * d, lateral * 0.5 * d) for row, lateral, _, _ in cells[:n]]
        return np.asarray(pts, dtype=float).reshape(n, 2)
    if name == "grid":
        cols = math.ceil(math.sqrt(n))
        row, col = k // cols + 1, k % cols
        return np.stack((-row * d, (col - (cols - 1) / 2.0) * d), axis=-1)
    raise ValueError(f"formation must be one of {list(FORMATIONS)} or a sequence of (x, y) slots, got {name!r}")


def validate_slots(slots: np.ndarray, clearance_radius_m: float) -> np.ndarray:
    """Check slots ``(N, 2)``: finite, behind the leader, and apart by more than two clearance radii.

    Two robots whose clearance circles touch detect a conflict (paper section
    III); slots closer than ``2 clearance_radius_m`` (to each other or to the
    leader at the origin) would keep the formation in conflict forever.
    """
    slots = np.asarray(slots, dtype=float)
    if slots.ndim != 2 or slots.shape[1] != 2 or len(slots) < 1:
        raise ValueError(f"formation slots must be an array of shape (N >= 1, 2), got shape {slots.shape}")
    if not np.all(np.isfinite(slots)):
        raise ValueError("formation slots must be finite")
    if np.any(slots[:, 0] >= 0.0):
        bad = int(np.argmax(slots[:, 0] >= 0.0))
        raise ValueError(
            f"formation slot {bad} at x = {slots[bad, 0]:.3g} m: every slot must be behind the leader "
            f"(x < 0), since VR tracking needs the offset l = -x > 0"
        )
    pts = np.concatenate((np.zeros((1, 2)), slots))
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.fill_diagonal(dist, np.inf)
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    if dist[i, j] <= 2.0 * clearance_radius_m:
        who = lambda m: "the leader" if m == 0 else f"slot {m - 1}"  # noqa: E731
        raise ValueError(
            f"formation slots: {who(min(i, j))} and {who(max(i, j))} are {dist[i, j]:.3g} m apart; "
            f"slots must be more than 2 * clearance_radius_m = {2 * clearance_radius_m:.3g} m apart "
            f"(coincident or too-close slots)"
        )
    return slots


@dataclass(frozen=True)
class Platoons:
    """A formation's platoons: a forest of slots rooted at the leader.

    Attributes:
        parent: ``(N,)`` slot each slot is VR-tracked from in its platoon, ``-1``
            for a platoon head (its sub-leader tracks the leader).
        head: ``(N,)`` the head slot of each slot's platoon.
        depth: ``(N,)`` 0 for heads, 1 for the slots right behind them, ...
        heads: slots heading a platoon, front to back.
    """

    parent: np.ndarray
    head: np.ndarray
    depth: np.ndarray
    heads: np.ndarray

    @property
    def n_platoons(self) -> int:
        return len(self.heads)

    def members(self, head_slot: int) -> np.ndarray:
        """Slots of the platoon headed by ``head_slot``, front to back."""
        idx = np.flatnonzero(self.head == head_slot)
        return idx[np.lexsort((idx, self.depth[idx]))]


def decompose_platoons(slots: np.ndarray, cone_half_angle_rad: float = math.radians(46.0)) -> Platoons:
    """Chains of slots behind one another, from the formation's geometry.

    A slot's predecessor is the nearest slot ahead of it within a cone of
    ``cone_half_angle_rad`` about straight behind (so a wedge splits into its
    two arms and a grid into its columns); a slot with none heads a platoon and
    its sub-leader follows the leader. Processing slots front to back keeps each
    predecessor strictly ahead, so VR-following it always has ``l > 0``.
    """
    slots = np.asarray(slots, dtype=float)
    n = len(slots)
    dx = slots[:, None, 0] - slots[None, :, 0]  # dx[j, i] = s_j.x - s_i.x (< 0: j behind i)
    dy = np.abs(slots[:, None, 1] - slots[None, :, 1])
    ahead = (-dx > 1e-9) & (dy <= -dx * math.tan(cone_half_angle_rad))
    dist = np.where(ahead, np.hypot(dx, dy), np.inf)
    parent = np.where(np.isfinite(dist).any(axis=1), np.argmin(dist, axis=1), -1)
    order = np.lexsort((np.arange(n), -slots[:, 0]))  # front to back
    head = np.arange(n)
    depth = np.zeros(n, dtype=int)
    for j in order:  # once per scenario, not per step
        if parent[j] >= 0:
            head[j], depth[j] = head[parent[j]], depth[parent[j]] + 1
    heads = order[parent[order] < 0]
    return Platoons(parent=parent.astype(int), head=head, depth=depth, heads=heads)
