"""Episode metrics from a recorded run, vectorized over the batch.

Every function returns one value per episode, shape ``(B,)``. Definitions:

==========================  ==================================================================
``collision``               any two bodies overlapped (distance < 2 body radii): a failure
``body_collisions``         number of entries of a pair into overlap
``clearance_detections``    number of entries of a pair into clearance contact (< 2 clearance radii)
``avoidance_switches``      number of entries of a follower into an avoidance mode (l-phi, l-l, yield)
``min_pair_distance_m``     least distance between any two robot centres
``time_to_formation_s``     first time after which every follower stays within the formation
                            tolerance of its slot to the end; NaN if not in formation at the end
``final_formation_error_m`` mean distance of the followers to their slots at the end
``control_total_variation`` sum over followers and steps of ``|dv| + |domega|`` (m/s and rad/s
                            added as numbers), from rest: the paper's smoothness
``path_length_m``           sum of the followers' path lengths
==========================  ==================================================================
"""

from __future__ import annotations

import numpy as np

from .fleet import Scenario
from .geometry import pairwise_distances, upper_pairs
from .kinematics import compose, wrap_angle
from .modes import is_avoiding
from .recording import Recording

__all__ = ["episode_metrics", "formation_errors", "summarize", "METRIC_NAMES"]

METRIC_NAMES = (
    "collision", "body_collisions", "clearance_detections", "avoidance_switches", "min_pair_distance_m",
    "time_to_formation_s", "final_formation_error_m", "control_total_variation", "path_length_m",
)


def _entries(active: np.ndarray) -> np.ndarray:
    """Count rising edges along axis 0 (a state active at the first sample counts once)."""
    rising = active[1:] & ~active[:-1]
    return active[0].astype(int) + rising.sum(axis=0)


def formation_errors(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Position error ``(T+1, B, N)`` in metres and heading error in radians of each follower to its slot."""
    leader = rec.pose[:, :, 0]
    slot_xy = compose(leader[:, :, None, :], rec.config.slots[rec.slot_of][None])
    follower = rec.pose[:, :, 1:]
    pos_err = np.linalg.norm(follower[..., :2] - slot_xy, axis=-1)
    # Against each slot reference's heading (core.slot_reference), the leader's on a straight path.
    reference = Scenario(rec.config).slot_reference
    steps = np.arange(rec.pose.shape[0])[:, None, None]
    alpha = reference.rows(np.dtype(float))[0].take(reference.flat_index(rec.slot_of[None], steps))
    head_err = np.abs(wrap_angle(follower[..., 2] - leader[:, :, None, 2] - alpha))
    return pos_err, head_err


def episode_metrics(rec: Recording) -> dict[str, np.ndarray]:
    """All metrics of :data:`METRIC_NAMES` for each episode of ``rec``."""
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
    return {
        "collision": touching.any(axis=(0, 2)),
        "body_collisions": _entries(touching).sum(axis=-1),
        "clearance_detections": _entries(detected).sum(axis=-1),
        "avoidance_switches": (avoiding & mode_changed).sum(axis=(0, 2)),
        "min_pair_distance_m": dist.min(axis=(0, 2)),
        "time_to_formation_s": np.where(reached, first * cfg.dt_s, np.nan),
        "final_formation_error_m": pos_err[-1].mean(axis=-1),
        "control_total_variation": np.abs(np.diff(cmd, axis=0)).sum(axis=(0, 2, 3)),
        "path_length_m": steps.sum(axis=(0, 2)),
    }


def summarize(metrics: dict[str, np.ndarray]) -> dict[str, float | None]:
    """Figures over a set of episodes, as the reproduction table prints them.

    Rates and means are over all episodes, but ``mean_time_to_formation_s`` is over
    those that reached the formation (their share is ``formation_rate``) and
    ``min_pair_distance_m`` is the least over all episodes.
    """
    ttf = metrics["time_to_formation_s"]
    reached = np.isfinite(ttf)
    return {
        "episodes": int(len(ttf)),
        "collision_rate": float(np.mean(metrics["collision"])),
        "mean_avoidance_switches": float(np.mean(metrics["avoidance_switches"])),
        "mean_clearance_detections": float(np.mean(metrics["clearance_detections"])),
        "min_pair_distance_m": float(np.min(metrics["min_pair_distance_m"])),
        "formation_rate": float(np.mean(reached)),
        "mean_time_to_formation_s": float(np.mean(ttf[reached])) if reached.any() else None,
        "final_formation_error_m": float(np.mean(metrics["final_formation_error_m"])),
        "control_total_variation": float(np.mean(metrics["control_total_variation"])),
    }
