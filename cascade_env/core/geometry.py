"""Collision geometry: pairwise distances, body collisions and clearance detections.

Every robot has a body radius (bodies overlapping is a collision, a failure) and
a clearance radius (the paper's circles: two circles touching is a detection,
which makes the lower-priority robot avoid, and is not a failure). The pairwise
distance matrix is exact and costs O(N^2) per fleet; see the README for the
fleet sizes up to which this stays below the controllers' cost.
"""

from __future__ import annotations

import numpy as np

__all__ = ["pairwise_distances", "upper_pairs"]


def pairwise_distances(position_xy: np.ndarray) -> np.ndarray:
    """Distances ``(..., R, R)`` between all robots of ``position_xy`` ``(..., R, 2)``; ``inf`` on the diagonal."""
    diff = position_xy[..., :, None, :] - position_xy[..., None, :, :]
    dist = np.sqrt(np.einsum("...k,...k->...", diff, diff))
    r = position_xy.shape[-2]
    dist[..., np.arange(r), np.arange(r)] = np.inf
    return dist


def upper_pairs(n_robots: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i, j)`` with ``i < j``: each unordered pair once."""
    return np.triu_indices(n_robots, k=1)
