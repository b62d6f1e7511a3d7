"""Episode metrics: one set of names and definitions for every path that scores episodes.

Two measurements, one definition of each figure: :func:`episode_metrics` from a
:class:`~.recording.Recording` (vectorized over time; the paper's reproduction),
and :class:`EpisodeTally`, step by step on a live
:class:`~.task.FormationTask` whose episodes may end at different steps (the
evaluators, ``rollout`` and ``evaluate``). Both give per-episode columns, shape
``(B,)``, named as :data:`METRIC_NAMES`; :func:`episode_rows` makes them
JSON-ready rows and :func:`summarize` the figures over a set of episodes,
named as :data:`SUMMARY_NAMES`.

Per episode:

==========================  ==================================================================
``return``                  sum over the episode's steps of the reward (the mean over followers);
                            not in a Recording, which has no rewards
``length``                  steps in the episode
``success``                 every follower in formation at the end, and no collision
``collision``               any two bodies overlapped (distance < 2 body radii): a failure
``body_collisions``         number of entries of a pair into overlap
``clearance_detections``    number of entries of a pair into clearance contact (< 2 clearance radii)
``avoidance_switches``      number of entries of a follower into an avoidance mode (l-phi, l-l,
                            yield); ``None`` in a row where the policy has no modes
``min_pair_distance_m``     least distance between any two robot centres
``time_to_formation_s``     first time after which every follower stays within the formation
                            tolerance of its slot to the end; NaN (a row: ``None``) if not in
                            formation at the end
``final_formation_error_m`` mean distance of the followers to their slots at the end
``control_total_variation`` sum over followers and steps of ``|dv| + |domega|`` (m/s and rad/s
                            added as numbers), from rest: the paper's smoothness
``path_length_m``           sum of the followers' path lengths
==========================  ==================================================================

Over a set of episodes (:func:`summarize`): ``episodes`` (their number),
``success_rate``, ``collision_rate``, ``formation_rate`` (the share that ended
in formation), ``mean_return``, ``mean_time_to_formation_s`` (over the episodes
that ended in formation; ``None`` if none did), ``mean_final_formation_error_m``,
``mean_control_total_variation``, ``mean_avoidance_switches``,
``mean_clearance_detections`` and ``min_pair_distance_m`` (the least over all
episodes). A figure whose per-episode value is missing for any episode (no
rewards in a Recording, no modes for a learned policy) is ``None``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .fleet import Scenario
from .geometry import pairwise_distances, upper_pairs
from .kinematics import compose, wrap_angle
from .modes import is_avoiding
from .recording import Recording

if TYPE_CHECKING:
    from .task import FormationTask

__all__ = ["episode_metrics", "formation_errors", "EpisodeTally", "episode_rows", "summarize", "METRIC_NAMES",
           "SUMMARY_NAMES"]

METRIC_NAMES = (
    "return", "length", "success", "collision", "body_collisions", "clearance_detections", "avoidance_switches",
    "min_pair_distance_m", "time_to_formation_s", "final_formation_error_m", "control_total_variation",
    "path_length_m",
)

SUMMARY_NAMES = (
    "episodes", "success_rate", "collision_rate", "formation_rate", "mean_return", "mean_time_to_formation_s",
    "mean_final_formation_error_m", "mean_control_total_variation", "mean_avoidance_switches",
    "mean_clearance_detections", "min_pair_distance_m",
)

_BOOL_METRICS = ("success", "collision")
_INT_METRICS = ("length", "body_collisions", "clearance_detections", "avoidance_switches")


def _entries(active: np.ndarray) -> np.ndarray:
    """Count rising edges along axis 0 (a state active at the first sample counts once)."""
    rising = active[1:] & ~active[:-1]
    return active[0].astype(int) + rising.sum(axis=0)


def formation_errors(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Position error ``(T+1, B, N)`` in metres and heading error in radians of each follower to its slot."""
    leader = rec.pose[:, :, 0]
    scenario = Scenario(rec.config)
    key = rec.variant[:, None] * rec.config.n_followers + rec.slot_of  # rows of the scenario's slot tables
    slot_xy = compose(leader[:, :, None, :], scenario.slot_table[key][None])
    follower = rec.pose[:, :, 1:]
    pos_err = np.linalg.norm(follower[..., :2] - slot_xy, axis=-1)
    # Against each slot reference's heading (core.slot_reference), the leader's on a straight path.
    reference = scenario.slot_reference
    steps = np.arange(rec.pose.shape[0])[:, None, None]
    alpha = reference.rows(np.dtype(float))[0].take(reference.flat_index(key[None], steps))
    head_err = np.abs(wrap_angle(follower[..., 2] - leader[:, :, None, 2] - alpha))
    return pos_err, head_err


