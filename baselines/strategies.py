"""Formation strategies, batched over ``(envs, followers)``: VR-only, hybrid, cascade; and the registry by name.

The strategies are split by concern: the per-follower state (:mod:`baselines.state`),
the base and its ``act()`` phases (:mod:`baselines.formation`), the slot-holding law
(:mod:`baselines.tracking`), the safety layer and deadlock breakers
(:mod:`baselines.safety`) and the cascade (:mod:`baselines.cascade`). Every public
name stays importable from here.
"""

from __future__ import annotations

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.modes import AVOIDANCE_MODES, Mode

from .cascade import CascadeStrategy
from .formation import FormationStrategy

__all__ = ["Mode", "AVOIDANCE_MODES", "FormationStrategy", "VROnlyStrategy", "HybridStrategy", "CascadeStrategy",
           "STRATEGIES", "make_strategy"]


class VROnlyStrategy(FormationStrategy):
    """Every follower VR-tracks its slot behind the leader; no detection, no avoidance (the lower bound)."""

    name = "vr"

    def __init__(self, config: CascadeFormationConfig, **kwargs) -> None:
        super().__init__(config, avoidance=False, **kwargs)


class HybridStrategy(FormationStrategy):
    """The earlier hybrid strategy (paper refs. [2], [4]): VR tracking + l-phi + l-l.

    Every follower VR-tracks its slot behind the leader. When its clearance
    circle touches that of higher-priority robots it switches to l-phi about the
    nearest one, or l-l about the two nearest, steering toward the side of its
    goal, and back to VR once the circles are apart again.
    """

    name = "hybrid"


STRATEGIES = {"vr": VROnlyStrategy, "hybrid": HybridStrategy, "cascade": CascadeStrategy}


def make_strategy(name: str, config: CascadeFormationConfig, **kwargs) -> FormationStrategy:
    """A strategy by name: ``vr``, ``hybrid`` or ``cascade``."""
    if name not in STRATEGIES:
        raise ValueError(f"strategy must be one of {sorted(STRATEGIES)}, got {name!r}")
    return STRATEGIES[name](config, **kwargs)
