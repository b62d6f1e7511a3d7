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

from .families import family_seed, member_name

__all__ = ["FORMATIONS", "FORMATION_FAMILY", "RANDOM_SHAPES", "is_formation_name", "random_formation_name",
           "formation_slots", "random_formation", "validate_slots", "Platoons", "decompose_platoons"]

FORMATIONS = ("paper", "wedge", "column", "echelon", "line", "diamond", "grid")
#: The procedural family: ``"random:<seed>"`` names one random template per seed and team size.
FORMATION_FAMILY = "random"
#: The shapes a random template is drawn from (:func:`random_formation`).
RANDOM_SHAPES = ("rows", "chevron", "arc", "scatter")


def random_formation_name(seed: int) -> str:
    """The name of the procedural formation drawn from ``seed``: ``"random:<seed>"``."""
    return member_name(FORMATION_FAMILY, seed)


def is_formation_name(name: object) -> bool:
    """Whether ``name`` names a formation: one of :data:`FORMATIONS`, or ``"random:<seed>"``, seed in [0, 2**31 - 1]."""
    return (isinstance(name, str) and name in FORMATIONS) or family_seed(name, FORMATION_FAMILY) is not None


def random_formation(seed: int, n_followers: int, spacing_m: float = 1.0) -> np.ndarray:
    """Slots ``(n_followers, 2)`` of a random template, the same for the same ``seed`` and team size.

    The shape is drawn from :data:`RANDOM_SHAPES`: ``rows`` (a lattice of 1 to 5
    columns, its row and column gaps 1 to 1.5 spacings, alternate rows staggered),
    ``chevron`` (a V whose arms hold a third to two thirds of the team each, each row 1 to 1.4
    spacings back and 0.5 to 1.2 spacings out), ``arc`` (a bow behind the leader
    spanning 60 to 180 degrees) or ``scatter`` (random points a spacing apart in a
    box behind the leader). Every slot lies behind the leader and at least one
    ``spacing_m`` from every other slot and from the leader, like the named
    formations (so a config whose spacing keeps those apart keeps these apart), and
    the template's half-width is at most ``max(2.5, 0.9 sqrt(N))`` spacings, so
    that it can be held on the turns of the procedural paths
    (:class:`~cascade_env.core.trajectories.RandomTurns`).
    """
    n, d = int(n_followers), float(spacing_m)
    rng = np.random.default_rng([0x5F0A, int(seed), n])
    shape = RANDOM_SHAPES[int(rng.integers(len(RANDOM_SHAPES)))]
    half_width = max(2.5, 0.9 * math.sqrt(n)) * d
    depth = max(4.0, 1.5 * math.sqrt(n) + 2.0) * d  # of the lattice; a V's arms reach further back
    k = np.arange(n)
    if shape == "rows":
        gap_x, gap_y = rng.uniform(1.0, 1.5, 2) * d
        cols = max(int(rng.integers(1, min(n, 5) + 1)), math.ceil(n / max(int(depth / gap_x), 1)))
        gap_y = min(gap_y, max(d, 2.0 * half_width / max(cols, 2)))
        stagger = rng.uniform(0.0, 0.5) * gap_y
        row, col = k // cols, k % cols
        in_row = np.minimum(cols, n - row * cols)  # the last row may be short: centred too
        y = (col - (in_row - 1) / 2.0) * gap_y + np.where(row % 2 == 1, stagger, 0.0)
        slots = np.stack((-(row + 1) * gap_x, y), axis=-1)
    elif shape == "chevron":
        left = int(rng.integers(n // 3, n - n // 3 + 1))
        side = np.where(rng.permutation(n) < left, 1.0, -1.0)
        rank = np.zeros(n)
        for s in (1.0, -1.0):  # at reset of a config only: a handful of slots
            members = np.flatnonzero(side == s)
            rank[members] = np.arange(1, len(members) + 1)
        gap_x = rng.uniform(1.0, 1.4) * d
        out = rng.uniform(0.5, 1.2) * d
        out = min(out, half_width / max(rank.max(), 1.0))
        slots = np.stack((-rank * gap_x, side * rank * out), axis=-1)
    elif shape == "arc":
        # Concentric bows round the leader, front bow first, each as wide as the half-width allows.
        span = math.radians(rng.uniform(60.0, 180.0))
        step = rng.uniform(1.1, 1.4) * d
        radius = rng.uniform(1.5, 3.0) * d
        rows = []
        left = n
        while left > 0:  # a few bows at config time
            row_span = min(span, 2.0 * math.asin(min(1.0, half_width / radius)))
            count = min(left, int(row_span * radius / step) + 1)
            used = row_span * (count - 1) / max(int(row_span * radius / step), 1)
            phi = np.linspace(-used / 2.0, used / 2.0, count) if count > 1 else np.zeros(1)
            rows.append(np.stack((-radius * np.cos(phi), radius * np.sin(phi)), axis=-1))
            left -= count
            radius += step
        slots = np.concatenate(rows)
    else:  # scatter
        box = max(1.5 * d, 1.1 * d * n / max(2.0 * half_width / d, 1.0))
        slots = np.empty((0, 2))
        tries = 0
        while len(slots) < n:  # dart throwing, at config time only
            tries += 1
            if tries % 200 == 0:
                box += d  # too dense: a deeper box
            p = np.array([-d - rng.uniform(0.0, box), rng.uniform(-half_width, half_width)])
            if np.hypot(*p) >= d and (len(slots) == 0 or np.min(np.hypot(*(slots - p).T)) >= d):
                slots = np.vstack((slots, p))
    slots = _spread_out(slots, d)
    # Front to back, then left to right: slot numbers as the named formations give them.
    order = np.lexsort((-slots[:, 1], -slots[:, 0]))
    return np.ascontiguousarray(slots[order])


def _spread_out(slots: np.ndarray, d: float) -> np.ndarray:
    """Slots moved back one spacing at a time until each is a spacing from the others and the leader."""
    slots = np.array(slots, dtype=float)
    for i in range(len(slots)):  # at config time only
        for _ in range(4 * len(slots) + 8):
            others = np.concatenate((np.zeros((1, 2)), slots[:i]))
            if np.min(np.hypot(*(others - slots[i]).T)) >= d * (1.0 - 1e-9) and slots[i, 0] < 0.0:
                break
            slots[i, 0] -= d
    return slots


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

    ``random:<seed>`` is a procedural template (:func:`random_formation`).
    """
    n, d = int(n_followers), float(spacing_m)
    seed = family_seed(name, FORMATION_FAMILY)
    if seed is not None:
        return random_formation(seed, n, d)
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
    raise ValueError(f"formation must be one of {list(FORMATIONS)}, 'random:<seed>' or a sequence of (x, y) slots, "
                     f"got {name!r}")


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
