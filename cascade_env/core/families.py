"""Names of the procedural families: ``"<family>:<seed>"``, one member per seed.

The formation family ``random`` (:func:`~cascade_env.core.formations.random_formation`)
and the path family ``turns`` (:class:`~cascade_env.core.trajectories.RandomTurns`)
name their members so; this module reads such a name back.
"""

from __future__ import annotations

__all__ = ["SEED_MAX", "family_seed", "member_name"]

#: The largest seed a member's name takes.
SEED_MAX = 2**31 - 1


def member_name(family: str, seed: int) -> str:
    """``"<family>:<seed>"``."""
    return f"{family}:{int(seed)}"


def family_seed(name: object, family: str) -> int | None:
    """The seed of ``"<family>:<seed>"`` (a plain decimal integer in ``[0, SEED_MAX]``), else ``None``."""
    if not isinstance(name, str) or not name.startswith(family + ":"):
        return None
    digits = name[len(family) + 1:]
    if not digits.isdigit() or digits != str(int(digits)) or int(digits) > SEED_MAX:
        return None
    return int(digits)
