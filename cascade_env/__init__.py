"""cascade-formation: cascade formation control of nonholonomic robots as a multi-agent environment.

``import cascade_env`` registers ``CascadeFormation-v1`` with Gymnasium, and the earlier
``CascadeFormation-v0`` (the same env with :data:`V0_FIELDS` as its defaults).
"""

import gymnasium as _gym

from .core import CascadeFormationConfig, Fleet, Scenario, simulate
from .core.task import FormationTask

__version__ = "0.1.0"

ENV_ID = "CascadeFormation-v1"
# What v0 was, as v1's fields: each platoon re-ordered by index after the least-squares
# assignment, which puts followers behind others they must get past (v1: least squares alone).
V0_FIELDS = {"slot_assignment": "optimal"}
for _id, _fields in ((ENV_ID, {}), ("CascadeFormation-v0", V0_FIELDS)):
    if _id not in _gym.registry:
        # No TimeLimit: the envs truncate at their config's max_steps themselves, whatever it is
        # (a registered limit would cut a longer max_steps short, and make_vec would do so silently).
        _gym.register(
            id=_id,
            entry_point="cascade_env.gym_env:CascadeFormationEnv",
            vector_entry_point="cascade_env.vector:CascadeFormationVectorEnv",
            max_episode_steps=None,
            kwargs=dict(_fields),
        )


# PettingZoo's module layout at the top level (``parallel_env``, ``env``, ``raw_env``), as its test
# utilities take a module (``pettingzoo.test.max_cycles_test(cascade_env)``). Imported on first
# use, so that ``import cascade_env`` does not import PettingZoo.


def parallel_env(*args, **kwargs):
    """The PettingZoo parallel env ``cascade_formation_v1.parallel_env``."""
    from .cascade_formation_v1 import parallel_env as _parallel_env

    return _parallel_env(*args, **kwargs)


def env(*args, **kwargs):
    """The PettingZoo AEC env ``cascade_formation_v1.env``."""
    from .cascade_formation_v1 import env as _env

    return _env(*args, **kwargs)


def __getattr__(name: str):
    # ``raw_env`` is a class: looked up here on first access (PEP 562), then the module's own.
    if name == "raw_env":
        from .cascade_formation_v1 import raw_env

        globals()["raw_env"] = raw_env
        return raw_env
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["CascadeFormationConfig", "Fleet", "FormationTask", "Scenario", "simulate", "parallel_env", "env",
           "raw_env", "ENV_ID", "V0_FIELDS", "__version__"]
