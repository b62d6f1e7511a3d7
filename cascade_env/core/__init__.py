"""The numpy simulation core: kinematics, leader trajectories, formations, geometry, metrics."""

from .config import CascadeFormationConfig
from .fleet import Fleet, Scenario, assign_slots
from .formations import FORMATIONS, Platoons, decompose_platoons, formation_slots
from .kinematics import unicycle_step, wrap_angle
from .metrics import METRIC_NAMES, episode_metrics, summarize
from .recording import Recording, simulate
from .trajectories import LeaderPlan, make_trajectory

__all__ = [
    "CascadeFormationConfig", "Fleet", "Scenario", "assign_slots", "FORMATIONS", "Platoons", "decompose_platoons",
    "formation_slots", "unicycle_step", "wrap_angle", "METRIC_NAMES", "episode_metrics", "summarize", "Recording",
    "simulate", "LeaderPlan", "make_trajectory",
]
