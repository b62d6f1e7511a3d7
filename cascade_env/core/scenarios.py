"""Named scenarios."""

from __future__ import annotations

import numpy as np

from .config import CascadeFormationConfig
from .fleet import Scenario

__all__ = ["PAPER_INITIAL_POSES", "paper_config", "paper_initial_poses"]

#: The paper's Fig. 1 case: leader plus four followers, the two-by-two formation,
#: followers F1..F4 placed (x_m, y_m, heading_deg in the leader's initial frame) so
#: that with the fixed assignment F_i -> slot i the hybrid strategy meets several
#: conflicts near the goal and VR-only tracking collides. Chosen from seeded draws
#: of the default initial distribution, rounded to 0.1 m and 5 degrees.
PAPER_INITIAL_POSES = (
    (-4.1, 2.6, -175.0),
    (-3.0, 0.3, -165.0),
    (-1.9, 0.8, 35.0),
    (-2.6, -2.1, 65.0),
)


def paper_config(**overrides) -> CascadeFormationConfig:
    """The paper's Figs. 1, 2 and 5: four followers, two columns of two, a straight leader."""
    base = dict(n_followers=4, formation="paper", trajectory="straight")
    base.update(overrides)
    return CascadeFormationConfig(**base)


def paper_initial_poses(scenario: Scenario) -> np.ndarray:
    """:data:`PAPER_INITIAL_POSES` as world poses ``(1, 4, 3)`` for ``scenario``."""
    local = np.array(PAPER_INITIAL_POSES, dtype=float)
    local[:, 2] = np.radians(local[:, 2])
    return scenario.to_world(local)[None]