def episode_metrics(rec: Recording) -> dict[str, np.ndarray]:
    """Every metric of :data:`METRIC_NAMES` but ``return`` (no rewards recorded), for each episode of ``rec``."""
    cfg = rec.config
    i, j = upper_pairs(cfg.n_robots)
    dist = pairwise_distances(rec.pose[..., :2])[..., i, j]  # (T+1, B, pairs)
    touching = dist < 2.0 * cfg.body_radius_m
    detected = dist < 2.0 * cfg.clearance_radius_m
    avoiding = is_avoiding(rec.mode)
    mode_changed = np.concatenate((np.ones_like(rec.mode[:1], dtype=bool), rec.mode[1:] != rec.mode[:-1]))
    pos_err, head_err = formation_errors(rec)
    ok = ((pos_err < cfg.formation_tolerance_m) & (head_err < cfg.formation_tolerance_rad)).all(axis=-1)
    stays = np.flip(np.logical_and.accumulate(np.flip(ok, 0), axis=0), 0)  # ok from t to the end
    reached = stays.any(axis=0)
    first = np.argmax(stays, axis=0)
    cmd = np.concatenate((np.zeros_like(rec.command[:1]), rec.command))
    steps = np.linalg.norm(np.diff(rec.pose[:, :, 1:, :2], axis=0), axis=-1)
    collision = touching.any(axis=(0, 2))
    return {
        "length": np.full(rec.pose.shape[1], rec.n_steps),
        "success": ok[-1] & ~collision,
        "collision": collision,
        "body_collisions": _entries(touching).sum(axis=-1),
        "clearance_detections": _entries(detected).sum(axis=-1),
        "avoidance_switches": (avoiding & mode_changed).sum(axis=(0, 2)),
        "min_pair_distance_m": dist.min(axis=(0, 2)),
        "time_to_formation_s": np.where(reached, first * cfg.dt_s, np.nan),
        "final_formation_error_m": pos_err[-1].mean(axis=-1),
        "control_total_variation": np.abs(np.diff(cmd, axis=0)).sum(axis=(0, 2, 3)),
        "path_length_m": steps.sum(axis=(0, 2)),
    }


