"""Mirrored and scaled leader paths: the reflection and the scaled shape of the path, the expert forms on
them, and both options are checked."""

import numpy as np
import pytest

from cascade_env import CascadeFormationConfig
from cascade_env.core.trajectories import TRAJECTORIES, LeaderPlan, Mirrored, make_trajectory
from cascade_env.mixture import task_name
from training.evaluation import evaluate_strategy_batched


@pytest.mark.parametrize("trajectory", sorted(TRAJECTORIES))
def test_a_mirrored_path_is_its_reflection_in_the_start_heading(trajectory):
    plain = LeaderPlan(make_trajectory(trajectory, 0.4), 0.05, 4000)
    mirrored = LeaderPlan(make_trajectory(trajectory, 0.4, mirrored=True), 0.05, 4000)
    np.testing.assert_allclose(mirrored.pose[:, 0], plain.pose[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(mirrored.pose[:, 1], -plain.pose[:, 1], rtol=0, atol=1e-9)
    heading = mirrored.pose[:, 2] + plain.pose[:, 2]
    assert np.abs(np.arctan2(np.sin(heading), np.cos(heading))).max() < 1e-9
    np.testing.assert_array_equal(mirrored.command[:, 0], plain.command[:, 0])
    np.testing.assert_array_equal(mirrored.command[:, 1], -plain.command[:, 1])
    if trajectory == "straight":  # its own mirror image
        np.testing.assert_array_equal(np.abs(mirrored.pose), np.abs(plain.pose))
    else:  # the left turns are right turns now
        assert plain.command[:, 1].max() > 0 and mirrored.command[:, 1].min() < 0


@pytest.mark.parametrize("trajectory", sorted(TRAJECTORIES))
def test_a_scaled_path_is_the_same_shape_larger_at_the_same_speed(trajectory):
    plain, scaled = make_trajectory(trajectory, 0.4), make_trajectory(trajectory, 0.4, scale=0.6)
    t = np.linspace(0.0, 300.0, 1001)
    v, w = (np.broadcast_to(a, t.shape) for a in plain.velocity(t / 0.6))
    v_s, w_s = (np.broadcast_to(a, t.shape) for a in scaled.velocity(t))
    np.testing.assert_allclose(v_s, v, rtol=1e-12, atol=0)  # the same speed, 1/0.6 times the turn rate
    np.testing.assert_allclose(w_s, w / 0.6, rtol=1e-12, atol=1e-15)
    if trajectory == "circle":  # every pose, to rounding: half the radius is half the circle in half the time
        a, b = LeaderPlan(plain, 0.05, 6000), LeaderPlan(make_trajectory("circle", 0.4, scale=0.5), 0.05, 3000)
        np.testing.assert_allclose(b.pose[:3001, :2], 0.5 * a.pose[:6001:2, :2], rtol=0, atol=1e-9)


def test_the_expert_forms_behind_a_leader_turning_right_and_sharper():
    config = CascadeFormationConfig(n_followers=6, formation="wedge", trajectory="circle", mirror_trajectory=True)
    for variant in (config, config.replace(trajectory_scale=0.6)):
        result = evaluate_strategy_batched(variant, "expert", episodes=6, seed=3)
        assert result["summary"]["success_rate"] == 1.0 and result["summary"]["collision_rate"] == 0.0
    assert task_name(config) == "N6-wedge-circle-mirrored"
    assert task_name(config.replace(trajectory_scale=0.6)) == "N6-wedge-circle-mirrored-x0.6"
    assert task_name(config.replace(mirror_trajectory=False)) == "N6-wedge-circle"


def test_mirroring_and_scaling_are_checked():
    for bad in (0.0, 200.0, True, float("nan"), "1"):
        with pytest.raises(ValueError, match=r"trajectory_scale must be .*>= 0.01 and <= 100.0"):
            CascadeFormationConfig(trajectory_scale=bad)
    with pytest.raises(ValueError, match=r"trajectory scale must be a finite number > 0, got -1"):
        make_trajectory("circle", 0.4, scale=-1)
    # A circle too tight for the formation is refused, naming the scale.
    with pytest.raises(ValueError, match=r"cannot be held on trajectory 'circle' at trajectory_scale=0.1"):
        CascadeFormationConfig(n_followers=8, formation="line", trajectory="circle", trajectory_scale=0.1)
    with pytest.raises(ValueError, match=r"mirror_trajectory must be True or False, got 'yes'"):
        CascadeFormationConfig(mirror_trajectory="yes")
    with pytest.raises(ValueError, match=r"mirrored must be True or False, got 1"):
        make_trajectory("circle", 0.4, mirrored=1)
    with pytest.raises(TypeError, match="Mirrored needs a LeaderTrajectory"):
        Mirrored("circle")
    # A slot that cannot be held is refused on the mirrored path as on the path, and the message says which.
    with pytest.raises(ValueError, match=r"cannot be held on trajectory 'circle' \(mirrored\)"):
        CascadeFormationConfig(n_followers=16, formation="line", trajectory="circle", mirror_trajectory=True,
                               slot_spacing_m=3.0)


def test_the_command_line_mirrors_the_path(run_cli):
    from training.cli import build_parser, config_from_args

    parser = build_parser()
    mirrored = config_from_args(parser.parse_args(["rollout", "--trajectory", "circle", "--mirror-trajectory"]))
    assert mirrored.trajectory == "circle" and mirrored.mirror_trajectory
    assert not config_from_args(parser.parse_args(["rollout", "--trajectory", "circle"])).mirror_trajectory
    assert config_from_args(parser.parse_args(["rollout", "--trajectory-scale", "0.6"])).trajectory_scale == 0.6
    status, _, err = run_cli(["rollout", "--trajectory", "circle", "--trajectory-scale", "0"])
    assert status == 2 and "argument --trajectory-scale: trajectory_scale must be >= 0.01" in err[-1], err
    status, out, err = run_cli(["rollout", "--policy", "expert", "--trajectory", "circle", "--mirror-trajectory",
                                "--episodes", "1", "--max-steps", "20"])
    assert status == 0, err
    # Beside --tasks, whose cells say whether they are mirrored, the flag is refused.
    status, _, err = run_cli(["evaluate", "--policy", "expert", "--tasks", "smoke", "--mirror-trajectory"])
    assert status == 2 and "--mirror-trajectory" in err[-1], err
