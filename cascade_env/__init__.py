"""cascade-formation: cascade formation control of nonholonomic robots as a multi-agent environment.

``import cascade_env`` registers ``CascadeFormation-v0`` with Gymnasium.
"""

import gymnasium as _gym

from .core import CascadeFormationConfig, Fleet, Scenario, simulate
from .core.task import FormationTask

__version__ = "0.1.0"

ENV_ID = "CascadeFormation-v0"
if ENV_ID not in _gym.registry:
    # No TimeLimit: the envs truncate at their config's max_steps themselves, whatever it is
    # (a registered limit would cut a longer max_steps short, and make_vec would do so silently).
    _gym.register(
        id=ENV_ID,
        entry_point="cascade_env.gym_env:CascadeFormationEnv",
        vector_entry_point="cascade_env.vector:CascadeFormationVectorEnv",
        max_episode_steps=None,
    )


def parallel_env(*args, **kwargs):
    """The PettingZoo parallel env ``cascade_formation_v0.parallel_env``."""
    from .cascade_formation_v0 import parallel_env as _parallel_env

    return _parallel_env(*args, **kwargs)


__all__ = ["CascadeFormationConfig", "Fleet", "FormationTask", "Scenario", "simulate", "parallel_env", "ENV_ID",
           "__version__"]