class EpisodeTally:
    """The metrics of :data:`METRIC_NAMES` measured step by step on a live task, one episode per env.

    Made right after ``task.reset()`` (the episodes' first sample); :meth:`step`
    after each ``task.step()``. Env ``b``'s episode runs up to and including the
    step whose ``done[b]`` is True; the steps after it do not count, so a batch
    whose episodes end at different steps is measured as each alone. The
    definitions are :func:`episode_metrics`'s: the figures equal those of a
    :class:`~.recording.Recording` of the same episodes (tested).

    Args:
        task: the task, just reset.
        modes: whether :meth:`step` gets the followers' modes (``avoidance_switches``).
    """

    def __init__(self, task: FormationTask, modes: bool = False) -> None:
        cfg, fleet = task.config, task.fleet
        b, n = task.batch_size, cfg.n_followers
        self.task, self.modes = task, bool(modes)
        # dist_rnb[r, j] is robot r to robot j + 1: r <= j keeps each pair once.
        self._pair = (np.arange(cfg.n_robots)[:, None] <= np.arange(n)[None, :])[..., None]
        self.live = np.ones(b, dtype=bool)
        self._return = np.zeros(b)
        self._length = np.zeros(b, dtype=np.int64)
        self._tv = np.zeros(b)
        self._path = np.zeros(b)
        self._switches = np.zeros(b, dtype=np.int64)
        self._min_dist = task.min_dist_m.min(axis=1).astype(np.float64)
        self._touching, self._detected = self._contacts()
        self._bodies = self._touching.sum(axis=(0, 1))
        self._clearances = self._detected.sum(axis=(0, 1))
        self._prev_cmd = np.zeros((b, n, 2))
        self._prev_xy = fleet.pose[:, 1:, :2].copy()
        self._prev_mode = np.full((b, n), -1)
        self._final: dict[str, np.ndarray] = {
            "success": np.zeros(b, dtype=bool), "collision": np.zeros(b, dtype=bool),
            "time_to_formation_s": np.full(b, np.nan), "final_formation_error_m": np.full(b, np.nan),
        }

    def _contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """Pairs ``(R, N, B)`` in body overlap and in clearance contact now."""
        cfg, dist = self.task.config, self.task.fleet.dist_rnb
        return (dist < 2.0 * cfg.body_radius_m) & self._pair, (dist < 2.0 * cfg.clearance_radius_m) & self._pair

    def step(self, reward: np.ndarray, done: np.ndarray, mode: np.ndarray | None = None) -> None:
        """Count the step just taken: ``reward`` ``(B,)`` each env's, ``done`` ``(B,)`` bool, ``mode`` ``(B, N)``.

        ``mode`` is each follower's mode over the step (required with ``modes``).
        """
        task, live = self.task, self.live
        fleet = task.fleet
        self._return += np.where(live, reward, 0.0)
        self._length += live
        cmd = fleet.command[:, 1:]
        self._tv += np.where(live, np.abs(cmd - self._prev_cmd).sum(axis=(1, 2)), 0.0)
        self._prev_cmd = cmd.copy()
        xy = fleet.pose[:, 1:, :2]
        self._path += np.where(live, np.linalg.norm(xy - self._prev_xy, axis=-1).sum(axis=1), 0.0)
        self._prev_xy = xy.copy()
        if self.modes:
            if mode is None:
                raise ValueError("mode: this tally counts avoidance switches and needs each step's modes")
            mode = np.asarray(mode)
            self._switches += np.where(live, (is_avoiding(mode) & (mode != self._prev_mode)).sum(axis=1), 0)
            self._prev_mode = mode.copy()
        self._min_dist = np.where(live, np.minimum(self._min_dist, task.min_dist_m.min(axis=1)), self._min_dist)
        touching, detected = self._contacts()
        self._bodies += np.where(live, (touching & ~self._touching).sum(axis=(0, 1)), 0)
        self._clearances += np.where(live, (detected & ~self._detected).sum(axis=(0, 1)), 0)
        self._touching, self._detected = touching, detected
        ended = np.flatnonzero(live & np.asarray(done, dtype=bool))
        if len(ended):
            info = task.episode_info(ended)
            self._final["success"][ended] = info["success"]
            self._final["collision"][ended] = info["collided"]
            self._final["time_to_formation_s"][ended] = np.where(info["formation_reached"],
                                                                 info["time_to_formation_s"], np.nan)
            self._final["final_formation_error_m"][ended] = info["mean_formation_error_m"]
        self.live = live & ~np.asarray(done, dtype=bool)

    def metrics(self) -> dict[str, np.ndarray]:
        """The columns of :data:`METRIC_NAMES` once every episode ended (``avoidance_switches`` with ``modes``)."""
        if self.live.any():
            raise RuntimeError(f"episodes {np.flatnonzero(self.live).tolist()} have not ended")
        out = {
            "return": self._return.copy(), "length": self._length.copy(),
            "success": self._final["success"].copy(), "collision": self._final["collision"].copy(),
            "body_collisions": self._bodies.copy(), "clearance_detections": self._clearances.copy(),
            "avoidance_switches": self._switches.copy(), "min_pair_distance_m": self._min_dist.copy(),
            "time_to_formation_s": self._final["time_to_formation_s"].copy(),
            "final_formation_error_m": self._final["final_formation_error_m"].copy(),
            "control_total_variation": self._tv.copy(), "path_length_m": self._path.copy(),
        }
        if not self.modes:
            del out["avoidance_switches"]
        return out


