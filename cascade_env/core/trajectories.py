"""Leader (the paper's reference robot) trajectories.

Each trajectory is given by its speed and turn rate ``(v_r(t), omega_r(t))`` and
integrated with the same zero-order-hold arc as every robot
(:func:`~cascade_env.core.kinematics.unicycle_step`), so the leader obeys the
same kinematics as its followers. Paper assumption III asks for a smooth
trajectory with strictly positive speed; one whose sampled speed is not
positive everywhere is refused with ``ValueError``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .families import family_seed, member_name
from .kinematics import wrap_angle

__all__ = [
    "LeaderTrajectory",
    "Straight",
    "Circle",
    "LaneChange",
    "FigureEight",
    "FunctionTrajectory",
    "Mirrored",
    "RandomTurns",
    "PATH_FAMILY",
    "is_trajectory_name",
    "random_path_name",
    "LeaderPlan",
    "LeaderPaths",
    "integrate_arcs",
    "make_trajectory",
    "TRAJECTORIES",
]


class LeaderTrajectory:
    """Base class: ``velocity(t_s)`` returns ``(v_m_s, omega_rad_s)`` arrays shaped like ``t_s``."""

    name: str = "trajectory"

    def velocity(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def initial_heading_rad(self) -> float:
        """Heading at ``t = 0``; the leader starts at the origin with it."""
        return 0.0

    def validate(self, horizon_s: float, dt_s: float) -> None:
        """Refuse a trajectory whose speed is not strictly positive on ``[0, horizon_s]``."""
        t = np.arange(0.0, horizon_s + dt_s, dt_s)
        v, w = self.velocity(t)
        v, w = np.broadcast_to(v, t.shape), np.broadcast_to(w, t.shape)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
            raise ValueError(f"leader trajectory {self.name!r}: speed and turn rate must be finite")
        if np.min(v) <= 0.0:
            raise ValueError(
                f"leader trajectory {self.name!r}: speed must be > 0 at every time "
                f"(paper assumption III); minimum {float(np.min(v)):.4g} m/s at "
                f"t = {float(t[np.argmin(v)]):.3f} s"
            )


def _positive(name: str, value: float) -> float:
    real = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if not real or not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Straight(LeaderTrajectory):
    """Straight line at constant speed: ``v = speed_m_s``, ``omega = 0``."""

    speed_m_s: float = 0.4
    name = "straight"

    def __post_init__(self) -> None:
        _positive("leader_speed_m_s", self.speed_m_s)

    def velocity(self, t_s):
        t = np.asarray(t_s, dtype=float)
        return np.full_like(t, self.speed_m_s), np.zeros_like(t)


@dataclass(frozen=True)
class Circle(LeaderTrajectory):
    """Circle of radius ``radius_m`` counter-clockwise: ``omega = v / R``."""

    speed_m_s: float = 0.4
    radius_m: float = 12.0
    name = "circle"

    def __post_init__(self) -> None:
        _positive("leader_speed_m_s", self.speed_m_s)
        _positive("circle radius_m", self.radius_m)

    def velocity(self, t_s):
        t = np.asarray(t_s, dtype=float)
        return np.full_like(t, self.speed_m_s), np.full_like(t, self.speed_m_s / self.radius_m)


class _PlanarCurve(LeaderTrajectory):
    """A curve given by position derivatives; ``v = |p'|``, ``omega = (x'y'' - y'x'') / v^2``."""

    def derivatives(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        raise NotImplementedError

    def velocity(self, t_s):
        t = np.asarray(t_s, dtype=float)
        dx, dy, ddx, ddy = self.derivatives(t)
        speed_sq = dx * dx + dy * dy
        return np.sqrt(speed_sq), (dx * ddy - dy * ddx) / speed_sq

    def initial_heading_rad(self) -> float:
        dx, dy, _, _ = self.derivatives(np.zeros(1))
        return float(np.arctan2(dy[0], dx[0]))


@dataclass(frozen=True)
class LaneChange(_PlanarCurve):
    """Periodic sinusoidal lane change ``y(x) = A/2 (1 - cos(2 pi x / wavelength))`` at ``x' = speed``."""

    speed_m_s: float = 0.4
    amplitude_m: float = 3.0
    wavelength_m: float = 30.0
    name = "lane_change"

    def __post_init__(self) -> None:
        _positive("leader_speed_m_s", self.speed_m_s)
        _positive("lane_change amplitude_m", self.amplitude_m)
        _positive("lane_change wavelength_m", self.wavelength_m)

    def derivatives(self, t):
        u, k = self.speed_m_s, 2.0 * np.pi / self.wavelength_m
        phase = k * u * t
        half = 0.5 * self.amplitude_m
        return (
            np.full_like(t, u),
            half * k * u * np.sin(phase),
            np.zeros_like(t),
            half * (k * u) ** 2 * np.cos(phase),
        )


@dataclass(frozen=True)
class FigureEight(_PlanarCurve):
    """Lemniscate of Gerono ``x = a sin(W t)``, ``y = (a/2) sin(2 W t)``, ``W = 2 pi / period``.

    Its speed ``a W sqrt(cos^2 Wt + cos^2 2Wt)`` never vanishes, as assumption III needs.
    """

    size_m: float = 12.0
    period_s: float = 200.0
    name = "figure_eight"

    def __post_init__(self) -> None:
        _positive("figure_eight size_m", self.size_m)
        _positive("figure_eight period_s", self.period_s)

    def derivatives(self, t):
        a, w = self.size_m, 2.0 * np.pi / self.period_s
        return (
            a * w * np.cos(w * t),
            a * w * np.cos(2.0 * w * t),
            -a * w * w * np.sin(w * t),
            -2.0 * a * w * w * np.sin(2.0 * w * t),
        )


class FunctionTrajectory(LeaderTrajectory):
    """A user trajectory from a vectorized callable ``t_s -> (v_m_s, omega_rad_s)``."""

    def __init__(self, velocity_fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                 name: str = "custom", initial_heading_rad: float = 0.0) -> None:
        if not callable(velocity_fn):
            raise ValueError("trajectory velocity_fn must be callable t_s -> (v_m_s, omega_rad_s)")
        self._fn = velocity_fn
        self.name = name
        self._heading = float(initial_heading_rad)

    def velocity(self, t_s):
        t = np.asarray(t_s, dtype=float)
        v, w = self._fn(t)
        return np.broadcast_to(np.asarray(v, float), t.shape), np.broadcast_to(np.asarray(w, float), t.shape)

    def initial_heading_rad(self) -> float:
        return self._heading


@dataclass(frozen=True)
class Mirrored(LeaderTrajectory):
    """``base`` reflected in the line of its start heading: the same speed, every turn rate negated.

    A left turn becomes a right turn (a counter-clockwise circle a clockwise one);
    the start heading is negated too, so the reflection is about the x axis of
    the leader's initial frame. A straight line is its own mirror image.
    """

    base: LeaderTrajectory

    def __post_init__(self) -> None:
        if not isinstance(self.base, LeaderTrajectory):
            raise TypeError(f"Mirrored needs a LeaderTrajectory, got {type(self.base).__name__}")

    @property
    def name(self) -> str:  # type: ignore[override]
        return f"{self.base.name} (mirrored)"

    def velocity(self, t_s):
        v, w = self.base.velocity(t_s)
        return v, -np.asarray(w)

    def initial_heading_rad(self) -> float:
        return -self.base.initial_heading_rad()


@dataclass(frozen=True)
class RandomTurns(LeaderTrajectory):
    """A smooth random path whose turn changes sign and rate: ``"turns:<seed>"``.

    ``v = speed_m_s`` and ``omega(t) = (speed_m_s / min_radius_m) (b + sum_i a_i
    sin(2 pi t / P_i + phi_i))``: a bias ``b`` and three sinusoids of periods
    ``P_i`` in ``[40, 200]`` s, with ``|b| + sum_i |a_i|`` drawn in ``[0.4, 1]``,
    so the path never turns tighter than ``min_radius_m`` (12 m times 0.6 by
    default, the sharpest circle of the training grid) and its turn rate changes
    smoothly, at a rate of its own, both ways. The same ``seed`` gives the same path.
    """

    speed_m_s: float = 0.4
    seed: int = 0
    min_radius_m: float = 7.2
    name = "turns"

    def __post_init__(self) -> None:
        _positive("leader_speed_m_s", self.speed_m_s)
        _positive("turns min_radius_m", self.min_radius_m)
        rng = np.random.default_rng([0x7A11, int(self.seed)])
        weights = rng.dirichlet(np.ones(4)) * rng.uniform(0.4, 1.0)
        signs = rng.choice((-1.0, 1.0), 4)
        object.__setattr__(self, "_bias", float(signs[0] * weights[0]))
        object.__setattr__(self, "_amplitudes", signs[1:] * weights[1:])
        object.__setattr__(self, "_periods_s", rng.uniform(40.0, 200.0, 3))
        object.__setattr__(self, "_phases", rng.uniform(0.0, 2.0 * np.pi, 3))

    def velocity(self, t_s):
        t = np.asarray(t_s, dtype=float)
        shape = np.full_like(t, self._bias)
        for a, period, phase in zip(self._amplitudes, self._periods_s, self._phases):  # three terms
            shape += a * np.sin((2.0 * np.pi / period) * t + phase)
        return np.full_like(t, self.speed_m_s), (self.speed_m_s / self.min_radius_m) * shape


TRAJECTORIES = {"straight": Straight, "circle": Circle, "lane_change": LaneChange, "figure_eight": FigureEight}
#: The procedural family: ``"turns:<seed>"`` names one :class:`RandomTurns` path per seed.
PATH_FAMILY = "turns"


def random_path_name(seed: int) -> str:
    """The name of the procedural path drawn from ``seed``: ``"turns:<seed>"``."""
    return member_name(PATH_FAMILY, seed)


def is_trajectory_name(name: object) -> bool:
    """Whether ``name`` names a leader path: one of :data:`TRAJECTORIES`, or ``"turns:<seed>"`` (seed < 2**31)."""
    return (isinstance(name, str) and name in TRAJECTORIES) or family_seed(name, PATH_FAMILY) is not None


def make_trajectory(name: str, speed_m_s: float = 0.4, mirrored: bool = False, scale: float = 1.0
                    ) -> LeaderTrajectory:
    """Build a named trajectory with its default shape at ``speed_m_s``; ``mirrored``: its :class:`Mirrored` image.

    ``scale`` multiplies every length of the shape (the circle's radius, the lane
    change's amplitude and wavelength, the figure-eight's size) at the same
    speed, so it divides every turn rate: 0.5 turns twice as sharply. For the
    figure-eight, whose speed varies, ``speed_m_s`` is its mean speed to
    within a few percent (the period is chosen from it).

    ``turns:<seed>`` is a procedural path (:class:`RandomTurns`; ``scale`` multiplies its
    least turn radius, 7.2 m).

    The default shapes (circle of radius 12 m, figure-eight of size 25 m) are wide
    enough that every slot of the named formations up to 16 followers can be held
    by a unicycle within the default limits (see
    :mod:`~cascade_env.core.slot_reference`); tighter curves refuse the wider formations.
    """
    if not isinstance(mirrored, (bool, np.bool_)):
        raise ValueError(f"mirrored must be True or False, got {mirrored!r}")
    trajectory = _named_trajectory(name, speed_m_s, _positive("trajectory scale", scale))
    return Mirrored(trajectory) if mirrored else trajectory


def _named_trajectory(name: str, speed_m_s: float, scale: float) -> LeaderTrajectory:
    if name == "straight":
        return Straight(speed_m_s)
    if name == "circle":
        return Circle(speed_m_s, radius_m=12.0 * scale)
    if name == "lane_change":
        return LaneChange(speed_m_s, amplitude_m=3.0 * scale, wavelength_m=30.0 * scale)
    if name == "figure_eight":
        size = 25.0 * scale
        _positive("leader_speed_m_s", speed_m_s)
        # Gerono's lemniscate of size a has length about 6.1 a.
        return FigureEight(size_m=size, period_s=6.1 * size / speed_m_s)
    seed = family_seed(name, PATH_FAMILY)
    if seed is not None:
        return RandomTurns(speed_m_s, seed, min_radius_m=7.2 * scale)
    raise ValueError(f"trajectory must be one of {sorted(TRAJECTORIES)} or 'turns:<seed>', got {name!r}")


#: The running heading sums restart from the wrapped heading at every multiple of this
#: many steps (see integrate_arcs).
WRAP_EVERY = 256
#: Steps integrated per block: bounds the temporaries of a long table.
_BLOCK = 1 << 16


def integrate_arcs(x_m: float, y_m: float, theta_run_rad: float, first_step: int, command: np.ndarray,
                   dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Hold the commands ``(T, 2)`` in turn from step ``first_step``: the poses after each, and the running headings.

    The arcs of :func:`~cascade_env.core.kinematics.unicycle_arc`, whole-table
    rather than a Python loop over steps: the heading before step ``k`` is the
    heading before the last multiple of :data:`WRAP_EVERY` steps, wrapped, plus the
    turns ``omega dt`` since (running sums, as stepping would take them, kept near
    ``(-pi, pi]`` so that they carry no more rounding than stepping's wrapped
    headings); the position is the start's plus the sum of the chords so far, each
    ``v dt sin(h) / h`` long along the step's mid heading ``theta + h``
    (``h = omega dt / 2``). The poses agree with stepping the arc once per command
    to rounding. Since the sums restart at fixed steps, a table built in one call
    or continued in several from the returned running heading is the same to the bit.

    Args:
        x_m, y_m: the position at ``first_step``.
        theta_run_rad: the running heading at ``first_step`` as this function returned
            it (or the initial heading at step 0).
        first_step: the step of that pose (the commands are those of steps
            ``first_step, first_step + 1, ...``).
        command: ``(T, 2)`` ``(v_m_s, omega_rad_s)``.
        dt_s: hold time.

    Returns:
        ``poses (T, 3)`` at steps ``first_step + 1 ... first_step + T`` (headings wrapped
        to ``(-pi, pi]``) and their running headings ``(T,)``.
    """
    n = len(command)
    dtheta = command[:, 1] * dt_s
    theta = np.empty(n + 1)  # theta[j]: the heading the step first_step + j starts from
    start = float(theta_run_rad)
    a = 0
    while a < n:
        k = first_step + a
        if k % WRAP_EVERY == 0 and k > 0:
            start = float(wrap_angle(start))
        b = min(n, a + WRAP_EVERY - k % WRAP_EVERY)
        part = np.cumsum(np.concatenate(([start], dtheta[a:b])))
        theta[a:b + 1] = part
        start, a = float(part[-1]), b
    if n == 0:
        theta[0] = start
    half = 0.5 * dtheta
    sinc_half = np.divide(np.sin(half), half, out=np.ones_like(half), where=half != 0.0)
    chord = command[:, 0] * dt_s * sinc_half
    mid = theta[:-1] + half
    poses = np.empty((n, 3))
    # Running sums from the start's own values, in the order stepping would add them.
    poses[:, 0] = np.cumsum(np.concatenate(([x_m], chord * np.cos(mid))))[1:]
    poses[:, 1] = np.cumsum(np.concatenate(([y_m], chord * np.sin(mid))))[1:]
    poses[:, 2] = wrap_angle(theta[1:])
    return poses, theta[1:]


class LeaderPlan:
    """The leader's poses and commands at every step, integrated once and shared by all envs.

    Every environment of a batch runs the same deterministic leader, so the
    poses are a table indexed by step: ``pose[k]`` at ``t = k dt``, and
    ``command[k]`` is held over ``[k dt, (k+1) dt)``; ``heading_cos[k]`` and
    ``heading_sin[k]`` are those of ``pose[k]``. The table grows on demand
    (:meth:`ensure`); its entries do not depend on how it grew
    (:func:`integrate_arcs`). Look-ups far past it (the P.O.P plan's, of the
    leader where a platoon can be organized) can be served without growing it
    (:meth:`at` with ``grow=False``), so that the tables built from it, one entry per
    slot and step, keep the episode's size.
    """

    def __init__(self, trajectory: LeaderTrajectory, dt_s: float, n_steps: int) -> None:
        if not isinstance(trajectory, LeaderTrajectory):
            raise TypeError(f"trajectory must be a LeaderTrajectory, got {type(trajectory).__name__}")
        self.trajectory = trajectory
        self.dt_s = _positive("dt_s", dt_s)
        if not isinstance(n_steps, (int, np.integer)) or isinstance(n_steps, (bool, np.bool_)) or n_steps < 0:
            raise ValueError(f"n_steps must be an integer >= 0, got {n_steps!r}")
        trajectory.validate(max(n_steps, 1) * dt_s, dt_s)
        heading = trajectory.initial_heading_rad()
        self.pose = np.array([[0.0, 0.0, heading]])
        self.command = np.empty((0, 2))
        self._theta_run = np.array([heading])  # integrate_arcs' running headings, by step
        # Poses past the tables for look-ups only: (first step, poses, running headings).
        self._far: tuple[int, np.ndarray, np.ndarray] | None = None
        self._extend(n_steps + 1)

    def _commands(self, first_step: int, n_steps: int) -> np.ndarray:
        t = (first_step + np.arange(n_steps)) * self.dt_s
        v, w = self.trajectory.velocity(t)
        cmd = np.stack((np.broadcast_to(v, t.shape), np.broadcast_to(w, t.shape)), axis=-1)
        if np.any(cmd[:, 0] <= 0.0) or not np.all(np.isfinite(cmd)):
            raise ValueError(f"leader trajectory {self.trajectory.name!r}: speed must be finite and > 0")
        return cmd

    def _integrate(self, pose: np.ndarray, theta_run: float, first_step: int, n_steps: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Commands, poses and running headings of ``n_steps`` steps from ``first_step``, in blocks."""
        commands, poses, runs = [], [], []
        x, y = float(pose[0]), float(pose[1])
        for a in range(0, n_steps, _BLOCK):
            cmd = self._commands(first_step + a, min(_BLOCK, n_steps - a))
            p, r = integrate_arcs(x, y, theta_run, first_step + a, cmd, self.dt_s)
            x, y, theta_run = float(p[-1, 0]), float(p[-1, 1]), float(r[-1])
            commands.append(cmd), poses.append(p), runs.append(r)
        if not commands:
            return np.empty((0, 2)), np.empty((0, 3)), np.empty(0)
        return np.concatenate(commands), np.concatenate(poses), np.concatenate(runs)

    def _extend(self, n_steps: int) -> None:
        k0 = len(self.command)
        cmd, poses, runs = self._integrate(self.pose[-1], self._theta_run[-1], k0, n_steps)
        self.pose = np.concatenate((self.pose, poses))
        self.command = np.concatenate((self.command, cmd))
        self._theta_run = np.concatenate((self._theta_run, runs))
        self.heading_cos, self.heading_sin = np.cos(self.pose[:, 2]), np.sin(self.pose[:, 2])
        self._rows: dict[np.dtype, tuple[np.ndarray, ...]] = {}

    def rows(self, dtype: np.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The tables by step as contiguous rows of ``dtype``: pose ``(3, T)``, command ``(2, T)``, cos, sin ``(T,)``.

        A batch's per-step lookup is then one 1-D ``take`` per row, straight into the
        fleet's robot-major rows. Cached until the tables grow.
        """
        rows = self._rows.get(dtype)
        if rows is None:
            rows = tuple(np.ascontiguousarray(table, dtype=dtype) for table in
                         (self.pose.T, self.command.T, self.heading_cos, self.heading_sin))
            self._rows[dtype] = rows
        return rows

    def ensure(self, step: int) -> None:
        """Make sure ``pose[step]`` and ``command[step]`` exist."""
        if step >= len(self.command):
            self._extend(max(step + 1 - len(self.command), len(self.command)))

    def at(self, step: np.ndarray, grow: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Pose ``(..., 3)`` and command ``(..., 2)`` at integer steps ``step``.

        With ``grow=False`` steps past the tables are integrated into a cache of their
        own (the same poses, :func:`integrate_arcs`) and the tables keep their size.
        """
        step = np.asarray(step)
        top = int(step.max(initial=0))
        if grow or top < len(self.command):
            self.ensure(top)
            return self.pose[step], self.command[step]
        first, far_pose, _ = self._far_cover(top)
        past = step >= len(self.command)
        pose = np.empty(step.shape + (3,))
        pose[~past] = self.pose[step[~past]]
        pose[past] = far_pose[step[past] - first]
        v, w = self.trajectory.velocity(step * self.dt_s)
        command = np.stack((np.broadcast_to(v, step.shape), np.broadcast_to(w, step.shape)), axis=-1)
        return pose, command

    def _far_cover(self, top: int) -> tuple[int, np.ndarray, np.ndarray]:
        """The look-up cache, grown to cover step ``top`` (it starts where the tables ended when made)."""
        if self._far is None:
            k = len(self.command)
            self._far = (k, self.pose[k:k + 1].copy(), self._theta_run[k:k + 1].copy())
        first, poses, runs = self._far
        last = first + len(poses) - 1
        if top > last:
            more = top - last
            more += -more % _BLOCK  # whole blocks: a few look-ups need not each integrate
            _, p, r = self._integrate(poses[-1], runs[-1], last, more)
            self._far = first, np.concatenate((poses, p)), np.concatenate((runs, r))
        return self._far


class LeaderPaths:
    """The leader plans of a batch whose episodes drive different paths, as one set of tables.

    Path ``p`` of env ``e`` is ``plans[p]``; every plan keeps the same number of steps
    ``T`` (:attr:`n_steps`, they grow together), so a batch's per-step look-up is one
    1-D ``take`` at :meth:`flat_index` ``p T + step`` of the stacked :meth:`rows`. With
    one plan the rows are the plan's own and the index is the step: a batch of one path
    runs exactly as on its :class:`LeaderPlan`.
    """

    def __init__(self, plans: tuple[LeaderPlan, ...]) -> None:
        if not plans or not all(isinstance(p, LeaderPlan) for p in plans):
            raise TypeError("plans must be a non-empty sequence of LeaderPlan")
        self.plans = tuple(plans)
        self.dt_s = self.plans[0].dt_s
        self._rows: dict[np.dtype, tuple[int, tuple[np.ndarray, ...]]] = {}
        self.ensure(max(len(p.command) for p in self.plans) - 1)

    def __len__(self) -> int:
        return len(self.plans)

    @property
    def n_steps(self) -> int:
        """Steps every plan's command table holds."""
        return len(self.plans[0].command)

    @property
    def start_pose(self) -> np.ndarray:
        """``(P, 3)`` each path's pose at step 0."""
        return np.stack([p.pose[0] for p in self.plans])

    @property
    def command(self) -> np.ndarray:
        """``(P, T, 2)`` every path's commands by step."""
        return np.stack([p.command for p in self.plans])

    @property
    def curved(self) -> np.ndarray:
        """``(P,)`` whether each path ever turns (within its tables)."""
        return np.array([bool(np.any(p.command[:, 1] != 0.0)) for p in self.plans])

    def ensure(self, step: int) -> None:
        """Make sure every plan has ``pose[step]`` and ``command[step]``, all with one length."""
        for plan in self.plans:
            plan.ensure(step)
        top = max(len(p.command) for p in self.plans)
        for plan in self.plans:  # to exactly the longest (ensure's own growth would overshoot it)
            if len(plan.command) < top:
                plan._extend(top - len(plan.command))

    def flat_index(self, path: np.ndarray | None, step: np.ndarray) -> np.ndarray:
        """Index of ``step`` of ``path`` into :meth:`rows` (``path`` ``None``: every env drives plan 0)."""
        if path is None or len(self.plans) == 1:
            return step
        return path * self.n_steps + step

    def command_at(self, path: np.ndarray | None, step: np.ndarray) -> np.ndarray:
        """``(..., 2)`` float64 commands of ``path`` at integer ``step`` (the tables grown to them)."""
        self.ensure(int(np.max(step, initial=0)))
        return self.rows(np.dtype(np.float64))[1].T[self.flat_index(path, step)]

    def rows(self, dtype: np.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every plan's :meth:`LeaderPlan.rows` to step ``T - 1``, concatenated (entry ``p T + step``)."""
        if len(self.plans) == 1:
            return self.plans[0].rows(dtype)
        cached = self._rows.get(dtype)
        if cached is None or cached[0] != self.n_steps:
            # Each plan's first T entries (its pose tables hold one more, the pose after the last command).
            t = self.n_steps
            each = [p.rows(dtype) for p in self.plans]
            rows = tuple(np.concatenate([e[i][..., :t] for e in each], axis=-1) for i in range(4))
            cached = (self.n_steps, rows)
            self._rows[dtype] = cached
        return cached[1]

    def at(self, path: np.ndarray | None, step: np.ndarray, grow: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Pose ``(..., 3)`` and command ``(..., 2)`` of ``path`` (broadcast with ``step``) at ``step``.

        As :meth:`LeaderPlan.at`; with ``grow`` every plan grows to the steps asked.
        """
        step = np.asarray(step)
        if path is None or len(self.plans) == 1:
            out = self.plans[0].at(step, grow=grow)
        else:
            path, step = np.broadcast_arrays(np.asarray(path), step)
            pose, command = np.empty(step.shape + (3,)), np.empty(step.shape + (2,))
            for p in np.unique(path):  # a few paths, at reset
                mine = path == p
                pose[mine], command[mine] = self.plans[p].at(step[mine], grow=grow)
            out = pose, command
        if grow:
            self.ensure(int(step.max(initial=0)))
        return out
