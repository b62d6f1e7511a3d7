"""Small numpy helpers of the hot paths.

``clip`` is numpy's ``clip`` ufunc, called directly: ``np.clip`` wraps it in a few
layers of Python, a few microseconds a call, which the per-step path of a batch
of one pays several times over.
"""

import numpy as np

try:
    from numpy._core.umath import clip
except ImportError:  # numpy < 2
    from numpy.core.umath import clip

__all__ = ["clip", "as_float"]


def as_float(values) -> np.ndarray:
    """``values`` as a float array: float32 stays float32 (a float32 core), anything else float64."""
    arr = np.asarray(values)
    return arr if arr.dtype == np.float32 else arr.astype(np.float64, copy=False)
