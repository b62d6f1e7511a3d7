"""Each law alone converges, and the l-phi / l-l output equations match finite differences."""

import numpy as np
import pytest

from baselines.controllers import (
    KanayamaTracking,
    SeparationBearingControl,
    SeparationSeparationControl,
    VirtualRobotTracking,
    saturate,
)
from cascade_env.core.kinematics import unicycle_step, wrap_angle

DT = 0.02
BIG = dict(v_max_m_s=1e6, omega_max_rad_s=1e6)  # unsaturated, for the exact-equation tests


def _leader_on_circle(steps, pose=(0.0, 0.0, 0.0), v=0.4, w=0.08):
    poses = [np.array(pose, float)]
    for _ in range(steps):
        poses.append(unicycle_step(poses[-1], np.array([v, w]), DT))
    return np.array(poses), v, w


def test_saturate_keeps_the_turning_radius():
    v, w = saturate(np.array([3.0, 0.5]), np.array([1.0, 8.0]), 1.0, 2.0)
    assert np.allclose(v, [1.0, 0.125]) and np.allclose(w, [1 / 3, 2.0])
    assert np.allclose(v / w, [3.0, 0.0625])


def test_kanayama_converges_on_a_circle_from_an_offset_start():
    ref, v_r, w_r = _leader_on_circle(3000)
    law = KanayamaTracking()
    pose = np.array([-1.0, 1.0, 1.2])
    for k in range(3000):
        v, w = law(pose, ref[k], v_r, w_r)
        assert abs(v) <= 1.0 + 1e-12 and abs(w) <= 2.0 + 1e-12
        pose = unicycle_step(pose, np.array([v, w]), DT)
    err = KanayamaTracking.error(pose, ref[-1])
    assert np.all(np.abs(err) < 1e-3)


def test_vr_tracking_holds_its_slot_behind_a_leader_on_a_curve():
    leader, v_l, w_l = _leader_on_circle(4000)
    law = VirtualRobotTracking()
    l, r = 1.0, -0.5  # slot (-1, 0.5) in the leader frame
    pose = np.array([-3.0, -2.0, 2.0])
    for k in range(4000):
        target_vel = v_l * np.array([np.cos(leader[k, 2]), np.sin(leader[k, 2])])
        v, w = law(pose, leader[k, :2], target_vel, l, r)
        pose = unicycle_step(pose, np.array([v, w]), DT)
    p_v = VirtualRobotTracking.virtual_point(pose, l, r)
    assert np.linalg.norm(p_v - leader[-1, :2]) < 1e-3
    # Zero dynamics: heading settles at the offset sin(e) = w l / v (docs/control.md).
    assert np.isclose(np.sin(wrap_angle(leader[-1, 2] - pose[2])), w_l * l / v_l, atol=1e-3)


def test_l_phi_converges_behind_a_leader_on_a_curve():
    leader, v_l, w_l = _leader_on_circle(3000)
    law = SeparationBearingControl()
    pose = np.array([-2.0, 1.5, -0.5])
    l_star, phi_star = 0.9, np.pi - 0.4
    for k in range(3000):
        v, w = law(pose, leader[k], v_l, w_l, l_star, phi_star)
        pose = unicycle_step(pose, np.array([v, w]), DT)
    l, phi = law.separation_bearing(pose, leader[-1])
    assert abs(l - l_star) < 1e-3 and abs(wrap_angle(phi - phi_star)) < 1e-3


def test_l_l_converges_to_two_separations():
    a, v_a, w_a = _leader_on_circle(3000, pose=(0.0, 0.6, 0.0))
    b, v_b, w_b = _leader_on_circle(3000, pose=(0.0, -0.6, 0.0))
    law = SeparationSeparationControl()
    pose = np.array([-2.5, 0.3, 0.2])
    for k in range(3000):
        v, w, singular = law(pose, a[k], v_a, b[k], v_b, 1.2, 1.0)
        assert not singular
        pose = unicycle_step(pose, np.array([v, w]), DT)
    l1, _, _ = law.separations(pose, a[-1])
    l2, _, _ = law.separations(pose, b[-1])
    assert abs(l1 - 1.2) < 1e-3 and abs(l2 - 1.0) < 1e-3


