"""Unicycle kinematics (paper eq. 1) under zero-order hold, on arrays of any leading shape.

Poses are ``(..., 3)`` arrays ``(x_m, y_m, theta_rad)``; commands are ``(..., 2)``
arrays ``(v_m_s, omega_rad_s)``. Angles are wrapped to ``(-pi, pi]``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["wrap_angle", "unicycle_step", "heading_vector", "to_local", "compose"]

_TWO_PI = 2.0 * np.pi
_INV_TWO_PI = 1.0 / _TWO_PI


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to ``(-pi, pi]`` (the convention of CONTROL_NOTES.md).

    Rounding to the nearest turn, then folding the two edges, costs a fraction of
    ``np.mod``'s float modulo on the hot paths; the error is a few ulp of the
    input (1e-14 rad at 50 rad).
    """
    angle = np.asarray(angle_rad, dtype=float)
    wrapped = angle - _TWO_PI * np.rint(angle * _INV_TWO_PI)
    wrapped = np.where(wrapped > np.pi, wrapped - _TWO_PI, wrapped)
    return np.where(wrapped <= -np.pi, wrapped + _TWO_PI, wrapped)


def heading_vector(theta_rad: np.ndarray) -> np.ndarray:
    """``e(theta) = (cos theta, sin theta)`` with a trailing axis of 2."""
    return np.stack((np.cos(theta_rad), np.sin(theta_rad)), axis=-1)


def unicycle_step(pose: np.ndarray, command: np.ndarray, dt_s: float, cos_theta: np.ndarray | None = None,
                  sin_theta: np.ndarray | None = None) -> np.ndarray:
    """Advance unicycles by ``dt_s`` with ``(v, omega)`` held constant: the exact arc.

    The chord of an arc of turn ``dtheta = omega dt`` has length
    ``v dt sin(h) / h`` with ``h = dtheta / 2`` and points along the mid-step
    heading ``theta + h``. Its direction comes from the heading's own cosine and
    sine by the angle-addition formulas, so a caller that holds them (the fleet
    does) spends its trigonometry on ``h`` alone. There is no branch at
    ``omega = 0`` (``sin(h) / h = 1`` there), so the non-slip constraint (paper
    eq. 2) holds at every sample to rounding error, which Euler does not.

    Args:
        pose: ``(..., 3)`` poses ``(x_m, y_m, theta_rad)``.
        command: ``(..., 2)`` commands ``(v_m_s, omega_rad_s)``, broadcastable to ``pose``.
        dt_s: hold time in seconds.
        cos_theta, sin_theta: ``cos`` and ``sin`` of ``pose[..., 2]`` if the caller has them.

    Returns:
        New ``(..., 3)`` poses with the heading wrapped to ``(-pi, pi]``.
    """
    theta = pose[..., 2]
    v = command[..., 0]
    dtheta = command[..., 1] * dt_s
    half = 0.5 * dtheta
    sin_half, cos_half = np.sin(half), np.cos(half)
    sinc_half = np.divide(sin_half, half, out=np.ones(np.shape(half)), where=half != 0.0)
    c = np.cos(theta) if cos_theta is None else cos_theta
    s = np.sin(theta) if sin_theta is None else sin_theta
    chord = v * dt_s * sinc_half
    out = np.empty(np.broadcast_shapes(pose.shape, command.shape[:-1] + (3,)))
    out[..., 0] = pose[..., 0] + chord * (c * cos_half - s * sin_half)
    out[..., 1] = pose[..., 1] + chord * (s * cos_half + c * sin_half)
    out[..., 2] = wrap_angle(theta + dtheta)
    return out


def to_local(points_xy: np.ndarray, frame_pose: np.ndarray) -> np.ndarray:
    """Express world points ``(..., 2)`` in the frame of ``frame_pose`` ``(..., 3)``."""
    dx = points_xy[..., 0] - frame_pose[..., 0]
    dy = points_xy[..., 1] - frame_pose[..., 1]
    c, s = np.cos(frame_pose[..., 2]), np.sin(frame_pose[..., 2])
    return np.stack((c * dx + s * dy, -s * dx + c * dy), axis=-1)


def compose(frame_pose: np.ndarray, offset_xy: np.ndarray) -> np.ndarray:
    """World position of an ``offset_xy`` ``(..., 2)`` given in the frame ``frame_pose``."""
    c, s = np.cos(frame_pose[..., 2]), np.sin(frame_pose[..., 2])
    ox, oy = offset_xy[..., 0], offset_xy[..., 1]
    return np.stack(
        (frame_pose[..., 0] + c * ox - s * oy, frame_pose[..., 1] + s * ox + c * oy), axis=-1
    )
