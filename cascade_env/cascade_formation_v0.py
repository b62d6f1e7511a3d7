"""The earlier version of the PettingZoo env (``cascade_formation_v0``), kept to reproduce its results.

``cascade_formation_v1`` with :data:`cascade_env.V0_FIELDS` as its defaults: each
platoon re-ordered by index after the least-squares slot assignment
(``slot_assignment="optimal"``). A keyword of the same name still overrides it, and a
``config`` given takes these fields, as ``gym.make("CascadeFormation-v0", config=...)``
does. New work uses ``cascade_formation_v1``.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec

from . import V0_FIELDS
from . import cascade_formation_v1 as _v1
from .core.config import CascadeFormationConfig

__all__ = ["env", "parallel_env", "raw_env"]


class raw_env(_v1.raw_env):
    """:class:`cascade_env.cascade_formation_v1.raw_env` with v0's defaults (:data:`cascade_env.V0_FIELDS`)."""

    metadata = {**_v1.raw_env.metadata, "name": "cascade_formation_v0"}

    def __init__(self, config: CascadeFormationConfig | None = None, render_mode: str | None = None,
                 max_cycles: int | None = None, **kwargs: Any) -> None:
        super().__init__(config, render_mode, max_cycles, **{**V0_FIELDS, **kwargs})


def parallel_env(*args: Any, **kwargs: Any) -> raw_env:
    """The v0 parallel env: :func:`cascade_env.cascade_formation_v1.parallel_env`'s arguments, v0's defaults."""
    return raw_env(*args, **kwargs)


def env(*args: Any, **kwargs: Any):
    """The v0 AEC view: ``parallel_to_aec`` of :func:`parallel_env`."""
    return parallel_to_aec(raw_env(*args, **kwargs))
