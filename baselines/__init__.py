"""Hand-designed formation controllers; cascade formation control is the expert."""

from .controllers import (
    KanayamaTracking,
    SeparationBearingControl,
    SeparationSeparationControl,
    VirtualRobotTracking,
    saturate,
)
from .state import CascadeState, FollowerState
from .strategies import (
    AVOIDANCE_MODES,
    STRATEGIES,
    CascadeStrategy,
    FormationStrategy,
    HybridStrategy,
    Mode,
    VROnlyStrategy,
    make_strategy,
)

__all__ = [
    "KanayamaTracking", "SeparationBearingControl", "SeparationSeparationControl", "VirtualRobotTracking", "saturate",
    "AVOIDANCE_MODES", "STRATEGIES", "CascadeStrategy", "FormationStrategy", "HybridStrategy", "Mode",
    "VROnlyStrategy", "make_strategy", "FollowerState", "CascadeState",
]