@pytest.mark.parametrize("seed", range(5))
def test_l_phi_output_equations_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    law = SeparationBearingControl(**BIG)
    pose_j = np.array([*rng.uniform(-2, -1, 2), rng.uniform(-np.pi, np.pi)])
    pose_i = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    v_i, w_i = 0.5, rng.uniform(-0.5, 0.5)
    l_star, phi_star = 1.0, rng.uniform(-np.pi, np.pi)
    v, w = law(pose_j, pose_i, v_i, w_i, l_star, phi_star)
    l0, phi0 = law.separation_bearing(pose_j, pose_i)
    h = 1e-5  # central differences: the exact arc runs backward for dt = -h
    lp, php = law.separation_bearing(unicycle_step(pose_j, np.array([v, w]), h),
                                     unicycle_step(pose_i, np.array([v_i, w_i]), h))
    lm, phm = law.separation_bearing(unicycle_step(pose_j, np.array([v, w]), -h),
                                     unicycle_step(pose_i, np.array([v_i, w_i]), -h))
    assert np.isclose((lp - lm) / (2 * h), law.a1_per_s * (l_star - l0), atol=1e-6)
    assert np.isclose(wrap_angle(php - phm) / (2 * h), law.a2_per_s * wrap_angle(phi_star - phi0), atol=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_l_l_output_equations_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    law = SeparationSeparationControl(**BIG)
    pose_j = np.array([-1.5, rng.uniform(-0.3, 0.3), rng.uniform(-1, 1)])
    pose_i = np.array([0.0, 0.8, rng.uniform(-1, 1)])
    pose_k = np.array([0.0, -0.8, rng.uniform(-1, 1)])
    v_i, v_k = 0.4, 0.6
    v, w, singular = law(pose_j, pose_i, v_i, pose_k, v_k, 1.4, 1.6)
    assert not singular
    h = 1e-5
    for pose_m, v_m, l_star in ((pose_i, v_i, 1.4), (pose_k, v_k, 1.6)):
        l0, _, _ = law.separations(pose_j, pose_m)
        lp, _, _ = law.separations(unicycle_step(pose_j, np.array([v, w]), h),
                                   unicycle_step(pose_m, np.array([v_m, 0.0]), h))
        lm, _, _ = law.separations(unicycle_step(pose_j, np.array([v, w]), -h),
                                   unicycle_step(pose_m, np.array([v_m, 0.0]), -h))
        assert np.isclose((lp - lm) / (2 * h), law.a1_per_s * (l_star - l0), atol=1e-6)


def test_l_l_singularity_is_guarded():
    law = SeparationSeparationControl()
    # q, p_i and p_k collinear: the system is singular and flagged, never inf or NaN.
    pose_j = np.array([-1.2, 0.0, 0.0])
    v, w, singular = law(pose_j, np.array([0.0, 0.0, 0.0]), 0.4, np.array([1.0, 0.0, 0.0]), 0.4, 1.0, 2.0)
    assert singular and np.isfinite(v) and np.isfinite(w)


def test_gains_must_be_positive():
    with pytest.raises(ValueError, match="k_x_per_s"):
        KanayamaTracking(k_x_per_s=0.0)
    with pytest.raises(ValueError, match="d_m"):
        SeparationBearingControl(d_m=-0.1)
    with pytest.raises(ValueError, match="singular_sin"):
        SeparationSeparationControl(singular_sin=1.5)
    with pytest.raises(ValueError, match="saturation must be one of"):
        SeparationBearingControl(saturation="tanh")(np.zeros(3), np.ones(3), 0.1, 0.0, 1.0, 0.0)
