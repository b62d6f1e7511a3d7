import numpy as np
import pytest

from baselines import make_strategy
from baselines.controllers import VirtualRobotTracking
from cascade_env.core import CascadeFormationConfig, Scenario, simulate
from cascade_env.core.trajectories import Circle, FunctionTrajectory, LeaderPlan, Straight


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_followers=0), r"n_followers must be .*>= 1"),
        (dict(n_followers=2.5), r"n_followers must be an integer"),
        (dict(dt_s=0.0), r"dt_s must be > 0"),
        (dict(dt_s=-0.1), r"dt_s must be > 0"),
        (dict(body_radius_m=0.0), r"body_radius_m must be > 0"),
        (dict(clearance_radius_m=-1.0), r"clearance_radius_m must be > 0"),
        (dict(clearance_radius_m=0.1, body_radius_m=0.1), r"clearance_radius_m must be > body_radius_m"),
        (dict(v_max_m_s=0.0), r"v_max_m_s must be > 0"),
        (dict(omega_max_rad_s=float("nan")), r"omega_max_rad_s must be a finite number"),
        (dict(leader_speed_m_s=0.0), r"leader_speed_m_s must be > 0"),
        (dict(leader_speed_m_s=2.0), r"leader_speed_m_s must be > 0.0 and <= 1.0"),
        (dict(n_followers=3, formation="paper"), r"formation 'paper' has 4 followers"),
        (dict(formation="star"), r"formation must be one of"),
        (dict(trajectory="spiral"), r"trajectory must be one of"),
        (dict(n_followers=2, formation=((-1.0, 0.0), (-1.0, 0.0))), r"coincident or too-close"),
        (dict(n_followers=2, formation=((-1.0, 0.0), (-1.3, 0.3))), r"more than 2 \* clearance_radius_m"),
        (dict(n_followers=1, formation=((0.5, 0.0),)), r"behind the leader"),
        (dict(n_followers=2, formation=((-1.0, 0.0),)), r"shape \(n_followers, 2\)"),
        (dict(max_steps=0), r"max_steps must be"),
        (dict(spawn_x_range_m=(1.0, 0.0)), r"spawn_x_range_m must be"),
        (dict(n_followers=50, formation="wedge", spawn_x_range_m=(-1.0, 0.0), spawn_y_range_m=(-1.0, 0.0)),
         r"spawn region"),
        (dict(slot_assignment="random"), r"slot_assignment must be"),
        (dict(reward_progress=-1.0), r"reward_progress must be >= 0"),
        (dict(reward_proximity_scale_m=0.0), r"reward_proximity_scale_m must be > 0"),
        (dict(reward_proximity_scale_rad=float("inf")), r"reward_proximity_scale_rad must be a finite number"),
        (dict(dtype="float16"), r"dtype must be 'float32' or 'float64', got 'float16'"),
        (dict(dtype=None), r"dtype must be 'float32' or 'float64', got None"),
    ],
)
def test_bad_config_raises_naming_the_parameter(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CascadeFormationConfig(**kwargs)


def test_replace_revalidates_and_rejects_unknown_fields():
    cfg = CascadeFormationConfig()
    with pytest.raises(ValueError, match="dt_s"):
        cfg.replace(dt_s=0)
    with pytest.raises(TypeError, match="unknown config field"):
        cfg.replace(dtt=0.1)


def test_leader_speed_not_positive_is_refused():
    with pytest.raises(ValueError, match="leader_speed_m_s"):
        Straight(speed_m_s=-0.1)
    with pytest.raises(ValueError, match="leader_speed_m_s"):
        Circle(speed_m_s=0.0)
    stops = FunctionTrajectory(lambda t: (0.4 - 0.01 * t, 0.0 * t), name="slowing")
    with pytest.raises(ValueError, match=r"speed must be > 0 at every time.*assumption III"):
        LeaderPlan(stops, 0.05, 2000)


def test_vr_offset_l_not_positive_is_refused():
    vr = VirtualRobotTracking()
    with pytest.raises(ValueError, match="VR offset l must be > 0"):
        vr(np.zeros(3), np.ones(2), np.zeros(2), 0.0, 0.5)
    with pytest.raises(ValueError, match="gain_per_s"):
        VirtualRobotTracking(gain_per_s=0.0)


def test_overlapping_initial_poses_are_refused():
    cfg = CascadeFormationConfig()
    poses = np.array([[[-2.0, 0.0, 0.0], [-2.1, 0.0, 0.0], [-4.0, 1.0, 0.0], [-4.0, -1.0, 0.0]]])
    with pytest.raises(ValueError, match="initial poses overlap: follower 0 and follower 1"):
        simulate(cfg, make_strategy("hybrid", cfg), poses, 5)
    on_leader = np.array([[[0.05, 0.0, 0.0], [-2.0, 1.0, 0.0], [-4.0, 1.0, 0.0], [-4.0, -1.0, 0.0]]])
    with pytest.raises(ValueError, match="the leader and follower 0"):
        Scenario(cfg).check_initial_poses(on_leader)
    with pytest.raises(ValueError, match=r"shape \(batch, 4, 3\)"):
        Scenario(cfg).check_initial_poses(np.zeros((1, 3, 3)))


def test_unknown_strategy_is_refused():
    with pytest.raises(ValueError, match="strategy must be one of"):
        make_strategy("pid", CascadeFormationConfig())
