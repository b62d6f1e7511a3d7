"""cascade-formation: cascade formation control of nonholonomic robots as a multi-agent environment."""

from .core import CascadeFormationConfig, Fleet, Scenario, simulate

__version__ = "0.1.0"
__all__ = ["CascadeFormationConfig", "Fleet", "Scenario", "simulate", "__version__"]