def episode_rows(metrics: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    """Per-episode columns (:func:`episode_metrics`'s) as JSON-ready rows, keyed in :data:`METRIC_NAMES` order.

    Python bools, ints and floats; a missing column is ``None`` in every row, and
    ``time_to_formation_s`` is ``None`` where the formation was not reached.
    """
    n = len(next(iter(metrics.values())))
    rows: list[dict[str, Any]] = [{} for _ in range(n)]
    for name in METRIC_NAMES:
        column = metrics.get(name)
        if column is None:
            values: list[Any] = [None] * n
        elif name in _BOOL_METRICS:
            values = [bool(v) for v in column]
        elif name in _INT_METRICS:
            values = [int(v) for v in column]
        else:
            values = [None if name == "time_to_formation_s" and not np.isfinite(v) else float(v) for v in column]
        for row, value in zip(rows, values):
            row[name] = value
    return rows


def _column(episodes: Mapping[str, Any] | Sequence[Mapping[str, Any]], name: str) -> np.ndarray | None:
    """One metric over the episodes as float64, or ``None`` where any episode lacks it."""
    if isinstance(episodes, Mapping):
        values = episodes.get(name)
        if values is None:
            return None
    else:
        values = [row.get(name) for row in episodes]
    if name == "time_to_formation_s":
        return np.array([np.nan if v is None else v for v in values], dtype=float)
    if any(v is None for v in values):
        return None
    return np.asarray(values, dtype=float)


def summarize(episodes: Mapping[str, np.ndarray] | Sequence[Mapping[str, Any]]) -> dict[str, int | float | None]:
    """The figures of :data:`SUMMARY_NAMES` over a set of episodes.

    ``episodes`` are per-episode columns (:func:`episode_metrics`,
    :meth:`EpisodeTally.metrics`) or rows (:func:`episode_rows`, the
    evaluators' ``"episodes"``). Rates and means are over all episodes, but
    ``mean_time_to_formation_s`` is over those that reached the formation
    (their share is ``formation_rate``) and ``min_pair_distance_m`` is the
    least over all episodes; a figure some episode lacks is ``None``.
    """
    ttf = _column(episodes, "time_to_formation_s")
    if ttf is None or len(ttf) == 0:
        raise ValueError("episodes: summarize needs at least one episode with time_to_formation_s")
    reached = np.isfinite(ttf)

    def mean(name: str) -> float | None:
        column = _column(episodes, name)
        return None if column is None else float(np.mean(column))

    least = _column(episodes, "min_pair_distance_m")
    return {
        "episodes": int(len(ttf)),
        "success_rate": mean("success"),
        "collision_rate": mean("collision"),
        "formation_rate": float(np.mean(reached)),
        "mean_return": mean("return"),
        "mean_time_to_formation_s": float(np.mean(ttf[reached])) if reached.any() else None,
        "mean_final_formation_error_m": mean("final_formation_error_m"),
        "mean_control_total_variation": mean("control_total_variation"),
        "mean_avoidance_switches": mean("avoidance_switches"),
        "mean_clearance_detections": mean("clearance_detections"),
        "min_pair_distance_m": None if least is None else float(np.min(least)),
    }
