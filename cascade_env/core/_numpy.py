"""numpy's ``clip`` ufunc, called directly.

``np.clip`` wraps it in a few layers of Python, a few microseconds a call, which
the per-step path of a batch of one pays several times over.
"""

try:
    from numpy._core.umath import clip
except ImportError:  # numpy < 2
    from numpy.core.umath import clip

__all__ = ["clip"]
