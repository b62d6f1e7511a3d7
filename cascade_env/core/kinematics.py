"""Unicycle kinematics (paper eq. 1) under zero-order hold, on arrays of any leading shape.

Poses are ``(..., 3)`` arrays ``(x_m, y_m, theta_rad)``; commands are ``(..., 2)``
arrays ``(v_m_s, omega_rad_s)``. Angles are wrapped to ``(-pi, pi]``.
"""

from __future__ import annotations

import numpy as np

from ._numpy import as_float

__all__ = ["wrap_angle", "unicycle_arc", "unicycle_step", "into_frame", "heading_difference", "to_local",
           "compose"]

_TWO_PI = 2.0 * np.pi
_INV_TWO_PI = 1.0 / _TWO_PI


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to ``(-pi, pi]`` (the convention of docs/control.md).

    Rounding to the nearest turn, then folding the two edges, costs a fraction of
    ``np.mod``'s float modulo on the hot paths; the error is a few ulp of the
    input (1e-14 rad at 50 rad).
    """
    angle = as_float(angle_rad)
    wrapped = np.multiply(angle, _INV_TWO_PI, out=np.empty_like(angle))
    np.rint(wrapped, out=wrapped)
    wrapped *= -_TWO_PI
    wrapped += angle
    # The edges, in place where they occur (np.where would compute both branches whole),
    # and only when one does: two reductions cost less than the two masked passes.
    if wrapped.size and (wrapped.max() > np.pi or wrapped.min() <= -np.pi):
        np.subtract(wrapped, _TWO_PI, out=wrapped, where=wrapped > np.pi)
        np.add(wrapped, _TWO_PI, out=wrapped, where=wrapped <= -np.pi)
    return wrapped


def unicycle_arc(x_m: np.ndarray, y_m: np.ndarray, theta_rad: np.ndarray, v_m_s: np.ndarray,
                 omega_rad_s: np.ndarray, dt_s: float, cos_theta: np.ndarray | None = None,
                 sin_theta: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Advance unicycles by ``dt_s`` with ``(v, omega)`` held constant: the exact arc, one array per coordinate.

    The chord of an arc of turn ``dtheta = omega dt`` has length
    ``v dt sin(h) / h`` with ``h = dtheta / 2`` and points along the mid-step
    heading ``theta + h``. Its direction comes from the heading's own cosine and
    sine by the angle-addition formulas, and one more rotation by ``h`` gives the
    new heading's, so a caller that carries them (the fleet does) spends its
    trigonometry on the small angle ``h`` alone. There is no branch at
    ``omega = 0`` (``sin(h) / h = 1`` there), so the non-slip constraint (paper
    eq. 2) holds at every sample to rounding error, which Euler does not.

    Args:
        x_m, y_m, theta_rad: positions and headings, arrays of one shape.
        v_m_s, omega_rad_s: the commands, broadcastable to it.
        dt_s: hold time in seconds.
        cos_theta, sin_theta: ``cos`` and ``sin`` of ``theta_rad`` if the caller has them.

    Returns:
        ``(x, y, theta, cos_theta, sin_theta)`` after the step, the heading wrapped
        to ``(-pi, pi]``; the cosine and sine, carried by rotation, agree with
        ``np.cos(theta)``, ``np.sin(theta)`` to a few ulp per step.
    """
    dtheta = omega_rad_s * dt_s
    half = 0.5 * dtheta
    sin_half, cos_half = np.sin(half), np.cos(half)
    sinc_half = np.divide(sin_half, half, out=np.ones_like(half), where=half != 0.0)
    c = np.cos(theta_rad) if cos_theta is None else cos_theta
    s = np.sin(theta_rad) if sin_theta is None else sin_theta
    c_mid = c * cos_half - s * sin_half
    s_mid = s * cos_half + c * sin_half
    chord = v_m_s * dt_s * sinc_half
    x = x_m + chord * c_mid
    y = y_m + chord * s_mid
    cos_next = c_mid * cos_half - s_mid * sin_half
    sin_next = s_mid * cos_half + c_mid * sin_half
    return x, y, wrap_angle(theta_rad + dtheta), cos_next, sin_next


def unicycle_step(pose: np.ndarray, command: np.ndarray, dt_s: float) -> np.ndarray:
    """:func:`unicycle_arc` on poses ``(..., 3)`` ``(x_m, y_m, theta_rad)`` and commands ``(..., 2)`` ``(v, omega)``.

    Returns new ``(..., 3)`` poses with the heading wrapped to ``(-pi, pi]``.
    """
    pose, command = np.asarray(pose, dtype=float), np.asarray(command, dtype=float)
    x, y, theta, _, _ = unicycle_arc(pose[..., 0], pose[..., 1], pose[..., 2], command[..., 0], command[..., 1], dt_s)
    out = np.empty(np.broadcast_shapes(pose.shape, command.shape[:-1] + (3,)))
    out[..., 0], out[..., 1], out[..., 2] = x, y, theta
    return out


def into_frame(dx: np.ndarray, dy: np.ndarray, cos_theta: np.ndarray, sin_theta: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """A world offset ``(dx, dy)`` in the frame of heading ``theta`` (given by its cos and sin), per coordinate."""
    return cos_theta * dx + sin_theta * dy, -sin_theta * dx + cos_theta * dy


def heading_difference(cos_a: np.ndarray, sin_a: np.ndarray, cos_b: np.ndarray, sin_b: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """``(sin(a - b), cos(a - b))`` from the headings' own cosines and sines: no new trigonometry."""
    return sin_a * cos_b - cos_a * sin_b, cos_a * cos_b + sin_a * sin_b


def to_local(points_xy: np.ndarray, frame_pose: np.ndarray) -> np.ndarray:
    """Express world points ``(..., 2)`` in the frame of ``frame_pose`` ``(..., 3)``."""
    dx = points_xy[..., 0] - frame_pose[..., 0]
    dy = points_xy[..., 1] - frame_pose[..., 1]
    return np.stack(into_frame(dx, dy, np.cos(frame_pose[..., 2]), np.sin(frame_pose[..., 2])), axis=-1)


def compose(frame_pose: np.ndarray, offset_xy: np.ndarray, cos_theta: np.ndarray | None = None,
            sin_theta: np.ndarray | None = None) -> np.ndarray:
    """World position of an ``offset_xy`` ``(..., 2)`` given in the frame ``frame_pose``.

    ``cos_theta``, ``sin_theta``: of the frame's heading, if the caller has them.
    """
    c = np.cos(frame_pose[..., 2]) if cos_theta is None else cos_theta
    s = np.sin(frame_pose[..., 2]) if sin_theta is None else sin_theta
    ox, oy = offset_xy[..., 0], offset_xy[..., 1]
    return np.stack(
        (frame_pose[..., 0] + c * ox - s * oy, frame_pose[..., 1] + s * ox + c * oy), axis=-1
    )
