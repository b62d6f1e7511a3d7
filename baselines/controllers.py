"""The control laws the paper builds on, vectorized over any leading shape.

Equations follow docs/control.md: ``e(a) = (cos a, sin a)``, angles
wrapped to ``(-pi, pi]``, every robot a unicycle. Each law returns ``(v, omega)``
saturated to the robot limits by :func:`saturate`, which scales both by one
factor so the commanded turning radius ``v / omega`` is kept: the geometry of
each law (an arc toward its target) survives saturation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cascade_env.core._numpy import as_float
from cascade_env.core.kinematics import wrap_angle

__all__ = [
    "saturate",
    "KanayamaTracking",
    "VirtualRobotTracking",
    "SeparationBearingControl",
    "SeparationSeparationControl",
]


def saturate(v: np.ndarray, omega: np.ndarray, v_max_m_s: float, omega_max_rad_s: float):
    """Scale ``(v, omega)`` by one factor ``max(1, |v|/v_max, |omega|/omega_max)``.

    One factor for both keeps ``v / omega``, the turning radius the law asked
    for, where clipping each component alone would bend the path.
    """
    scale = np.maximum(1.0, np.maximum(np.abs(v) / v_max_m_s, np.abs(omega) / omega_max_rad_s))
    return v / scale, omega / scale


def clip_each(v: np.ndarray, omega: np.ndarray, v_max_m_s: float, omega_max_rad_s: float):
    """Clip ``v`` and ``omega`` each to its own limit (bends the path, keeps the speed)."""
    return np.clip(v, -v_max_m_s, v_max_m_s), np.clip(omega, -omega_max_rad_s, omega_max_rad_s)


_SATURATIONS = {"scale": saturate, "clip": clip_each}


def _saturation(name: str):
    if name not in _SATURATIONS:
        raise ValueError(f"saturation must be one of {sorted(_SATURATIONS)}, got {name!r}")
    return _SATURATIONS[name]


def _limits_ok(v_max_m_s: float, omega_max_rad_s: float) -> None:
    for name, value in (("v_max_m_s", v_max_m_s), ("omega_max_rad_s", omega_max_rad_s)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class KanayamaTracking:
    """Kanayama et al. (paper ref. [1], eqs. 4-5): track a reference posture moving as a unicycle.

    Error in the robot frame (paper eq. 5)::

        x_e =  (x_r - x) cos th + (y_r - y) sin th
        y_e = -(x_r - x) sin th + (y_r - y) cos th
        th_e = th_r - th

    Law, Lyapunov-stable for ``v_r > 0``::

        v     = v_r cos th_e + k_x x_e
        omega = omega_r + v_r (k_y y_e + k_theta sin th_e)

    Args:
        k_x_per_s, k_y_per_m2, k_theta_per_m: gains (> 0).
        v_max_m_s, omega_max_rad_s: limits the output is saturated to.
    """

    k_x_per_s: float = 1.0
    k_y_per_m2: float = 4.0
    k_theta_per_m: float = 3.0
    v_max_m_s: float = 1.0
    omega_max_rad_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("k_x_per_s", "k_y_per_m2", "k_theta_per_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        _limits_ok(self.v_max_m_s, self.omega_max_rad_s)

    @staticmethod
    def error(pose: np.ndarray, ref_pose: np.ndarray) -> np.ndarray:
        """Tracking error ``(x_e, y_e, theta_e)`` ``(..., 3)`` in the robot frame (paper eq. 5)."""
        return np.stack(KanayamaTracking._error_components(pose, ref_pose), axis=-1)

    @staticmethod
    def _error_components(pose: np.ndarray, ref_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        dx = ref_pose[..., 0] - pose[..., 0]
        dy = ref_pose[..., 1] - pose[..., 1]
        c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
        return c * dx + s * dy, -s * dx + c * dy, wrap_angle(ref_pose[..., 2] - pose[..., 2])

    def __call__(self, pose: np.ndarray, ref_pose: np.ndarray, ref_v_m_s: np.ndarray,
                 ref_omega_rad_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # The error's components as they are, not stacked into error()'s (..., 3).
        x_e, y_e, th_e = self._error_components(pose, ref_pose)
        v = ref_v_m_s * np.cos(th_e) + self.k_x_per_s * x_e
        omega = ref_omega_rad_s + ref_v_m_s * (self.k_y_per_m2 * y_e + self.k_theta_per_m * np.sin(th_e))
        return saturate(v, omega, self.v_max_m_s, self.omega_max_rad_s)


@dataclass(frozen=True)
class VirtualRobotTracking:
    """Virtual-robot (VR) tracking (paper eqs. 6-7, ref. [2]) by input-output linearization.

    The VR of a robot is the point ``p_v = p + R(th) (l, r)``: ``l`` ahead, ``r`` to
    the left. Its velocity is ``p_v' = B(th) u`` with::

        B(th) = [[cos th, -r cos th - l sin th],
                 [sin th, -r sin th + l cos th]],    det B = l

    and the law ``u = B(th)^-1 (p_T' + K (p_T - p_v))`` makes ``p_v`` converge to the
    target ``p_T`` at rate ``K``. With ``p_v = p_T`` the heading obeys
    ``th' = (v_T / l) sin(th_T - th)``: it settles on the target's heading only for
    ``l > 0`` and a target moving forward (paper assumption III). The robot then
    sits at ``(-l, -r)`` in the target's frame, so a slot ``(s_x, s_y)`` means
    ``l = -s_x``, ``r = -s_y``.

    Args:
        gain_per_s: ``K`` (> 0).
        v_max_m_s, omega_max_rad_s: limits the output is saturated to.
    """

    gain_per_s: float = 1.0
    v_max_m_s: float = 1.0
    omega_max_rad_s: float = 2.0

    def __post_init__(self) -> None:
        if not self.gain_per_s > 0:
            raise ValueError(f"gain_per_s must be > 0, got {self.gain_per_s!r}")
        _limits_ok(self.v_max_m_s, self.omega_max_rad_s)

    @staticmethod
    def virtual_point(pose: np.ndarray, l_m: np.ndarray, r_m: np.ndarray) -> np.ndarray:
        """``p_v = p + R(th) (l, r)`` (paper eq. 6), ``(..., 2)``."""
        c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
        return np.stack((pose[..., 0] + l_m * c - r_m * s, pose[..., 1] + l_m * s + r_m * c), axis=-1)

    def __call__(self, pose: np.ndarray, target_xy: np.ndarray, target_velocity_xy: np.ndarray,
                 l_m: np.ndarray, r_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        l_m = as_float(l_m)
        if np.any(l_m <= 0.0):
            raise ValueError(
                f"VR offset l must be > 0 (the robot must be behind its target), got min l = {float(np.min(l_m)):.4g} m"
            )
        c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
        # p_v (virtual_point) from the cosine and sine just taken, per coordinate.
        p_vx = pose[..., 0] + l_m * c - r_m * s
        p_vy = pose[..., 1] + l_m * s + r_m * c
        ax = target_velocity_xy[..., 0] + self.gain_per_s * (target_xy[..., 0] - p_vx)
        ay = target_velocity_xy[..., 1] + self.gain_per_s * (target_xy[..., 1] - p_vy)
        # B^-1 = (1/l) [[-r s + l c, r c + l s], [-s, c]]
        v = ((l_m * c - r_m * s) * ax + (r_m * c + l_m * s) * ay) / l_m
        omega = (c * ay - s * ax) / l_m
        return saturate(v, omega, self.v_max_m_s, self.omega_max_rad_s)


@dataclass(frozen=True)
class SeparationBearingControl:
    """l-phi control (Desai et al., ref. [3]): hold separation ``l*`` and bearing ``phi*`` to robot i.

    Follower j controls its off-axle point ``q = p_j + d e(th_j)``; relative to
    robot i, ``q - p_i = l e(th_i + phi)``, ``phi = pi`` straight behind. With
    ``beta = th_i + phi - th_j``::

        l'     = v_j cos beta + d w_j sin beta - v_i cos phi
        l phi' = -v_j sin beta + d w_j cos beta + v_i sin phi - l w_i

    The matrix has determinant ``d > 0``: never singular. Asking
    ``l' = a1 (l* - l)`` and ``phi' = a2 (phi* - phi)``::

        r1 = a1 (l* - l) + v_i cos phi
        r2 = l (a2 (phi* - phi) + w_i) - v_i sin phi
        v_j = cos beta r1 - sin beta r2,   w_j = (sin beta r1 + cos beta r2) / d

    Args:
        a1_per_s, a2_per_s: convergence rates of ``l`` and ``phi`` (> 0).
        d_m: off-axle distance ``d`` (> 0).
    """

    a1_per_s: float = 1.5
    a2_per_s: float = 1.5
    d_m: float = 0.2
    v_max_m_s: float = 1.0
    omega_max_rad_s: float = 2.0
    saturation: str = "scale"

    def __post_init__(self) -> None:
        for name in ("a1_per_s", "a2_per_s", "d_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        _limits_ok(self.v_max_m_s, self.omega_max_rad_s)

    def separation_bearing(self, pose_j: np.ndarray, pose_i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(l, phi)`` of follower j's off-axle point in robot i's frame."""
        qx = pose_j[..., 0] + self.d_m * np.cos(pose_j[..., 2]) - pose_i[..., 0]
        qy = pose_j[..., 1] + self.d_m * np.sin(pose_j[..., 2]) - pose_i[..., 1]
        return np.hypot(qx, qy), wrap_angle(np.arctan2(qy, qx) - pose_i[..., 2])

    def __call__(self, pose_j: np.ndarray, pose_i: np.ndarray, v_i: np.ndarray, omega_i: np.ndarray,
                 l_star_m: np.ndarray, phi_star_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        l, phi = self.separation_bearing(pose_j, pose_i)
        beta = pose_i[..., 2] + phi - pose_j[..., 2]
        r1 = self.a1_per_s * (l_star_m - l) + v_i * np.cos(phi)
        r2 = l * (self.a2_per_s * wrap_angle(phi_star_rad - phi) + omega_i) - v_i * np.sin(phi)
        cb, sb = np.cos(beta), np.sin(beta)
        v = cb * r1 - sb * r2
        omega = (sb * r1 + cb * r2) / self.d_m
        return _saturation(self.saturation)(v, omega, self.v_max_m_s, self.omega_max_rad_s)


@dataclass(frozen=True)
class SeparationSeparationControl:
    """l-l control (Desai et al., ref. [3]): hold separations ``l1*``, ``l2*`` to robots i and k.

    With ``q = p_j + d e(th_j)``, ``beta_m = angle(q - p_m) - th_j`` and
    ``phi_m = angle(q - p_m) - th_m``::

        l_m' = v_j cos beta_m + d w_j sin beta_m - v_m cos phi_m,   m in {i, k}

    Asking ``l_m' = a1 (l_m* - l_m)`` gives a 2x2 system in ``(v_j, w_j)`` of
    determinant ``d sin(beta_k - beta_i)``: singular when ``q``, ``p_i`` and ``p_k``
    are collinear. The guard: where ``|sin(beta_k - beta_i)| < singular_sin`` the
    returned ``singular`` mask is set and the command there is zero; the caller
    (the hybrid and cascade strategies) falls back to l-phi about the nearer
    robot there.

    Args:
        a1_per_s: convergence rate of both separations (> 0).
        d_m: off-axle distance ``d`` (> 0).
        singular_sin: guard threshold on ``|sin(beta_k - beta_i)|`` in ``(0, 1)``.
    """

    a1_per_s: float = 1.5
    d_m: float = 0.2
    singular_sin: float = 0.2
    v_max_m_s: float = 1.0
    omega_max_rad_s: float = 2.0
    saturation: str = "scale"

    def __post_init__(self) -> None:
        for name in ("a1_per_s", "d_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < self.singular_sin < 1.0:
            raise ValueError(f"singular_sin must be in (0, 1), got {self.singular_sin!r}")
        _limits_ok(self.v_max_m_s, self.omega_max_rad_s)

    def separations(self, pose_j: np.ndarray, pose_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(l_m, beta_m, phi_m)`` of follower j's off-axle point relative to robot m."""
        qx = pose_j[..., 0] + self.d_m * np.cos(pose_j[..., 2]) - pose_m[..., 0]
        qy = pose_j[..., 1] + self.d_m * np.sin(pose_j[..., 2]) - pose_m[..., 1]
        ang = np.arctan2(qy, qx)
        return np.hypot(qx, qy), ang - pose_j[..., 2], ang - pose_m[..., 2]

    def __call__(self, pose_j: np.ndarray, pose_i: np.ndarray, v_i: np.ndarray, pose_k: np.ndarray,
                 v_k: np.ndarray, l1_star_m: np.ndarray, l2_star_m: np.ndarray):
        """Returns ``(v, omega, singular)``."""
        l1, b1, p1 = self.separations(pose_j, pose_i)
        l2, b2, p2 = self.separations(pose_j, pose_k)
        r1 = self.a1_per_s * (l1_star_m - l1) + v_i * np.cos(p1)
        r2 = self.a1_per_s * (l2_star_m - l2) + v_k * np.cos(p2)
        sin_det = np.sin(b2 - b1)
        singular = np.abs(sin_det) < self.singular_sin
        safe = np.where(singular, 1.0, sin_det)
        # [[cos b1, d sin b1], [cos b2, d sin b2]] [v, w] = [r1, r2], Cramer's rule.
        v = np.where(singular, 0.0, (r1 * np.sin(b2) - r2 * np.sin(b1)) / safe)
        omega = np.where(singular, 0.0, (r2 * np.cos(b1) - r1 * np.cos(b2)) / (self.d_m * safe))
        v, omega = _saturation(self.saturation)(v, omega, self.v_max_m_s, self.omega_max_rad_s)
        return v, omega, singular
