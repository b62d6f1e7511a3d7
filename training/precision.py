"""The arithmetic a learner trains its policy in: float32, or bfloat16 in the policy's body.

On a CPU with bfloat16 matrix instructions (AVX-512 BF16, AMX) the policy's
matrix products take a fraction of their float32 time, and PPO's update (the
forward and backward passes over every minibatch) is where a fine-tune spends
most of its time. ``"bfloat16"`` runs the policy's *body* under
``torch.autocast("cpu", dtype=torch.bfloat16)``: the features extractor (the
attention encoder, or SB3's flatten) and the hidden layers of the actor and of
the critic (SB3's ``MlpExtractor``). Their outputs are cast back to float32, so
the heads stay float32: the action's mean, the value and the log-probabilities
PPO's ratio and GAE are made of. A value near 100 has a bfloat16 step of 0.5,
which would be noise in every advantage.

The parameters and the optimizer's state stay float32 (autocast rounds copies
of them for each product), so a model trained in bfloat16 is saved, loaded and
run exactly as any other, in float32; only its training's arithmetic differs.
Nothing here changes a saved file.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from functools import cache
from typing import Any

__all__ = ["PRECISIONS", "training_precision", "check_precision"]

#: The arithmetic of a policy's body during training: "float32" (as SB3 does), or "bfloat16" (autocast).
PRECISIONS = ("float32", "bfloat16")

# The modules of an SB3 ActorCriticPolicy that make up its body; the extractors may be one object.
_BODY = ("features_extractor", "pi_features_extractor", "vf_features_extractor", "mlp_extractor")
# Where a body module has these (SB3's MlpExtractor), they are what its forward calls; else its forward.
_BRANCHES = ("forward_actor", "forward_critic")


def check_precision(precision: Any, name: str = "train_precision") -> str:
    """``precision`` if it is one of :data:`PRECISIONS`; ValueError naming ``name`` and them otherwise."""
    if not isinstance(precision, str) or precision not in PRECISIONS:
        raise ValueError(f"{name} must be one of {list(PRECISIONS)}, got {precision!r}")
    return precision


def _autocast(method):
    import torch

    def run(self, *args, **kwargs):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = method(self, *args, **kwargs)
        return out.float()

    run.__name__, run.__doc__ = method.__name__, method.__doc__
    return run


@cache
def _bfloat16_class(cls: type) -> type:
    """A subclass of ``cls`` whose forward (or actor and critic branches) run in bfloat16 and return float32."""
    names = [n for n in _BRANCHES if hasattr(cls, n)] or ["forward"]
    return type(f"{cls.__name__}BFloat16", (cls,), {n: _autocast(getattr(cls, n)) for n in names})


@contextmanager
def training_precision(policy: Any, precision: str) -> Iterator[None]:
    """Within the block, ``policy``'s body (an SB3 ``ActorCriticPolicy``'s) computes in ``precision``.

    ``"float32"`` changes nothing. ``"bfloat16"`` gives each body module, for the
    block only, a subclass of its own class whose forward runs under CPU
    autocast and returns float32 (its ``state_dict``, and so every checkpoint
    saved meanwhile, is the same as without); the classes are restored however
    the block ends. A ``precision`` out of :data:`PRECISIONS` raises ValueError
    naming it.
    """
    check_precision(precision)
    if precision == "float32":
        yield
        return
    modules = {id(m): m for m in (getattr(policy, n, None) for n in _BODY) if m is not None}
    saved = [(m, m.__class__) for m in modules.values()]
    try:
        for module, cls in saved:
            module.__class__ = _bfloat16_class(cls)
        yield
    finally:
        for module, cls in saved:
            module.__class__ = cls
