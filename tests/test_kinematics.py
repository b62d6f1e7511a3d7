import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cascade_env.core.kinematics import unicycle_arc, unicycle_step, wrap_angle


def _rk4(pose, cmd, dt, substeps):
    def f(p):
        return np.array([cmd[0] * np.cos(p[2]), cmd[0] * np.sin(p[2]), cmd[1]])

    h = dt / substeps
    p = pose.astype(float).copy()
    for _ in range(substeps):
        k1 = f(p)
        k2 = f(p + 0.5 * h * k1)
        k3 = f(p + 0.5 * h * k2)
        k4 = f(p + h * k3)
        p = p + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return p


@given(st.floats(-50, 50, allow_nan=False))
def test_wrap_angle_range_and_equivalence(a):
    w = wrap_angle(a)
    assert -np.pi < w <= np.pi
    assert np.isclose(np.cos(w), np.cos(a), atol=1e-9) and np.isclose(np.sin(w), np.sin(a), atol=1e-9)


def test_wrap_angle_pi_maps_to_pi():
    assert wrap_angle(np.pi) == np.pi and wrap_angle(-np.pi) == np.pi


def test_non_slip_and_pure_rolling_hold_along_arcs():
    rng = np.random.default_rng(0)
    pose = np.zeros(3)
    dt, h = 0.05, 1e-6
    worst_slip = worst_roll = 0.0
    for _ in range(200):
        cmd = np.array([rng.uniform(-1, 1), rng.choice([0.0, rng.uniform(-2, 2)])])
        for tau in (0.1 * dt, 0.5 * dt, 0.9 * dt):  # inside the held step, by central differences
            p_plus = unicycle_step(pose, cmd, tau + h)
            p_minus = unicycle_step(pose, cmd, tau - h)
            xdot, ydot = (p_plus[:2] - p_minus[:2]) / (2 * h)
            th = unicycle_step(pose, cmd, tau)[2]
            worst_slip = max(worst_slip, abs(xdot * np.sin(th) - ydot * np.cos(th)))  # paper eq. 2
            worst_roll = max(worst_roll, abs(xdot * np.cos(th) + ydot * np.sin(th) - cmd[0]))  # eq. 3
        pose = unicycle_step(pose, cmd, dt)
    assert worst_slip < 1e-9
    assert worst_roll < 1e-8


def test_every_step_chord_is_along_the_mid_heading():
    rng = np.random.default_rng(1)
    pose = rng.uniform(-1, 1, size=(64, 3))
    cmd = np.stack((rng.uniform(-1, 1, 64), rng.uniform(-2, 2, 64)), axis=-1)
    nxt = unicycle_step(pose, cmd, 0.05)
    mid = pose[:, 2] + 0.5 * cmd[:, 1] * 0.05
    d = nxt[:, :2] - pose[:, :2]
    assert np.max(np.abs(d[:, 0] * np.sin(mid) - d[:, 1] * np.cos(mid))) < 1e-12


@settings(max_examples=25, deadline=None)
@given(st.floats(-1, 1), st.floats(-2, 2), st.floats(-np.pi, np.pi))
def test_arc_step_matches_fine_rk4(v, w, th):
    pose = np.array([0.3, -0.2, th])
    exact = unicycle_step(pose, np.array([v, w]), 0.5)
    ref = _rk4(pose, np.array([v, w]), 0.5, 2000)
    assert np.allclose(exact[:2], ref[:2], atol=1e-9)
    assert np.isclose(wrap_angle(exact[2] - ref[2]), 0.0, atol=1e-9)


def test_straight_limit_is_continuous():
    pose = np.array([1.0, 2.0, 0.7])
    a = unicycle_step(pose, np.array([0.8, 0.0]), 0.05)
    b = unicycle_step(pose, np.array([0.8, 1e-12]), 0.05)
    assert np.allclose(a, b, atol=1e-12)
    assert np.allclose(a[:2], pose[:2] + 0.8 * 0.05 * np.array([np.cos(0.7), np.sin(0.7)]))


def test_float32_stays_float32_and_anything_else_is_float64():
    x32 = np.array([0.0, 1.0], dtype=np.float32)
    assert wrap_angle(x32 * 7).dtype == np.float32
    assert all(out.dtype == np.float32 for out in unicycle_arc(x32, x32, x32, x32, x32, 0.05, np.cos(x32),
                                                                 np.sin(x32)))
    assert wrap_angle(np.array([7])).dtype == np.float64 and wrap_angle(7.0).dtype == np.float64
    np.testing.assert_allclose(wrap_angle(x32 * 7), wrap_angle(np.array([0.0, 7.0])), atol=1e-6)
